//! The MQTT sink of the daemon (`[mqtt]`): per-cycle results, operating points, alarms and the
//! run's status to a broker, for dashboards and plant systems that speak MQTT.
//!
//! ```text
//!  core thread ── MqttFeed::cycle / point / alarm / status ──► Outbox (our bounded queue)
//!     (serialises to JSON, locks for O(1), never waits)          │ feeder task: try_publish
//!                                                                ▼
//!        frictiond-mqtt runtime: connection task polls rumqttc's EventLoop (reconnects)
//! ```
//!
//! # Files
//!
//! This file has the spec, [`start`], the [`MqttClient`] and the [`MqttFeed`]; `outbox.rs`
//! the queue and the record of what rumqttc holds, a state machine without I/O;
//! `connection.rs` the feeder and connection tasks, the reconnect backoff and the words for
//! each failure; `tls.rs` the TLS files and the rustls configuration.
//!
//! # Topics
//!
//! | topic | QoS | retained | what |
//! | --- | --- | --- | --- |
//! | `<prefix>/status` | 1 | yes | `{"state":"online","client_id":…,"status":…}` or `{"state":"offline"}` |
//! | `<prefix>/cycle` | `qos_cycle` | no | one cycle's result, at most one per `cycle_interval` |
//! | `<prefix>/point` | 1 | no | an operating point; never dropped while the queue has room |
//! | `<prefix>/alarm` | 1 | no | an alarm; the first to go when the queue is full |
//!
//! `<prefix>/status` is the availability topic: the broker publishes the last will
//! `{"state":"offline"}` when the connection dies, every connection publishes `online` before
//! anything else, and [`MqttClient::stop`] publishes `offline` itself. The latest
//! [`MqttFeed::status`] rides along in the online message under `"status"`, so a new
//! subscriber reads whether the daemon is up and how it is doing from one retained message,
//! and a dead daemon leaves no stale counters behind.
//!
//! # No lost points
//!
//! rumqttc replays unacknowledged publishes itself only into a persistent session, and what it
//! keeps across a connection error (`EventLoop::pending`) is neither bounded by us nor
//! visible to us. So the [`Outbox`] is the source of truth instead: a point or alarm stays in it
//! until its PubAck arrives. Each message handed to rumqttc (`handed`) is matched with the
//! `Outgoing::Publish(pkid)` event rumqttc yields when it writes it (rumqttc takes the requests
//! in order, so the oldest handed message is the one written), and with the `PubAck(pkid)`
//! that acknowledges it (`inflight`). On a connection error, rumqttc's own copy is taken away
//! (`pending`), the events it had buffered are applied, and whatever was in flight or handed
//! goes back to the front of the queue, in its original order. The session is clean, so the
//! broker replays nothing either: every point is sent again by us, and a point whose PubAck
//! was lost with the connection reaches the subscribers twice (at least once, never lost).
//! A subscriber can tell duplicates by a sequence number in the point.
//!
//! A few messages (`WINDOW`) are on their way at a time, so rumqttc's request channel never
//! fills and its packet ids never collide with an unacknowledged one (the broker acknowledges
//! QoS 1 in order, MQTT 3.1.1 4.6).
//!
//! # Cost on the core thread
//!
//! Each call serialises its value to JSON (a few hundred bytes), locks the outbox for a push or
//! a replacement, and wakes the feeder. The runtime's side holds the lock only for one message
//! or one event at a time and never across an await, so the core thread waits at most a few
//! microseconds. Memory is bounded: `queue_len` points and alarms, `CYCLE_BACKLOG` cycles,
//! one status, each payload at most `MAX_PAYLOAD` bytes. Nothing is logged from the core
//! thread; the feeder logs what the feed noted.

mod connection;
mod outbox;
mod tls;

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use rumqttc::{
    AsyncClient, LastWill, MqttOptions, NetworkOptions, QoS, TlsConfiguration, Transport,
};
use serde::Serialize;
use thiserror::Error;
use tokio::sync::Notify;

use connection::{run_connection, run_feeder, Who};
use outbox::{encode, Kind, Offline, Outbox};
pub use tls::{tls_client_config, MqttTls, TlsPart, TlsProblem};

/// Messages handed to rumqttc and not yet acknowledged (QoS 1) or written (QoS 0). Small, so a
/// broken connection has little to requeue, and at most rumqttc's `inflight`, so its packet
/// ids never collide.
const WINDOW: usize = 64;
/// rumqttc's request channel: the window plus room for a disconnect.
const REQUEST_CHANNEL: usize = WINDOW + 8;
/// Cycles waiting for the connection at `cycle_interval = 0`; older ones are dropped.
const CYCLE_BACKLOG: usize = 32;
/// The largest JSON payload the feed accepts. rumqttc would fail the whole connection on a
/// packet over its limit, and the requeued message would fail the next one the same way.
pub const MAX_PAYLOAD: usize = 256 * 1024;
/// rumqttc's packet limit: the payload, the topic and the header.
const MAX_PACKET: usize = MAX_PAYLOAD + 16 * 1024;
/// The first wait before reconnecting, doubled after each failure up to `BACKOFF_MAX`.
const BACKOFF_FIRST: Duration = Duration::from_millis(100);
const BACKOFF_MAX: Duration = Duration::from_secs(5);
/// The wait after a broker refused the credentials: they will not change by themselves, and a
/// broker may rate-limit or ban a client that keeps trying.
const AUTH_RETRY: Duration = Duration::from_secs(30);
/// How long a TCP connect plus CONNACK may take.
const CONNECT_TIMEOUT_S: u64 = 5;
/// How long [`MqttClient::stop`] waits for the broker to acknowledge the offline status.
const STOP_WAIT: Duration = Duration::from_secs(2);
/// How long [`MqttClient::stop`] waits for the DISCONNECT to be written.
const DISCONNECT_WAIT: Duration = Duration::from_millis(500);
/// The retained status of a daemon that is not running (also the last will).
const OFFLINE: &[u8] = br#"{"state":"offline"}"#;

/// The validated `[mqtt]` table (the caller reads the password from `mqtt.password_file`).
#[derive(Clone, PartialEq)]
pub struct MqttSpec {
    /// `"host:port"`; an IPv6 address in brackets (`"[::1]:1883"`).
    pub broker: String,
    /// The first levels of every topic, without a trailing `/` (`"frictiond/rig1"`).
    pub topic_prefix: String,
    /// The client id; unique per broker, or the broker disconnects the older client.
    pub client_id: String,
    /// The QoS of `<prefix>/cycle`: 0 or 1.
    pub qos_cycle: u8,
    /// At most one `<prefix>/cycle` per interval, the newest of them; zero sends every cycle.
    pub cycle_interval: Duration,
    pub username: Option<String>,
    pub password: Option<String>,
    /// Points and alarms kept while the broker is away (and until acknowledged).
    pub queue_len: usize,
    /// MQTT keep-alive: zero (off) or at least one second.
    pub keep_alive: Duration,
    /// TLS to the broker; `None` is plain TCP.
    pub tls: Option<MqttTls>,
}

impl fmt::Debug for MqttSpec {
    /// Everything but the password, so the spec can be logged.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MqttSpec")
            .field("broker", &self.broker)
            .field("topic_prefix", &self.topic_prefix)
            .field("client_id", &self.client_id)
            .field("qos_cycle", &self.qos_cycle)
            .field("cycle_interval", &self.cycle_interval)
            .field("username", &self.username)
            .field("password", &self.password.as_ref().map(|_| "<redacted>"))
            .field("queue_len", &self.queue_len)
            .field("keep_alive", &self.keep_alive)
            .field("tls", &self.tls)
            .finish()
    }
}

/// Why the sink cannot start. A broker that is down or refuses us is no such reason: the sink
/// starts, queues, and keeps trying (see [`MqttCounters::last_error`]).
#[derive(Debug, Error)]
pub enum MqttError {
    #[error("mqtt.broker = \"{broker}\": {reason}; expected \"host:port\"")]
    BrokerAddress {
        broker: String,
        reason: &'static str,
    },
    #[error(
        "mqtt.topic_prefix = \"{0}\": must be non-empty, without a trailing '/', '+', '#' or NUL"
    )]
    TopicPrefix(String),
    #[error("mqtt.qos_cycle = {0}: must be 0 or 1")]
    QosCycle(u8),
    #[error("mqtt.keep_alive = {0:?}: must be 0 (off) or at least 1 s")]
    KeepAlive(Duration),
    #[error("mqtt.queue_len = 0: the queue must hold at least one point")]
    QueueLen,
    #[error("mqtt: a password needs a username (MQTT 3.1.1 sends no password alone)")]
    PasswordWithoutUser,
    #[error("mqtt.broker = \"{0}\": {TLS_IPV6}")]
    TlsIpv6(String),
    #[error("{0}")]
    Tls(#[from] TlsProblem),
    #[error("cannot start the MQTT runtime: {0}")]
    Runtime(std::io::Error),
}

/// What the sink has done so far; from [`MqttClient::counters`] or [`MqttFeed::counters`].
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct MqttCounters {
    /// Connected to the broker now (CONNACK received, no error since).
    pub connected: bool,
    /// Successful connections (CONNACKs).
    pub connects: u64,
    /// Failed connection attempts and lost connections.
    pub connection_errors: u64,
    /// The latest connection error, as logged.
    pub last_error: Option<String>,
    /// Cycles written (QoS 0) or acknowledged (QoS 1).
    pub cycles_sent: u64,
    /// Cycles replaced by a newer one within `cycle_interval`.
    pub cycles_skipped_rate: u64,
    /// Cycles dropped because the broker was not connected (or the connection broke).
    pub cycles_dropped_disconnected: u64,
    /// Cycles dropped at `cycle_interval = 0` because `CYCLE_BACKLOG` were already waiting.
    pub cycles_dropped_backlog: u64,
    /// Points acknowledged by the broker.
    pub points_sent: u64,
    /// Points queued or on their way, not yet acknowledged.
    pub points_queued_now: u64,
    /// Points that could not be queued (queue full, or a payload the feed refused).
    pub points_dropped: u64,
    /// Points sent again after a connection broke before their PubAck.
    pub points_requeued: u64,
    /// Alarms acknowledged by the broker.
    pub alarms_sent: u64,
    /// Alarms queued or on their way, not yet acknowledged.
    pub alarms_queued_now: u64,
    /// Alarms dropped for room in a full queue, or refused.
    pub alarms_dropped: u64,
    /// Status messages (online, with the latest status) acknowledged.
    pub statuses_sent: u64,
    /// Values the feed refused: not serialisable to JSON, or over `MAX_PAYLOAD` bytes.
    pub payloads_rejected: u64,
}

/// Starts the sink on its own runtime (`frictiond-mqtt`, one worker): connects in the
/// background and keeps reconnecting; the feed is the core thread's end.
///
/// Fails only for a spec that can never work (a broker address that is not `host:port`, a bad
/// topic prefix, QoS, keep-alive or queue length) or if the runtime cannot start; an
/// unreachable broker is not an error here.
pub fn start(spec: &MqttSpec) -> Result<(MqttClient, MqttFeed), MqttError> {
    let broker = BrokerAddr::parse(&spec.broker)?;
    check(spec)?;
    if spec.tls.is_some() && tls_broker_problem(&spec.broker).is_some() {
        return Err(MqttError::TlsIpv6(spec.broker.clone()));
    }
    let tls = spec.tls.as_ref().map(tls_client_config).transpose()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("frictiond-mqtt")
        .enable_all()
        .build()
        .map_err(MqttError::Runtime)?;
    let topics = Topics::new(&spec.topic_prefix);
    let (client, mut eventloop) =
        AsyncClient::new(options(spec, &broker, &topics, tls), REQUEST_CHANNEL);
    eventloop.set_network_options(network_options());
    let shared = Arc::new(Shared {
        outbox: Mutex::new(Outbox::new(spec)),
        wake: Notify::new(),
        offline_acked: Notify::new(),
        connected: AtomicBool::new(false),
        topics,
        qos_cycle: qos(spec.qos_cycle),
    });
    let connection = runtime.spawn(run_connection(eventloop, shared.clone(), Who::of(spec)));
    runtime.spawn(run_feeder(shared.clone(), client.clone()));
    Ok((
        MqttClient {
            shared: shared.clone(),
            client,
            broker: spec.broker.clone(),
            connection: Some(connection),
            runtime: Some(runtime),
        },
        MqttFeed { shared },
    ))
}

/// The checks of a spec besides the broker address; each one guards a panic in rumqttc or a
/// topic the broker would refuse on every publish.
fn check(spec: &MqttSpec) -> Result<(), MqttError> {
    if !topic_prefix_ok(&spec.topic_prefix) {
        return Err(MqttError::TopicPrefix(spec.topic_prefix.clone()));
    }
    if spec.qos_cycle > 1 {
        return Err(MqttError::QosCycle(spec.qos_cycle));
    }
    if !spec.keep_alive.is_zero() && spec.keep_alive < Duration::from_secs(1) {
        return Err(MqttError::KeepAlive(spec.keep_alive));
    }
    if spec.queue_len == 0 {
        return Err(MqttError::QueueLen);
    }
    if spec.password.is_some() && spec.username.is_none() {
        return Err(MqttError::PasswordWithoutUser);
    }
    Ok(())
}

/// Whether `prefix` can lead every topic: non-empty, no trailing `/`, no wildcard or NUL.
pub fn topic_prefix_ok(prefix: &str) -> bool {
    !(prefix.is_empty() || prefix.ends_with('/') || prefix.contains(['+', '#', '\0']))
}

/// Why `broker` cannot be reached over TLS, if it cannot: rumqttc checks the certificate
/// against the host as written, brackets included, which no certificate can list.
pub fn tls_broker_problem(broker: &str) -> Option<&'static str> {
    broker.starts_with('[').then_some(TLS_IPV6)
}

const TLS_IPV6: &str =
    "an IPv6 address cannot be checked against the broker's certificate; with mqtt.tls, give the broker's DNS name";

/// Why `broker` is not a `"host:port"` the sink can connect to, if it is not.
pub fn broker_problem(broker: &str) -> Option<&'static str> {
    match BrokerAddr::parse(broker) {
        Err(MqttError::BrokerAddress { reason, .. }) => Some(reason),
        _ => None,
    }
}

/// A broker address split for rumqttc, which takes the host and the port apart.
#[derive(Debug, Clone, PartialEq, Eq)]
struct BrokerAddr {
    /// A name or an IP address; an IPv6 address keeps its brackets, since rumqttc resolves
    /// `"{host}:{port}"`.
    host: String,
    port: u16,
}

impl BrokerAddr {
    fn parse(broker: &str) -> Result<BrokerAddr, MqttError> {
        let bad = |reason| MqttError::BrokerAddress {
            broker: broker.to_string(),
            reason,
        };
        let (host, port) = broker.rsplit_once(':').ok_or_else(|| bad("no port"))?;
        if host.is_empty() || host == "[]" {
            return Err(bad("no host"));
        }
        let bracketed = host.starts_with('[') && host.ends_with(']');
        if host.contains(':') && !bracketed {
            return Err(bad("an IPv6 address needs brackets, as in \"[::1]:1883\""));
        }
        if host.contains(|c: char| c.is_whitespace() || c == '/') {
            return Err(bad("the host is not a name or an address"));
        }
        let port: u16 = port
            .parse()
            .map_err(|_| bad("the port is not a number from 1 to 65535"))?;
        if port == 0 {
            return Err(bad("the port is not a number from 1 to 65535"));
        }
        Ok(BrokerAddr {
            host: host.to_string(),
            port,
        })
    }
}

/// rumqttc's options: a clean session (the outbox replays, not the broker), our window, and the
/// offline status as the last will.
fn options(
    spec: &MqttSpec,
    broker: &BrokerAddr,
    topics: &Topics,
    tls: Option<rustls::ClientConfig>,
) -> MqttOptions {
    let mut o = MqttOptions::new(&spec.client_id, &broker.host, broker.port);
    o.set_keep_alive(spec.keep_alive)
        .set_clean_session(true)
        .set_inflight(WINDOW as u16)
        .set_max_packet_size(MAX_PACKET, MAX_PACKET)
        .set_request_channel_capacity(REQUEST_CHANNEL)
        .set_last_will(LastWill::new(
            &topics.status,
            OFFLINE,
            QoS::AtLeastOnce,
            true,
        ));
    if let Some(user) = &spec.username {
        // An empty password is not sent at all, which is what a spec without one means.
        o.set_credentials(user, spec.password.clone().unwrap_or_default());
    }
    if let Some(config) = tls {
        // rumqttc checks the broker's certificate against the host of `mqtt.broker`, so that
        // host must be one the certificate was issued for (a DNS name or an IP address).
        o.set_transport(Transport::tls_with_config(TlsConfiguration::Rustls(
            Arc::new(config),
        )));
    }
    o
}

fn network_options() -> NetworkOptions {
    let mut n = NetworkOptions::new();
    // A point is one small packet; Nagle would hold it back until the previous one's ack.
    n.set_tcp_nodelay(true);
    n.set_connection_timeout(CONNECT_TIMEOUT_S);
    n
}

fn qos(q: u8) -> QoS {
    if q == 0 {
        QoS::AtMostOnce
    } else {
        QoS::AtLeastOnce
    }
}

/// The topics of one prefix, made once.
#[derive(Debug)]
struct Topics {
    cycle: String,
    point: String,
    alarm: String,
    status: String,
}

impl Topics {
    fn new(prefix: &str) -> Topics {
        Topics {
            cycle: format!("{prefix}/cycle"),
            point: format!("{prefix}/point"),
            alarm: format!("{prefix}/alarm"),
            status: format!("{prefix}/status"),
        }
    }
}

/// The state both runtime tasks and the feed share.
struct Shared {
    outbox: Mutex<Outbox>,
    /// Wakes the feeder: something was queued, the window has room, or the connection is up.
    wake: Notify,
    /// Wakes [`MqttClient::stop`] when the offline status was acknowledged.
    offline_acked: Notify,
    /// A copy of `Outbox::connected` the feed reads without locking, to skip serialising a
    /// cycle that would be dropped.
    connected: AtomicBool,
    topics: Topics,
    qos_cycle: QoS,
}

impl Shared {
    /// The topic, QoS and retain flag of a message.
    fn route(&self, kind: Kind) -> (&str, QoS, bool) {
        match kind {
            Kind::Cycle => (&self.topics.cycle, self.qos_cycle, false),
            Kind::Point => (&self.topics.point, QoS::AtLeastOnce, false),
            Kind::Alarm => (&self.topics.alarm, QoS::AtLeastOnce, false),
            Kind::Status | Kind::Offline => (&self.topics.status, QoS::AtLeastOnce, true),
        }
    }

    fn counters(&self) -> MqttCounters {
        lock(&self.outbox).counters()
    }
}

/// A poisoned lock only means a panic elsewhere; the outbox stays consistent between calls.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The running sink; [`MqttClient::stop`] (or dropping it) ends it.
pub struct MqttClient {
    shared: Arc<Shared>,
    client: AsyncClient,
    broker: String,
    connection: Option<tokio::task::JoinHandle<()>>,
    runtime: Option<tokio::runtime::Runtime>,
}

impl MqttClient {
    /// What the sink has done so far.
    pub fn counters(&self) -> MqttCounters {
        self.shared.counters()
    }

    /// Whether the broker is connected now.
    pub fn is_connected(&self) -> bool {
        self.shared.connected.load(Ordering::Acquire)
    }

    /// Publishes the retained offline status after what is queued, waits (up to 2 s) for the
    /// broker to acknowledge it, disconnects and ends the runtime. Points still queued then
    /// are lost (see `points_queued_now` before). Blocks on the sink's runtime, so call it from
    /// a plain thread; from async code it only ends the runtime (and the broker publishes the
    /// last will).
    pub fn stop(mut self) {
        self.shut_down();
    }

    fn shut_down(&mut self) {
        let Some(runtime) = self.runtime.take() else {
            return;
        };
        if tokio::runtime::Handle::try_current().is_ok() {
            // Blocking here would panic (a runtime inside a runtime): no goodbye, the broker
            // publishes the last will when the socket closes.
            tracing::warn!(broker = %self.broker, "mqtt: stopped from async code; leaving without the offline status");
            runtime.shutdown_background();
            self.mark_disconnected();
            return;
        }
        let connected = {
            let mut o = lock(&self.shared.outbox);
            o.request_offline();
            o.connected
        };
        self.shared.wake.notify_one();
        // Without a connection there is nobody to tell: the broker has published the last
        // will already, or will when it notices.
        if connected && runtime.block_on(self.wait_offline_acked()) {
            let _ = self.client.try_disconnect();
            if let Some(task) = self.connection.take() {
                // The timer must be made inside the runtime, so inside the future.
                let _ =
                    runtime.block_on(async { tokio::time::timeout(DISCONNECT_WAIT, task).await });
            }
        } else if connected {
            // No DISCONNECT: closing the socket without one makes the broker publish the last
            // will, which is the same offline status.
            tracing::warn!(
                broker = %self.broker,
                "mqtt: the broker did not acknowledge the offline status within {STOP_WAIT:?}; closing the connection so it publishes the last will"
            );
        }
        runtime.shutdown_timeout(Duration::from_millis(200));
        self.mark_disconnected();
    }

    fn mark_disconnected(&self) {
        lock(&self.shared.outbox).set_connected(false);
        self.shared.connected.store(false, Ordering::Release);
    }

    /// Waits for the PubAck of the offline status, up to `STOP_WAIT`; whether it came.
    async fn wait_offline_acked(&self) -> bool {
        let shared = &self.shared;
        let acked = async {
            loop {
                let notified = shared.offline_acked.notified();
                if lock(&shared.outbox).offline == Offline::Acked {
                    return;
                }
                notified.await;
            }
        };
        tokio::time::timeout(STOP_WAIT, acked).await.is_ok()
    }
}

impl Drop for MqttClient {
    fn drop(&mut self) {
        self.shut_down();
    }
}

/// The core thread's end: queues cycles, points, alarms and the status without waiting for
/// the broker. Cheap to clone; every clone feeds the same sink.
#[derive(Clone)]
pub struct MqttFeed {
    shared: Arc<Shared>,
}

impl MqttFeed {
    /// A cycle's result on `<prefix>/cycle`: at most one per `cycle_interval` (the newest),
    /// dropped and counted while the broker is not connected.
    pub fn cycle<T: Serialize + ?Sized>(&self, value: &T) {
        if !self.shared.connected.load(Ordering::Acquire) {
            lock(&self.shared.outbox).counts.cycles_dropped_disconnected += 1;
            return;
        }
        self.push(Kind::Cycle, value);
    }

    /// An operating point on `<prefix>/point` (QoS 1): queued while the broker is away, kept
    /// until acknowledged; a point that finds the queue full of points is counted as dropped.
    pub fn point<T: Serialize + ?Sized>(&self, value: &T) {
        self.push(Kind::Point, value);
    }

    /// An alarm on `<prefix>/alarm` (QoS 1): queued like a point, but the oldest queued alarm
    /// makes room when the queue is full.
    pub fn alarm<T: Serialize + ?Sized>(&self, value: &T) {
        self.push(Kind::Alarm, value);
    }

    /// The run's status, retained in `<prefix>/status` beside `"state":"online"`. Only the
    /// newest is kept: it replaces one not yet sent.
    pub fn status<T: Serialize + ?Sized>(&self, value: &T) {
        self.push(Kind::Status, value);
    }

    /// What the sink has done so far.
    pub fn counters(&self) -> MqttCounters {
        self.shared.counters()
    }

    /// Whether the broker is connected now.
    pub fn is_connected(&self) -> bool {
        self.shared.connected.load(Ordering::Acquire)
    }

    fn push<T: Serialize + ?Sized>(&self, kind: Kind, value: &T) {
        let payload = encode(value);
        let woke = {
            let mut o = lock(&self.shared.outbox);
            match payload {
                Ok(payload) => o.push(kind, payload),
                Err(why) => {
                    o.reject(kind, why);
                    true
                }
            }
        };
        if woke {
            self.shared.wake.notify_one();
        }
    }
}

/// A valid spec for the unit tests.
#[cfg(test)]
fn test_spec() -> MqttSpec {
    MqttSpec {
        broker: "127.0.0.1:1883".into(),
        topic_prefix: "frictiond/rig1".into(),
        client_id: "frictiond-rig1".into(),
        qos_cycle: 0,
        cycle_interval: Duration::ZERO,
        username: None,
        password: None,
        queue_len: 100,
        keep_alive: Duration::from_secs(5),
        tls: None,
    }
}

#[cfg(test)]
mod tests {
    use super::test_spec as spec;
    use super::*;

    #[test]
    fn broker_addresses() {
        let ok = |s: &str| BrokerAddr::parse(s).unwrap();
        assert_eq!(
            ok("127.0.0.1:1883"),
            BrokerAddr {
                host: "127.0.0.1".into(),
                port: 1883
            }
        );
        assert_eq!(ok("broker.plant:8883").host, "broker.plant");
        assert_eq!(
            ok("[::1]:1883"),
            BrokerAddr {
                host: "[::1]".into(),
                port: 1883
            }
        );
        for bad in [
            "localhost",
            "host:abc",
            "host:0",
            "host:70000",
            ":1883",
            "::1:1883",
            "",
            "a b:1",
        ] {
            let e = BrokerAddr::parse(bad).unwrap_err().to_string();
            assert!(e.starts_with(&format!("mqtt.broker = \"{bad}\": ")), "{e}");
        }
    }

    #[test]
    fn the_spec_checks_guard_rumqttc_panics_and_bad_topics() {
        assert!(check(&spec()).is_ok());
        let bad = [
            MqttSpec {
                topic_prefix: "a/#".into(),
                ..spec()
            },
            MqttSpec {
                topic_prefix: "a/".into(),
                ..spec()
            },
            MqttSpec {
                qos_cycle: 2,
                ..spec()
            },
            MqttSpec {
                keep_alive: Duration::from_millis(500),
                ..spec()
            },
            MqttSpec {
                queue_len: 0,
                ..spec()
            },
            MqttSpec {
                password: Some("p".into()),
                ..spec()
            },
        ];
        for s in bad {
            assert!(check(&s).is_err(), "{s:?}");
        }
        let debug = format!(
            "{:?}",
            MqttSpec {
                username: Some("u".into()),
                password: Some("secret".into()),
                ..spec()
            }
        );
        assert!(
            !debug.contains("secret") && debug.contains("<redacted>"),
            "{debug}"
        );
    }
}
