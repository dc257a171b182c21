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

use std::collections::{HashMap, VecDeque};
use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use rumqttc::{
    AsyncClient, ConnectReturnCode, ConnectionError, Event, EventLoop, Incoming, LastWill,
    MqttOptions, NetworkOptions, Outgoing, QoS, Request, StateError, TlsConfiguration, TlsError,
    Transport,
};
use serde::Serialize;
use thiserror::Error;
use tokio::sync::Notify;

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

/// TLS to the broker: whom to trust, and who we are if the broker asks. The PEM texts are read
/// by the caller (`[mqtt] ca_file`, `cert_file`, `key_file`), so that the sink does no file I/O
/// and the key stays out of every log.
#[derive(Clone, PartialEq)]
pub struct MqttTls {
    /// The certificates (PEM) of the CAs that may have issued the broker's certificate.
    pub ca_pem: Vec<u8>,
    /// A client certificate chain and its private key (both PEM), for a broker that checks
    /// its clients' certificates.
    pub client: Option<(Vec<u8>, Vec<u8>)>,
}

impl fmt::Debug for MqttTls {
    /// The sizes only: the key must never reach a log.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MqttTls")
            .field("ca_pem_bytes", &self.ca_pem.len())
            .field("client_certificate", &self.client.is_some())
            .finish()
    }
}

/// The part of [`MqttTls`] that is wrong, named by its config key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TlsPart {
    Ca,
    Cert,
    Key,
}

impl TlsPart {
    /// The `[mqtt]` key the part comes from.
    pub fn key(self) -> &'static str {
        match self {
            TlsPart::Ca => "mqtt.ca_file",
            TlsPart::Cert => "mqtt.cert_file",
            TlsPart::Key => "mqtt.key_file",
        }
    }
}

/// Why an [`MqttTls`] cannot become a TLS client configuration.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{}: {reason}", part.key())]
pub struct TlsProblem {
    pub part: TlsPart,
    pub reason: String,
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
    let who = Who {
        broker: spec.broker.clone(),
        username: spec.username.clone(),
        client_id: spec.client_id.clone(),
        client_certificate: spec.tls.as_ref().is_some_and(|t| t.client.is_some()),
    };
    let connection = runtime.spawn(run_connection(eventloop, shared.clone(), who));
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

/// The rustls client configuration of `tls`, on the `ring` provider (built here rather than by
/// rumqttc, whose own builder needs a process-wide default provider), TLS 1.2 and 1.3.
pub fn tls_client_config(tls: &MqttTls) -> Result<rustls::ClientConfig, TlsProblem> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, PrivateKeyDer};

    let problem = |part, reason: String| TlsProblem { part, reason };
    let certificates = |part, pem: &[u8]| -> Result<Vec<CertificateDer<'static>>, TlsProblem> {
        let certs = CertificateDer::pem_slice_iter(pem)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| problem(part, format!("not a PEM certificate file ({e})")))?;
        if certs.is_empty() {
            return Err(problem(
                part,
                "holds no certificate (no -----BEGIN CERTIFICATE----- block)".into(),
            ));
        }
        Ok(certs)
    };
    let mut roots = rustls::RootCertStore::empty();
    // A system bundle may hold a certificate webpki cannot use; the others still count, as in
    // rustls-native-certs.
    let (added, _unusable) =
        roots.add_parsable_certificates(certificates(TlsPart::Ca, &tls.ca_pem)?);
    if added == 0 {
        return Err(problem(
            TlsPart::Ca,
            "holds no usable CA certificate".into(),
        ));
    }
    // rustls deprecates `ring` for its lack of post-quantum key exchange; the alternative,
    // aws-lc-rs, needs CMake and a C toolchain on every rig. A classical key exchange is the
    // one Mosquitto and most plant brokers offer today.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let builder = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| problem(TlsPart::Ca, format!("no TLS version to offer ({e})")))?
        .with_root_certificates(roots);
    let Some((cert_pem, key_pem)) = &tls.client else {
        return Ok(builder.with_no_client_auth());
    };
    let chain = certificates(TlsPart::Cert, cert_pem)?;
    let key = PrivateKeyDer::from_pem_slice(key_pem).map_err(|e| {
        problem(
            TlsPart::Key,
            format!("no private key in it (PKCS#8, PKCS#1 or SEC1 PEM): {e}"),
        )
    })?;
    builder
        .with_client_auth_cert(chain, key)
        .map_err(|e| match e {
            rustls::Error::InconsistentKeys(_) => problem(
                TlsPart::Key,
                format!("does not go with the certificate of mqtt.cert_file ({e})"),
            ),
            e => problem(TlsPart::Key, format!("cannot be used ({e})")),
        })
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

/// What the broker is told about us in the texts of the errors.
struct Who {
    broker: String,
    username: Option<String>,
    client_id: String,
    /// Whether we present a client certificate.
    client_certificate: bool,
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

/// Why the feed refused a value.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Rejected {
    Serialize(String),
    TooLarge(usize),
}

impl fmt::Display for Rejected {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Rejected::Serialize(e) => write!(f, "cannot be written as JSON: {e}"),
            Rejected::TooLarge(n) => write!(f, "is {n} bytes of JSON, over {MAX_PAYLOAD}"),
        }
    }
}

fn encode<T: Serialize + ?Sized>(value: &T) -> Result<Vec<u8>, Rejected> {
    let bytes = serde_json::to_vec(value).map_err(|e| Rejected::Serialize(e.to_string()))?;
    if bytes.len() > MAX_PAYLOAD {
        return Err(Rejected::TooLarge(bytes.len()));
    }
    Ok(bytes)
}

/// What a message is; its topic, QoS and retain flag follow from it ([`Shared::route`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Cycle,
    Point,
    Alarm,
    /// `online` with the latest status.
    Status,
    Offline,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Cycle => "cycle",
            Kind::Point => "point",
            Kind::Alarm => "alarm",
            Kind::Status => "status",
            Kind::Offline => "offline status",
        }
    }

    /// Whether a copy is kept while the message is on its way, to send it again.
    fn requeues(self) -> bool {
        matches!(self, Kind::Point | Kind::Alarm | Kind::Offline)
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct Msg {
    /// The order points and alarms were queued in, kept when they are requeued.
    seq: u64,
    kind: Kind,
    payload: Vec<u8>,
}

/// Where the offline status of [`MqttClient::stop`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Offline {
    NotRequested,
    Requested,
    Handed,
    Acked,
}

/// What the feeder should do next.
#[derive(Debug, PartialEq, Eq)]
enum Next {
    Send(Msg),
    /// Nothing to send before this time (a rate-limited cycle).
    At(Instant),
    /// Nothing to send until woken.
    Idle,
}

/// Counts kept in the outbox; the queue lengths come from the queues themselves.
#[derive(Debug, Clone, Default)]
struct Counts {
    connects: u64,
    connection_errors: u64,
    cycles_sent: u64,
    cycles_skipped_rate: u64,
    cycles_dropped_disconnected: u64,
    cycles_dropped_backlog: u64,
    points_sent: u64,
    points_dropped: u64,
    points_requeued: u64,
    alarms_sent: u64,
    alarms_dropped: u64,
    statuses_sent: u64,
    payloads_rejected: u64,
}

/// What the feed noted for the feeder to log, since the core thread logs nothing.
#[derive(Debug, Default)]
struct Notes {
    /// A drop for a full queue began an overflow (cleared when a message fits again).
    overflowing: bool,
    overflow_unlogged: bool,
    /// The first refused value of each kind.
    rejected: Vec<(Kind, Rejected)>,
    rejected_kinds_seen: Vec<Kind>,
}

/// Our bounded queue and the record of what rumqttc holds. The source of truth for points
/// and alarms: one leaves only when the broker acknowledged it, or to make room.
struct Outbox {
    queue_len: usize,
    cycle_interval: Duration,
    /// The start of `{"state":"online","client_id":"…"` (without the closing brace).
    online_head: String,
    points: VecDeque<Msg>,
    alarms: VecDeque<Msg>,
    cycles: VecDeque<Msg>,
    /// The latest status JSON, kept for every online message.
    status: Option<Vec<u8>>,
    /// A status newer than the one last sent is waiting.
    status_dirty: bool,
    /// A connection came up; its online status goes first.
    announce: bool,
    offline: Offline,
    /// Handed to rumqttc, oldest first, not yet written (`Outgoing::Publish`).
    handed: VecDeque<Msg>,
    /// Written with QoS 1, by packet id, not yet acknowledged.
    inflight: HashMap<u16, Msg>,
    /// Taken by rumqttc but held back for a packet id still in use (`Outgoing::AwaitAck`);
    /// written when that id is acknowledged. Does not happen with a broker that acknowledges
    /// in order, but would otherwise shift the mapping by one.
    collided: Option<Msg>,
    connected: bool,
    last_cycle_sent: Option<Instant>,
    next_seq: u64,
    /// Points and alarms in `points`/`alarms` or on their way.
    points_unacked: usize,
    alarms_unacked: usize,
    last_error: Option<String>,
    counts: Counts,
    notes: Notes,
}

impl Outbox {
    fn new(spec: &MqttSpec) -> Outbox {
        // Serialising a string cannot fail.
        let id = serde_json::to_string(&spec.client_id).unwrap_or_else(|_| "\"\"".into());
        Outbox {
            queue_len: spec.queue_len,
            cycle_interval: spec.cycle_interval,
            online_head: format!(r#"{{"state":"online","client_id":{id}"#),
            // Room for a typical outage up front, so queuing does not reallocate then.
            points: VecDeque::with_capacity(spec.queue_len.min(4096)),
            alarms: VecDeque::new(),
            cycles: VecDeque::with_capacity(CYCLE_BACKLOG),
            status: None,
            status_dirty: false,
            announce: false,
            offline: Offline::NotRequested,
            handed: VecDeque::with_capacity(WINDOW),
            inflight: HashMap::with_capacity(WINDOW),
            collided: None,
            connected: false,
            last_cycle_sent: None,
            next_seq: 0,
            points_unacked: 0,
            alarms_unacked: 0,
            last_error: None,
            counts: Counts::default(),
            notes: Notes::default(),
        }
    }

    fn counters(&self) -> MqttCounters {
        let c = &self.counts;
        MqttCounters {
            connected: self.connected,
            connects: c.connects,
            connection_errors: c.connection_errors,
            last_error: self.last_error.clone(),
            cycles_sent: c.cycles_sent,
            cycles_skipped_rate: c.cycles_skipped_rate,
            cycles_dropped_disconnected: c.cycles_dropped_disconnected,
            cycles_dropped_backlog: c.cycles_dropped_backlog,
            points_sent: c.points_sent,
            points_queued_now: self.points_unacked as u64,
            points_dropped: c.points_dropped,
            points_requeued: c.points_requeued,
            alarms_sent: c.alarms_sent,
            alarms_queued_now: self.alarms_unacked as u64,
            alarms_dropped: c.alarms_dropped,
            statuses_sent: c.statuses_sent,
            payloads_rejected: c.payloads_rejected,
        }
    }

    fn set_connected(&mut self, connected: bool) {
        self.connected = connected;
    }

    /// Messages rumqttc holds for us: the window's fill.
    fn in_transit(&self) -> usize {
        self.handed.len() + self.inflight.len() + usize::from(self.collided.is_some())
    }

    fn seq(&mut self) -> u64 {
        self.next_seq += 1;
        self.next_seq
    }

    /// Queues a message from the feed; whether the feeder has something new to look at.
    fn push(&mut self, kind: Kind, payload: Vec<u8>) -> bool {
        let seq = self.seq();
        let msg = Msg { seq, kind, payload };
        match kind {
            Kind::Cycle => self.push_cycle(msg),
            Kind::Point | Kind::Alarm => self.push_queued(msg),
            Kind::Status => self.push_status(msg.payload),
            // The feed has no offline status to give.
            Kind::Offline => false,
        }
    }

    fn push_cycle(&mut self, msg: Msg) -> bool {
        if !self.connected || self.offline != Offline::NotRequested {
            self.counts.cycles_dropped_disconnected += 1;
            return false;
        }
        if !self.cycle_interval.is_zero() {
            // The newest of an interval wins: the one waiting is replaced.
            if self.cycles.pop_front().is_some() {
                self.counts.cycles_skipped_rate += 1;
            }
        } else if self.cycles.len() >= CYCLE_BACKLOG {
            self.cycles.pop_front();
            self.counts.cycles_dropped_backlog += 1;
        }
        self.cycles.push_back(msg);
        true
    }

    /// A point or an alarm. In a full queue the oldest queued alarm makes room (alarms are
    /// transient; a point is a measurement); a point that still finds no room is dropped and
    /// counted, as is an alarm.
    fn push_queued(&mut self, msg: Msg) -> bool {
        if self.points_unacked + self.alarms_unacked >= self.queue_len {
            if self.alarms.pop_front().is_some() {
                self.alarms_unacked -= 1;
                self.counts.alarms_dropped += 1;
            } else {
                match msg.kind {
                    Kind::Point => self.counts.points_dropped += 1,
                    _ => self.counts.alarms_dropped += 1,
                }
                self.note_overflow();
                return true;
            }
            self.note_overflow();
        } else {
            self.notes.overflowing = false;
        }
        match msg.kind {
            Kind::Point => {
                self.points_unacked += 1;
                self.points.push_back(msg);
            }
            _ => {
                self.alarms_unacked += 1;
                self.alarms.push_back(msg);
            }
        }
        true
    }

    fn note_overflow(&mut self) {
        if !self.notes.overflowing {
            self.notes.overflowing = true;
            self.notes.overflow_unlogged = true;
        }
    }

    fn push_status(&mut self, payload: Vec<u8>) -> bool {
        if self.offline != Offline::NotRequested {
            return false;
        }
        self.status = Some(payload);
        self.status_dirty = true;
        true
    }

    /// Counts a value the feed refused, and notes the first of each kind for the log.
    fn reject(&mut self, kind: Kind, why: Rejected) {
        self.counts.payloads_rejected += 1;
        match kind {
            Kind::Point => self.counts.points_dropped += 1,
            Kind::Alarm => self.counts.alarms_dropped += 1,
            Kind::Cycle | Kind::Status | Kind::Offline => {}
        }
        if !self.notes.rejected_kinds_seen.contains(&kind) {
            self.notes.rejected_kinds_seen.push(kind);
            self.notes.rejected.push((kind, why));
        }
    }

    fn request_offline(&mut self) {
        if self.offline == Offline::NotRequested {
            self.offline = Offline::Requested;
        }
    }

    /// The next message to hand to rumqttc, in this order: the online status of a new
    /// connection (it must come first), a newer status, the points and alarms in the order
    /// they came, then (unless stopping) a cycle when its interval allows, and when stopping
    /// the offline status after everything queued.
    fn next(&mut self, now: Instant) -> Next {
        if !self.connected || self.in_transit() >= WINDOW {
            return Next::Idle;
        }
        if self.announce || self.status_dirty {
            self.announce = false;
            self.status_dirty = false;
            let payload = self.online_payload();
            let seq = self.seq();
            return Next::Send(Msg {
                seq,
                kind: Kind::Status,
                payload,
            });
        }
        if let Some(msg) = self.pop_queued() {
            return Next::Send(msg);
        }
        if self.offline != Offline::NotRequested {
            return self.next_offline();
        }
        self.next_cycle(now)
    }

    fn online_payload(&self) -> Vec<u8> {
        let mut p = Vec::with_capacity(
            self.online_head.len() + 12 + self.status.as_ref().map_or(0, Vec::len),
        );
        p.extend_from_slice(self.online_head.as_bytes());
        if let Some(status) = &self.status {
            p.extend_from_slice(br#","status":"#);
            p.extend_from_slice(status);
        }
        p.push(b'}');
        p
    }

    /// The older of the first queued point and the first queued alarm.
    fn pop_queued(&mut self) -> Option<Msg> {
        let point = self.points.front().map(|m| m.seq);
        let alarm = self.alarms.front().map(|m| m.seq);
        match (point, alarm) {
            (Some(p), Some(a)) if a < p => self.alarms.pop_front(),
            (Some(_), _) => self.points.pop_front(),
            (None, Some(_)) => self.alarms.pop_front(),
            (None, None) => None,
        }
    }

    fn next_offline(&mut self) -> Next {
        if self.offline != Offline::Requested {
            return Next::Idle;
        }
        self.offline = Offline::Handed;
        let seq = self.seq();
        Next::Send(Msg {
            seq,
            kind: Kind::Offline,
            payload: OFFLINE.to_vec(),
        })
    }

    fn next_cycle(&mut self, now: Instant) -> Next {
        if self.cycles.is_empty() {
            return Next::Idle;
        }
        if let Some(last) = self.last_cycle_sent {
            let due = last + self.cycle_interval;
            if now < due {
                return Next::At(due);
            }
        }
        self.last_cycle_sent = Some(now);
        self.cycles.pop_front().map_or(Next::Idle, Next::Send)
    }

    /// A message the feeder could not hand over goes back where it came from.
    fn unhand(&mut self, msg: Msg) {
        match msg.kind {
            Kind::Point => self.points.push_front(msg),
            Kind::Alarm => self.alarms.push_front(msg),
            Kind::Cycle => self.cycles.push_front(msg),
            Kind::Status => self.status_dirty = true,
            Kind::Offline => self.offline = Offline::Requested,
        }
    }

    /// A connection is up (CONNACK): its online status goes out first.
    fn on_connected(&mut self) {
        self.connected = true;
        self.announce = true;
        self.counts.connects += 1;
    }

    /// Follows rumqttc's events: a written message moves from `handed` to `inflight` (or is
    /// done, at QoS 0), an acknowledged one is done. Whether the window got room.
    fn on_event(&mut self, event: &Event) -> bool {
        match event {
            Event::Outgoing(Outgoing::Publish(pkid)) => {
                let msg = match self.collided.take() {
                    Some(m) => Some(m),
                    None => self.handed.pop_front(),
                };
                let Some(msg) = msg else {
                    tracing::error!(
                        pkid,
                        "mqtt: rumqttc wrote a publish the outbox did not hand it"
                    );
                    return false;
                };
                if *pkid == 0 {
                    self.done(msg);
                    true
                } else {
                    self.inflight.insert(*pkid, msg);
                    false
                }
            }
            Event::Outgoing(Outgoing::AwaitAck(pkid)) => {
                tracing::debug!(pkid, "mqtt: packet id collision, rumqttc waits for its ack");
                self.collided = self.handed.pop_front();
                false
            }
            Event::Incoming(Incoming::PubAck(ack)) => match self.inflight.remove(&ack.pkid) {
                Some(msg) => {
                    self.done(msg);
                    true
                }
                None => false,
            },
            _ => false,
        }
    }

    /// A message the broker has (QoS 1) or that is written (QoS 0).
    fn done(&mut self, msg: Msg) {
        match msg.kind {
            Kind::Cycle => self.counts.cycles_sent += 1,
            Kind::Point => {
                self.counts.points_sent += 1;
                self.points_unacked -= 1;
            }
            Kind::Alarm => {
                self.counts.alarms_sent += 1;
                self.alarms_unacked -= 1;
            }
            Kind::Status => self.counts.statuses_sent += 1,
            Kind::Offline => self.offline = Offline::Acked,
        }
    }

    /// After `EventLoop::poll` failed. rumqttc has already moved its unacknowledged publishes
    /// and the requests left in its channel to `pending` (`EventLoop::clean`, for an error on
    /// an established connection; a failed connect leaves both alone). `events` are those it
    /// had buffered and not yielded; `pending` is rumqttc's copy, taken away so it replays
    /// nothing itself.
    ///
    /// `pending` holds the unacknowledged publishes (as many as `inflight` once the events
    /// are applied) and then the front of `handed` that was still in the channel. Whatever
    /// the feeder handed after that drain is still in the channel, stays in `handed`, and is
    /// written first on the next connection. Everything else that is ours goes back to the
    /// front of its queue, oldest first; cycles are dropped, the status is sent anew with the
    /// next online message.
    fn on_disconnect(
        &mut self,
        events: impl IntoIterator<Item = Event>,
        pending: VecDeque<Request>,
    ) {
        for event in events {
            self.on_event(&event);
        }
        self.connected = false;
        let taken = pending
            .iter()
            .filter(|r| matches!(r, Request::Publish(_)))
            .count();
        let drained = taken
            .saturating_sub(self.inflight.len())
            .min(self.handed.len());
        let mut back: Vec<Msg> = self.inflight.drain().map(|(_, m)| m).collect();
        back.extend(self.handed.drain(..drained));
        back.extend(self.collided.take());
        back.sort_by_key(|m| m.seq);
        for msg in back.into_iter().rev() {
            self.requeue(msg);
        }
        self.counts.cycles_dropped_disconnected += self.cycles.len() as u64;
        self.cycles.clear();
    }

    fn requeue(&mut self, msg: Msg) {
        match msg.kind {
            Kind::Point => {
                self.counts.points_requeued += 1;
                self.points.push_front(msg);
            }
            Kind::Alarm => self.alarms.push_front(msg),
            Kind::Cycle => self.counts.cycles_dropped_disconnected += 1,
            Kind::Status => {}
            Kind::Offline => self.offline = Offline::Requested,
        }
    }

    fn on_error(&mut self, text: String) {
        self.counts.connection_errors += 1;
        self.last_error = Some(text);
    }
}

/// The feeder task: hands the outbox's messages to rumqttc while the window has room.
async fn run_feeder(shared: Arc<Shared>, client: AsyncClient) {
    loop {
        let next = hand_over(&shared, &client);
        log_notes(&shared);
        match next {
            Some(at) => {
                tokio::select! {
                    _ = shared.wake.notified() => {}
                    _ = tokio::time::sleep_until(at.into()) => {}
                }
            }
            None => shared.wake.notified().await,
        }
    }
}

/// Hands messages over one lock at a time, so the core thread never waits for more than one;
/// returns when the next one is due, if that is a time.
fn hand_over(shared: &Shared, client: &AsyncClient) -> Option<Instant> {
    loop {
        let mut o = lock(&shared.outbox);
        let mut msg = match o.next(Instant::now()) {
            Next::Send(msg) => msg,
            Next::At(at) => return Some(at),
            Next::Idle => return None,
        };
        let (topic, qos, retain) = shared.route(msg.kind);
        // Only what may be sent again keeps its copy.
        let payload = if msg.kind.requeues() {
            msg.payload.clone()
        } else {
            std::mem::take(&mut msg.payload)
        };
        match client.try_publish(topic, qos, retain, payload) {
            Ok(()) => o.handed.push_back(msg),
            Err(e) => {
                // The channel has room for the window, and the topics were checked, so this
                // is the runtime ending; the message stays ours.
                tracing::debug!(error = %e, "mqtt: rumqttc took no request");
                o.unhand(msg);
                return Some(Instant::now() + Duration::from_millis(50));
            }
        }
    }
}

/// Logs what the feed noted: the start of an overflow, the first refused value of each kind.
fn log_notes(shared: &Shared) {
    let (overflow, rejected, queue_len) = {
        let mut o = lock(&shared.outbox);
        let overflow = std::mem::take(&mut o.notes.overflow_unlogged);
        (overflow, std::mem::take(&mut o.notes.rejected), o.queue_len)
    };
    if overflow {
        tracing::warn!(
            "mqtt: the queue of {queue_len} points and alarms is full: the oldest alarms make room, then new points are dropped (counted in points_dropped)"
        );
    }
    for (kind, why) in rejected {
        tracing::error!(
            "mqtt: a {} {why}; it is dropped (counted in payloads_rejected)",
            kind.name()
        );
    }
}

/// The class of a connection failure: each is logged once per outage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Failure {
    /// The broker refused the credentials; retried every `AUTH_RETRY`.
    Credentials,
    /// The broker refused the connection for another reason (client id, protocol).
    Refused,
    /// The TLS handshake failed: a certificate that is not trusted, or not for this host, or a
    /// client certificate the broker refused. Not a network fault, so it is logged as an error.
    Tls,
    /// No connection, or it broke.
    Network,
}

/// The reconnect backoff and what of the current outage has been logged.
#[derive(Debug)]
struct Retry {
    backoff: Duration,
    logged: Option<Failure>,
    failures: u64,
}

impl Default for Retry {
    fn default() -> Retry {
        Retry {
            backoff: BACKOFF_FIRST,
            logged: None,
            failures: 0,
        }
    }
}

impl Retry {
    /// A failure: whether to log it (the first of its class in this outage) and how long to
    /// wait before the next attempt. A connection that was up is retried after the first
    /// step, since the broker is probably back at once (a restart).
    fn failed(&mut self, failure: Failure, was_connected: bool) -> (bool, Duration) {
        self.failures += 1;
        let log = self.logged != Some(failure);
        self.logged = Some(failure);
        if was_connected {
            self.backoff = BACKOFF_FIRST;
        }
        let delay = match failure {
            Failure::Credentials => AUTH_RETRY,
            Failure::Refused | Failure::Network | Failure::Tls => self.backoff,
        };
        self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
        (log, delay)
    }

    /// A connection is up; the failures it ends (0 for the first connection that worked).
    fn connected(&mut self) -> u64 {
        self.backoff = BACKOFF_FIRST;
        self.logged = None;
        std::mem::take(&mut self.failures)
    }
}

/// The connection task: polls rumqttc's event loop, which connects, writes what the feeder
/// handed, reads the acks and pings; never cancelled mid-poll (rumqttc's poll is not
/// cancellation-safe), it ends on our DISCONNECT or with the runtime.
async fn run_connection(mut eventloop: EventLoop, shared: Arc<Shared>, who: Who) {
    let mut retry = Retry::default();
    loop {
        match eventloop.poll().await {
            Ok(Event::Outgoing(Outgoing::Disconnect)) => break,
            Ok(Event::Incoming(Incoming::ConnAck(_))) => on_connack(&shared, &who, &mut retry),
            Ok(event) => on_event(&shared, &event),
            Err(ConnectionError::RequestsDone) => break,
            Err(e) => {
                let delay = on_error(&shared, &who, &mut retry, &mut eventloop, &e);
                tokio::time::sleep(delay).await;
            }
        }
    }
}

fn on_connack(shared: &Shared, who: &Who, retry: &mut Retry) {
    let queued = {
        let mut o = lock(&shared.outbox);
        o.on_connected();
        o.points_unacked + o.alarms_unacked
    };
    shared.connected.store(true, Ordering::Release);
    shared.wake.notify_one();
    match retry.connected() {
        0 => tracing::info!("mqtt broker {}: connected as \"{}\"", who.broker, who.client_id),
        n => tracing::info!(
            "mqtt broker {}: connected again after {n} failed attempts; {queued} points and alarms to send",
            who.broker
        ),
    }
}

fn on_event(shared: &Shared, event: &Event) {
    let (room, offline_acked) = {
        let mut o = lock(&shared.outbox);
        let room = o.on_event(event);
        (room, room && o.offline == Offline::Acked)
    };
    if room {
        shared.wake.notify_one();
    }
    if offline_acked {
        shared.offline_acked.notify_one();
    }
}

/// A failed poll: takes back what rumqttc held, records and (once per outage) logs the error,
/// and says how long to wait.
fn on_error(
    shared: &Shared,
    who: &Who,
    retry: &mut Retry,
    eventloop: &mut EventLoop,
    e: &ConnectionError,
) -> Duration {
    let (failure, detail) = describe(who, e);
    let (was_connected, queued, text) = {
        let mut o = lock(&shared.outbox);
        let was_connected = o.connected;
        let pending = std::mem::take(&mut eventloop.pending);
        // A collided publish is in neither `pending` nor rumqttc's next session; left set, it
        // would stop rumqttc taking requests for good.
        eventloop.state.collision = None;
        o.on_disconnect(eventloop.state.events.drain(..), pending);
        let text = if was_connected {
            format!(
                "mqtt broker {}: connection lost ({detail}); retrying",
                who.broker
            )
        } else {
            failure_text(who, failure, &detail)
        };
        o.on_error(text.clone());
        (was_connected, o.points_unacked + o.alarms_unacked, text)
    };
    shared.connected.store(false, Ordering::Release);
    let (log, delay) = retry.failed(failure, was_connected);
    match (log, failure) {
        (true, Failure::Credentials | Failure::Tls) => tracing::error!("{text}"),
        (true, _) => tracing::warn!("{text} ({queued} points and alarms queued)"),
        (false, _) => tracing::debug!("{text}"),
    }
    delay
}

/// The text of a failure at connect time.
fn failure_text(who: &Who, failure: Failure, detail: &str) -> String {
    let b = &who.broker;
    match (failure, &who.username) {
        (Failure::Credentials, Some(user)) => format!(
            "mqtt broker {b} refused the credentials of user \"{user}\" ({detail}): check mqtt.username and mqtt.password_file"
        ),
        (Failure::Credentials, None) => format!(
            "mqtt broker {b} refused an anonymous connection ({detail}): set mqtt.username and mqtt.password_file"
        ),
        (Failure::Refused, _) => format!("mqtt broker {b} refused the connection: {detail}"),
        (Failure::Tls, _) => format!("mqtt broker {b}: TLS: {detail}; retrying"),
        (Failure::Network, _) => format!("mqtt broker {b}: {detail}; retrying"),
    }
}

/// The class of a connection error and the words for it.
fn describe(who: &Who, e: &ConnectionError) -> (Failure, String) {
    if let Some(io) = io_error(e) {
        // tokio-rustls reports a failed handshake, and an alert the broker sends after it (TLS
        // 1.3 checks the client's certificate only then), as an I/O error around the rustls
        // error.
        if let Some(tls) = io.get_ref().and_then(|i| i.downcast_ref::<rustls::Error>()) {
            return (Failure::Tls, describe_tls(who, tls));
        }
        let kind = io.kind();
        // A plain MQTT listener reads the ClientHello as a broken packet and hangs up; so may
        // a broker that is going down, so this stays a network failure, with the hint.
        if matches!(e, ConnectionError::Tls(_))
            && matches!(
                kind,
                std::io::ErrorKind::UnexpectedEof | std::io::ErrorKind::ConnectionReset
            )
        {
            return (Failure::Network, HUNG_UP_IN_HANDSHAKE.into());
        }
        if kind == std::io::ErrorKind::ConnectionRefused {
            return (Failure::Network, "connection refused".into());
        }
        return (Failure::Network, io.to_string());
    }
    match e {
        ConnectionError::ConnectionRefused(code) => describe_refusal(who, *code),
        ConnectionError::Tls(TlsError::DNSName(_)) => (
            Failure::Tls,
            "the host of mqtt.broker is not a DNS name or an IP address a certificate can name"
                .into(),
        ),
        ConnectionError::Tls(other) => (Failure::Tls, other.to_string()),
        ConnectionError::NetworkTimeout => (
            Failure::Network,
            format!("no answer within {CONNECT_TIMEOUT_S} s"),
        ),
        ConnectionError::FlushTimeout => (Failure::Network, "sending timed out".into()),
        ConnectionError::MqttState(StateError::ConnectionAborted) => {
            (Failure::Network, "the broker closed the connection".into())
        }
        ConnectionError::MqttState(StateError::AwaitPingResp) => (
            Failure::Network,
            "no ping response within the keep-alive".into(),
        ),
        ConnectionError::MqttState(s) => (Failure::Network, format!("protocol error: {s}")),
        other => (Failure::Network, other.to_string()),
    }
}

/// The I/O error inside a connection error, wherever rumqttc put it.
fn io_error(e: &ConnectionError) -> Option<&std::io::Error> {
    match e {
        ConnectionError::Io(io)
        | ConnectionError::Tls(TlsError::Io(io))
        | ConnectionError::MqttState(StateError::Io(io))
        | ConnectionError::MqttState(StateError::Deserialization(rumqttc::Error::Io(io))) => {
            Some(io)
        }
        _ => None,
    }
}

const HUNG_UP_IN_HANDSHAKE: &str = "the broker closed the connection during the TLS handshake (is the port of mqtt.broker its TLS listener?)";

/// The words for a failed TLS handshake, with the key to check.
fn describe_tls(who: &Who, e: &rustls::Error) -> String {
    use rustls::{AlertDescription as Alert, CertificateError as Cert, Error as E};
    let host = who
        .broker
        .rsplit_once(':')
        .map_or(who.broker.as_str(), |(h, _)| h);
    match e {
        E::InvalidCertificate(Cert::UnknownIssuer | Cert::BadSignature) => {
            format!("the broker's certificate was not issued by a CA of mqtt.ca_file ({e})")
        }
        E::InvalidCertificate(Cert::NotValidForName | Cert::NotValidForNameContext { .. }) => {
            format!("the broker's certificate is not issued for {host}: mqtt.broker must name a host or address the certificate lists ({e})")
        }
        // A rig without a battery-backed clock may boot into 1970 or into the past.
        E::InvalidCertificate(
            Cert::Expired
            | Cert::ExpiredContext { .. }
            | Cert::NotValidYet
            | Cert::NotValidYetContext { .. },
        ) => format!(
            "the broker's certificate is not valid at this machine's time; check the clock, then the certificate ({e})"
        ),
        E::InvalidCertificate(_) => format!("the broker's certificate is not valid ({e})"),
        E::AlertReceived(Alert::CertificateRequired) if !who.client_certificate => format!(
            "the broker wants a client certificate: set mqtt.cert_file and mqtt.key_file ({e})"
        ),
        // Also what a broker sends when it shares no TLS version or cipher suite with us.
        E::AlertReceived(Alert::HandshakeFailure) if !who.client_certificate => format!(
            "the broker refused the handshake: it may want a client certificate (mqtt.cert_file and mqtt.key_file), or share no TLS version or cipher suite with us (TLS 1.2 or 1.3, ECDHE) ({e})"
        ),
        E::AlertReceived(
            Alert::BadCertificate
            | Alert::UnknownCA
            | Alert::CertificateUnknown
            | Alert::CertificateExpired
            | Alert::CertificateRevoked
            | Alert::UnsupportedCertificate
            | Alert::AccessDenied,
        ) if who.client_certificate => {
            format!("the broker refused the client certificate of mqtt.cert_file ({e})")
        }
        E::AlertReceived(Alert::HandshakeFailure) => format!(
            "the broker refused the handshake: it may refuse the client certificate of mqtt.cert_file, or share no TLS version or cipher suite with us (TLS 1.2 or 1.3, ECDHE) ({e})"
        ),
        E::InvalidMessage(_)
        | E::InappropriateHandshakeMessage { .. }
        | E::InappropriateMessage { .. } => format!(
            "the broker does not answer in TLS; is the port of mqtt.broker its TLS listener? ({e})"
        ),
        other => other.to_string(),
    }
}

fn describe_refusal(who: &Who, code: ConnectReturnCode) -> (Failure, String) {
    match code {
        ConnectReturnCode::NotAuthorized => (Failure::Credentials, "not authorised".into()),
        ConnectReturnCode::BadUserNamePassword => {
            (Failure::Credentials, "bad user name or password".into())
        }
        ConnectReturnCode::BadClientId => (
            Failure::Refused,
            format!(
                "client id \"{}\" rejected; check mqtt.client_id",
                who.client_id
            ),
        ),
        ConnectReturnCode::RefusedProtocolVersion => (
            Failure::Refused,
            "it does not speak MQTT 3.1.1; retrying".into(),
        ),
        ConnectReturnCode::ServiceUnavailable => {
            (Failure::Refused, "server unavailable; retrying".into())
        }
        ConnectReturnCode::Success => (Failure::Refused, "CONNACK success as an error".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> MqttSpec {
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

    fn outbox(queue_len: usize, cycle_interval: Duration) -> Outbox {
        let mut o = Outbox::new(&MqttSpec {
            queue_len,
            cycle_interval,
            ..spec()
        });
        o.on_connected();
        // The online status of the connection.
        assert!(matches!(
            o.next(Instant::now()),
            Next::Send(Msg {
                kind: Kind::Status,
                ..
            })
        ));
        o
    }

    /// Hands over what the outbox has, as the feeder does, and returns the kinds and payloads.
    fn hand_all(o: &mut Outbox) -> Vec<(Kind, String)> {
        let mut out = Vec::new();
        while let Next::Send(m) = o.next(Instant::now()) {
            out.push((m.kind, String::from_utf8(m.payload.clone()).unwrap()));
            o.handed.push_back(m);
        }
        out
    }

    fn publish() -> Request {
        Request::Publish(rumqttc::Publish::new("t", QoS::AtLeastOnce, vec![]))
    }

    fn written(pkid: u16) -> Event {
        Event::Outgoing(Outgoing::Publish(pkid))
    }

    fn acked(pkid: u16) -> Event {
        Event::Incoming(Incoming::PubAck(rumqttc::PubAck::new(pkid)))
    }

    fn payloads(q: &VecDeque<Msg>) -> Vec<String> {
        q.iter()
            .map(|m| String::from_utf8(m.payload.clone()).unwrap())
            .collect()
    }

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

    #[test]
    fn a_full_queue_drops_the_oldest_alarm_before_any_point() {
        let mut o = outbox(3, Duration::ZERO);
        o.push(Kind::Alarm, b"a1".to_vec());
        o.push(Kind::Point, b"p1".to_vec());
        o.push(Kind::Point, b"p2".to_vec());
        // Full: the alarm makes room for the point.
        o.push(Kind::Point, b"p3".to_vec());
        assert_eq!(payloads(&o.points), ["p1", "p2", "p3"]);
        assert!(o.alarms.is_empty());
        // Full of points: a new point or alarm is dropped and counted.
        o.push(Kind::Point, b"p4".to_vec());
        o.push(Kind::Alarm, b"a2".to_vec());
        let c = o.counters();
        assert_eq!(
            (c.points_dropped, c.alarms_dropped, c.points_queued_now),
            (1, 2, 3)
        );
        assert!(o.notes.overflow_unlogged);
        assert_eq!(
            hand_all(&mut o),
            [
                (Kind::Point, "p1".into()),
                (Kind::Point, "p2".into()),
                (Kind::Point, "p3".into())
            ]
        );
    }

    #[test]
    fn points_and_alarms_go_out_in_the_order_they_came() {
        let mut o = outbox(10, Duration::ZERO);
        o.push(Kind::Point, b"p1".to_vec());
        o.push(Kind::Alarm, b"a1".to_vec());
        o.push(Kind::Point, b"p2".to_vec());
        let kinds: Vec<String> = hand_all(&mut o).into_iter().map(|(_, p)| p).collect();
        assert_eq!(kinds, ["p1", "a1", "p2"]);
    }

    #[test]
    fn a_point_stays_until_its_puback_and_is_requeued_in_order_on_an_error() {
        let mut o = outbox(10, Duration::ZERO);
        for p in ["p1", "p2", "p3", "p4"] {
            o.push(Kind::Point, p.as_bytes().to_vec());
        }
        hand_all(&mut o);
        o.push(Kind::Point, b"p5".to_vec());
        // A QoS 1 write frees no room in the window; its ack does.
        assert!(!o.on_event(&written(1)) && !o.on_event(&written(2)));
        assert!(o.on_event(&acked(1)));
        assert_eq!(o.counters().points_sent, 1);
        // The connection breaks: p2 was written (unacknowledged), p3 drained from rumqttc's
        // channel, p4 still in it (handed after the drain), and p3's write event buffered.
        o.on_disconnect([written(3)], VecDeque::from([publish(), publish()]));
        assert!(!o.connected);
        assert_eq!(payloads(&o.points), ["p2", "p3", "p5"]);
        assert_eq!(payloads(&o.handed), ["p4"]);
        let c = o.counters();
        assert_eq!(
            (c.points_requeued, c.points_queued_now, c.points_sent),
            (2, 4, 1)
        );
        // Next connection: p4 (in the channel) is written first, then the online status and
        // the requeued points.
        o.on_connected();
        let next = hand_all(&mut o);
        assert_eq!(next[0].0, Kind::Status);
        assert_eq!(
            next[1..]
                .iter()
                .map(|(_, p)| p.as_str())
                .collect::<Vec<_>>(),
            ["p2", "p3", "p5"]
        );
        for pkid in 4..8 {
            o.on_event(&written(pkid));
        }
        o.on_event(&written(8));
        for pkid in 4..9 {
            o.on_event(&acked(pkid));
        }
        let c = o.counters();
        assert_eq!(
            (c.points_sent, c.points_queued_now, c.statuses_sent),
            (5, 0, 1)
        );
    }

    #[test]
    fn a_collided_publish_is_tracked_and_requeued() {
        let mut o = outbox(10, Duration::ZERO);
        o.push(Kind::Point, b"p1".to_vec());
        o.push(Kind::Point, b"p2".to_vec());
        hand_all(&mut o);
        o.on_event(&written(1));
        o.on_event(&Event::Outgoing(Outgoing::AwaitAck(1)));
        assert_eq!(
            o.collided.as_ref().map(|m| m.payload.clone()),
            Some(b"p2".to_vec())
        );
        o.on_disconnect([], VecDeque::from([publish()]));
        assert_eq!(payloads(&o.points), ["p1", "p2"]);
        assert!(o.handed.is_empty() && o.collided.is_none());
    }

    #[test]
    fn cycles_are_rate_limited_with_the_newest_winning() {
        let mut o = outbox(10, Duration::from_secs(1));
        let t0 = Instant::now();
        o.push(Kind::Cycle, b"c1".to_vec());
        assert!(matches!(
            o.next(t0),
            Next::Send(Msg {
                kind: Kind::Cycle,
                ..
            })
        ));
        o.push(Kind::Cycle, b"c2".to_vec());
        o.push(Kind::Cycle, b"c3".to_vec());
        assert_eq!(
            o.next(t0 + Duration::from_millis(10)),
            Next::At(t0 + Duration::from_secs(1))
        );
        match o.next(t0 + Duration::from_secs(1)) {
            Next::Send(m) => assert_eq!(m.payload, b"c3"),
            other => panic!("{other:?}"),
        }
        assert_eq!(o.counters().cycles_skipped_rate, 1);
    }

    #[test]
    fn cycles_while_disconnected_are_dropped_and_counted() {
        let mut o = outbox(10, Duration::ZERO);
        o.push(Kind::Cycle, b"c1".to_vec());
        o.on_disconnect([], VecDeque::new());
        o.push(Kind::Cycle, b"c2".to_vec());
        assert_eq!(o.counters().cycles_dropped_disconnected, 2);
        assert!(o.cycles.is_empty());
    }

    #[test]
    fn the_newest_status_replaces_an_unsent_one_and_rides_in_the_online_message() {
        let mut o = Outbox::new(&spec());
        o.push(Kind::Status, br#"{"n":1}"#.to_vec());
        o.push(Kind::Status, br#"{"n":2}"#.to_vec());
        o.on_connected();
        let sent = hand_all(&mut o);
        assert_eq!(
            sent,
            [(
                Kind::Status,
                r#"{"state":"online","client_id":"frictiond-rig1","status":{"n":2}}"#.into()
            )]
        );
    }

    #[test]
    fn stopping_sends_the_offline_status_after_the_queued_points() {
        let mut o = outbox(10, Duration::ZERO);
        o.push(Kind::Point, b"p1".to_vec());
        o.request_offline();
        o.push(Kind::Status, b"{}".to_vec());
        let sent = hand_all(&mut o);
        assert_eq!(
            sent,
            [
                (Kind::Point, "p1".into()),
                (Kind::Offline, r#"{"state":"offline"}"#.into())
            ]
        );
        o.on_event(&written(1));
        o.on_event(&written(2));
        o.on_event(&acked(1));
        assert_eq!(o.offline, Offline::Handed);
        o.on_event(&acked(2));
        assert_eq!(o.offline, Offline::Acked);
    }

    #[test]
    fn refused_values_are_counted_as_dropped() {
        let mut o = outbox(10, Duration::ZERO);
        let big = "x".repeat(MAX_PAYLOAD + 1);
        let why = encode(&big).unwrap_err();
        assert!(matches!(why, Rejected::TooLarge(_)));
        o.reject(Kind::Point, why);
        let c = o.counters();
        assert_eq!(
            (c.points_dropped, c.payloads_rejected, c.points_queued_now),
            (1, 1, 0)
        );
    }

    #[test]
    fn credentials_are_retried_slowly_and_logged_once_per_outage() {
        let mut r = Retry::default();
        assert_eq!(r.failed(Failure::Network, false), (true, BACKOFF_FIRST));
        assert_eq!(
            r.failed(Failure::Network, false),
            (false, BACKOFF_FIRST * 2)
        );
        assert_eq!(r.failed(Failure::Credentials, false), (true, AUTH_RETRY));
        assert_eq!(r.failed(Failure::Credentials, false), (false, AUTH_RETRY));
        for _ in 0..10 {
            r.failed(Failure::Network, false);
        }
        assert_eq!(r.failed(Failure::Network, false).1, BACKOFF_MAX);
        assert_eq!(r.connected(), 15);
        assert_eq!(r.failed(Failure::Network, true), (true, BACKOFF_FIRST));
    }

    #[test]
    fn tls_error_texts_name_the_key_to_check() {
        use rustls::{AlertDescription as Alert, CertificateError as Cert, Error as E};
        let who = |client_certificate| Who {
            broker: "broker.lab:8883".into(),
            username: None,
            client_id: "c".into(),
            client_certificate,
        };
        let text = |client, e: E| {
            let io = std::io::Error::new(std::io::ErrorKind::InvalidData, e);
            let (f, d) = describe(&who(client), &ConnectionError::Tls(TlsError::Io(io)));
            assert_eq!(f, Failure::Tls);
            failure_text(&who(client), f, &d)
        };
        let t = text(false, E::InvalidCertificate(Cert::NotValidForName));
        assert!(
            t.starts_with("mqtt broker broker.lab:8883: TLS: the broker's certificate is not issued for broker.lab: mqtt.broker must name"),
            "{t}"
        );
        let t = text(false, E::InvalidCertificate(Cert::Expired));
        assert!(
            t.contains("not valid at this machine's time; check the clock"),
            "{t}"
        );
        let t = text(true, E::AlertReceived(Alert::BadCertificate));
        assert!(
            t.contains("the broker refused the client certificate of mqtt.cert_file"),
            "{t}"
        );
        let t = text(false, E::AlertReceived(Alert::HandshakeFailure));
        assert!(
            t.contains("it may want a client certificate (mqtt.cert_file and mqtt.key_file), or share no TLS version"),
            "{t}"
        );
        // An I/O error in the handshake that is not the hang-up is a network failure.
        let io = std::io::Error::from(std::io::ErrorKind::TimedOut);
        let (f, _) = describe(&who(false), &ConnectionError::Tls(TlsError::Io(io)));
        assert_eq!(f, Failure::Network);
        // After the handshake (TLS 1.3), the alert comes with the first read.
        let io = std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            E::AlertReceived(Alert::CertificateRequired),
        );
        let (f, _) = describe(
            &who(false),
            &ConnectionError::MqttState(StateError::Deserialization(rumqttc::Error::Io(io))),
        );
        assert_eq!(f, Failure::Tls);
    }

    #[test]
    fn error_texts() {
        let who = Who {
            broker: "127.0.0.1:1883".into(),
            username: Some("x".into()),
            client_id: "c".into(),
            client_certificate: false,
        };
        let (f, d) = describe(
            &who,
            &ConnectionError::ConnectionRefused(ConnectReturnCode::NotAuthorized),
        );
        assert_eq!(
            failure_text(&who, f, &d),
            r#"mqtt broker 127.0.0.1:1883 refused the credentials of user "x" (not authorised): check mqtt.username and mqtt.password_file"#
        );
        let io = std::io::Error::from(std::io::ErrorKind::ConnectionRefused);
        let (f, d) = describe(&who, &ConnectionError::Io(io));
        assert_eq!(
            failure_text(&who, f, &d),
            "mqtt broker 127.0.0.1:1883: connection refused; retrying"
        );
    }
}
