//! The sink's two runtime tasks: the feeder, which hands the outbox's messages to rumqttc, and
//! the connection, which polls rumqttc's event loop, reconnects with a backoff, and words and
//! logs what went wrong.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rumqttc::{
    AsyncClient, ConnectReturnCode, ConnectionError, Event, EventLoop, Incoming, Outgoing,
    StateError, TlsError,
};

use super::outbox::{Next, Offline};
use super::{lock, MqttSpec, Shared, AUTH_RETRY, BACKOFF_FIRST, BACKOFF_MAX, CONNECT_TIMEOUT_S};

/// What the broker is told about us in the texts of the errors.
pub(super) struct Who {
    broker: String,
    username: Option<String>,
    client_id: String,
    /// Whether we present a client certificate.
    client_certificate: bool,
}

impl Who {
    pub(super) fn of(spec: &MqttSpec) -> Who {
        Who {
            broker: spec.broker.clone(),
            username: spec.username.clone(),
            client_id: spec.client_id.clone(),
            client_certificate: spec.tls.as_ref().is_some_and(|t| t.client.is_some()),
        }
    }
}

/// The feeder task: hands the outbox's messages to rumqttc while the window has room.
pub(super) async fn run_feeder(shared: Arc<Shared>, client: AsyncClient) {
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
pub(super) async fn run_connection(mut eventloop: EventLoop, shared: Arc<Shared>, who: Who) {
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
