//! The MQTT sink against real mosquitto brokers: one private broker per test, on its own
//! loopback port and in its own temporary directory, killed when the test ends.
//!
//! These tests need `mosquitto` and `mosquitto_passwd` (Debian's `mosquitto` package) and fail,
//! rather than skip, without them.

#[path = "mqtt/broker.rs"]
mod broker;

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use broker::{capture_logs, logs_mentioning, wait_until, Broker, BrokerConf, Pki, Subscriber};
use frictiond::sinks::mqtt::{self, MqttSpec, MqttTls};
use serde::Serialize;
use serde_json::json;

fn spec(port: u16, prefix: &str) -> MqttSpec {
    MqttSpec {
        broker: format!("127.0.0.1:{port}"),
        topic_prefix: prefix.into(),
        client_id: format!("frictiond-{prefix}"),
        qos_cycle: 0,
        cycle_interval: Duration::ZERO,
        username: None,
        password: None,
        queue_len: 1000,
        keep_alive: Duration::from_secs(5),
        tls: None,
    }
}

#[derive(Serialize)]
struct Point {
    seq: u32,
    speed_rpm: f64,
    fmep_bar: f64,
}

const WAIT: Duration = Duration::from_secs(10);

#[test]
fn messages_reach_a_subscriber_with_their_exact_payloads() {
    let broker = Broker::start(BrokerConf::Anonymous);
    let live = Subscriber::start(broker.port, "rig-a/#", None);
    live.wait_subscribed();
    let (client, feed) = mqtt::start(&spec(broker.port, "rig-a")).unwrap();
    assert!(
        wait_until(WAIT, || feed.is_connected()),
        "{:?}",
        feed.counters()
    );

    for n in 0..3 {
        feed.cycle(&json!({"cycle": n, "fmep_bar": 1.5}));
    }
    let point = Point {
        seq: 7,
        speed_rpm: 1500.0,
        fmep_bar: 1.52,
    };
    feed.point(&point);
    feed.alarm(&json!({"code": "oil_temp_high", "text": "Oil 131 °C"}));
    feed.status(&json!({"cycles": 3}));
    assert!(wait_until(WAIT, || live.count("rig-a/alarm") == 1
        && live.count("rig-a/cycle") == 3));

    assert_eq!(
        live.payloads("rig-a/cycle"),
        [
            r#"{"cycle":0,"fmep_bar":1.5}"#,
            r#"{"cycle":1,"fmep_bar":1.5}"#,
            r#"{"cycle":2,"fmep_bar":1.5}"#
        ]
    );
    assert_eq!(
        live.payloads("rig-a/point"),
        [r#"{"seq":7,"speed_rpm":1500.0,"fmep_bar":1.52}"#]
    );
    assert_eq!(
        live.payloads("rig-a/alarm"),
        [r#"{"code":"oil_temp_high","text":"Oil 131 °C"}"#]
    );
    // A subscriber that comes later reads the retained status: online, with the latest status.
    let late = Subscriber::start(broker.port, "rig-a/status", None);
    assert!(wait_until(WAIT, || late.count("rig-a/status") >= 1));
    let status = &late.received()[0];
    assert!(status.retain, "{status:?}");
    assert_eq!(
        status.payload,
        r#"{"state":"online","client_id":"frictiond-rig-a","status":{"cycles":3}}"#
    );
    assert!(wait_until(WAIT, || feed.counters().alarms_sent == 1));
    let c = feed.counters();
    assert_eq!(
        (c.cycles_sent, c.points_sent, c.alarms_sent, c.connects),
        (3, 1, 1, 1),
        "{c:?}"
    );
    client.stop();
}

#[test]
fn the_cycle_rate_limit_sends_at_most_one_per_interval_the_newest() {
    let broker = Broker::start(BrokerConf::Anonymous);
    let live = Subscriber::start(broker.port, "rig-r/cycle", None);
    live.wait_subscribed();
    let (client, feed) = mqtt::start(&MqttSpec {
        cycle_interval: Duration::from_secs(1),
        ..spec(broker.port, "rig-r")
    })
    .unwrap();
    assert!(wait_until(WAIT, || feed.is_connected()));

    let t0 = Instant::now();
    for n in 0..100 {
        feed.cycle(&json!({ "cycle": n }));
        std::thread::sleep(Duration::from_micros(400));
    }
    let pushed_in = t0.elapsed();
    std::thread::sleep(Duration::from_millis(1500));

    // The first cycle goes at once, then at most one per started interval.
    let got = live.payloads("rig-r/cycle");
    let most = 2 + pushed_in.as_secs() as usize;
    assert!((1..=most).contains(&got.len()), "{got:?} in {pushed_in:?}");
    assert_eq!(got.last().unwrap(), r#"{"cycle":99}"#, "the newest wins");
    let c = feed.counters();
    assert_eq!(c.cycles_sent, got.len() as u64, "{c:?}");
    assert_eq!(c.cycles_skipped_rate, 100 - got.len() as u64, "{c:?}");
    client.stop();
}

/// 200 points, one every 10 ms, across a broker that dies with points in flight and comes back
/// 2 s later on the same port: the subscriber gets every one.
///
/// The broker is frozen (SIGSTOP) at a moment when everything sent so far has reached the
/// subscriber, for 300 ms, so that some 30 points are written to its socket but never read and
/// never acknowledged; then it is killed (SIGKILL). Those are the points the sink must send
/// again. (A broker killed between acknowledging a point and forwarding it loses that point for
/// its subscribers whatever the client does; freezing it first keeps the test about the client.)
/// The subscriber's persistent session (QoS 1, `clean_session = false`) is on disk by then
/// (`autosave_interval 1`), so what the sink sends after the restart waits for the subscriber.
#[test]
fn no_point_is_lost_when_the_broker_is_killed_and_restarted() {
    let mut broker = Broker::start(BrokerConf::Persistent);
    let live = Subscriber::start(broker.port, "rig-b/point", Some("sub-rig-b"));
    live.wait_subscribed();
    // The subscription reaches the broker's database on disk.
    std::thread::sleep(Duration::from_millis(1500));
    let (client, feed) = mqtt::start(&spec(broker.port, "rig-b")).unwrap();
    assert!(wait_until(WAIT, || feed.is_connected()));

    let pusher = {
        let feed = feed.clone();
        std::thread::spawn(move || {
            for seq in 0..200 {
                feed.point(&json!({"seq": seq, "fmep_bar": 1.5}));
                std::thread::sleep(Duration::from_millis(10));
            }
        })
    };
    assert!(wait_until(WAIT, || {
        let c = feed.counters();
        c.points_sent >= 50
            && c.points_queued_now == 0
            && live.count("rig-b/point") as u64 == c.points_sent
    }));
    broker.signal("STOP");
    std::thread::sleep(Duration::from_millis(300));
    let before_kill = feed.counters();
    broker.kill();
    std::thread::sleep(Duration::from_secs(2));
    broker.restart();
    pusher.join().unwrap();

    assert!(
        wait_until(Duration::from_secs(20), || feed.counters().points_sent
            == 200),
        "{:?}",
        feed.counters()
    );
    assert!(wait_until(WAIT, || distinct_seqs(&live).len() == 200));
    let c = feed.counters();
    let seqs = distinct_seqs(&live);
    assert_eq!(seqs, (0..200).collect::<BTreeSet<u64>>());
    assert_eq!(
        (c.points_sent, c.points_queued_now, c.points_dropped),
        (200, 0, 0),
        "{c:?}"
    );
    assert!(
        c.points_requeued >= 10,
        "in flight at the kill: {before_kill:?}, after: {c:?}"
    );
    assert_eq!(c.connects, 2, "{c:?}");
    eprintln!(
        "requeued {}, received {} ({} duplicates), subscriber sessions present: {:?}",
        c.points_requeued,
        live.count("rig-b/point"),
        live.count("rig-b/point") - 200,
        live.sessions_present()
    );
    client.stop();
}

fn distinct_seqs(s: &Subscriber) -> BTreeSet<u64> {
    s.payloads("rig-b/point")
        .iter()
        .map(|p| {
            serde_json::from_str::<serde_json::Value>(p).unwrap()["seq"]
                .as_u64()
                .unwrap()
        })
        .collect()
}

#[test]
fn a_wrong_password_is_reported_once_and_retried_slowly() {
    capture_logs();
    let broker = Broker::start(BrokerConf::Password {
        user: "rig",
        password: "right",
    });
    let wrong = MqttSpec {
        username: Some("rig".into()),
        password: Some("wrong".into()),
        ..spec(broker.port, "rig-c")
    };
    let (client, feed) = mqtt::start(&wrong).unwrap();
    feed.point(&json!({"seq": 1}));
    assert!(wait_until(WAIT, || feed.counters().last_error.is_some()));
    std::thread::sleep(Duration::from_secs(1));
    let c = feed.counters();
    let text = c.last_error.clone().unwrap();
    eprintln!("last_error: {text}");
    assert!(text.contains("refused the credentials"), "{text}");
    assert!(
        text.starts_with(&format!(
            "mqtt broker 127.0.0.1:{} refused the credentials of user \"rig\" (",
            broker.port
        )),
        "{text}"
    );
    assert!(
        text.ends_with("): check mqtt.username and mqtt.password_file"),
        "{text}"
    );
    assert!(!c.connected && !client.is_connected());
    // One attempt a second is the most a wrong password gets: the next is 30 s later.
    assert_eq!(c.connection_errors, 1, "{c:?}");
    assert_eq!(c.points_queued_now, 1, "{c:?}");
    let logged: Vec<_> = logs_mentioning(&format!("127.0.0.1:{}", broker.port))
        .into_iter()
        .filter(|(l, _)| matches!(*l, tracing::Level::ERROR | tracing::Level::WARN))
        .collect();
    assert_eq!(logged.len(), 1, "{logged:?}");
    assert_eq!(logged[0].0, tracing::Level::ERROR);
    let t0 = Instant::now();
    client.stop();
    eprintln!("stop with the broker refusing: {:?}", t0.elapsed());

    // The right password connects and delivers.
    let right = MqttSpec {
        password: Some("right".into()),
        ..wrong
    };
    let (client, feed) = mqtt::start(&right).unwrap();
    feed.point(&json!({"seq": 1}));
    assert!(
        wait_until(WAIT, || feed.counters().points_sent == 1),
        "{:?}",
        feed.counters()
    );
    client.stop();
}

#[test]
fn an_unreachable_broker_is_logged_once_and_points_wait_for_it() {
    capture_logs();
    let port = broker::free_port();
    let (client, feed) = mqtt::start(&spec(port, "rig-e")).unwrap();
    assert!(wait_until(WAIT, || feed.counters().connection_errors >= 4));
    let c = feed.counters();
    assert_eq!(
        c.last_error.as_deref(),
        Some(format!("mqtt broker 127.0.0.1:{port}: connection refused; retrying").as_str())
    );
    feed.cycle(&json!({"cycle": 1}));
    for seq in 0..3 {
        feed.point(&json!({ "seq": seq }));
    }
    let broker = Broker::start_on(port, BrokerConf::Anonymous);
    assert!(
        wait_until(WAIT, || feed.counters().points_sent == 3),
        "{:?}",
        feed.counters()
    );
    let c = feed.counters();
    assert_eq!(
        (c.cycles_dropped_disconnected, c.points_queued_now),
        (1, 0),
        "{c:?}"
    );
    let logged = logs_mentioning(&format!("127.0.0.1:{port}"));
    let warnings: Vec<_> = logged
        .iter()
        .filter(|(l, _)| *l == tracing::Level::WARN)
        .collect();
    assert_eq!(warnings.len(), 1, "{logged:?}");
    client.stop();
    drop(broker);
}

#[test]
fn stop_leaves_the_retained_status_offline() {
    let broker = Broker::start(BrokerConf::Anonymous);
    let (client, feed) = mqtt::start(&spec(broker.port, "rig-d")).unwrap();
    assert!(wait_until(WAIT, || feed.is_connected()));
    feed.point(&json!({"seq": 1}));
    let t0 = Instant::now();
    client.stop();
    eprintln!("stop: {:?}", t0.elapsed());
    // What was queued went out before the offline status.
    assert_eq!(feed.counters().points_sent, 1);
    assert!(!feed.is_connected());

    let after = Subscriber::start(broker.port, "rig-d/status", None);
    assert!(wait_until(WAIT, || after.count("rig-d/status") == 1));
    let status = &after.received()[0];
    assert!(status.retain);
    assert_eq!(status.payload, r#"{"state":"offline"}"#);
}

/// `frictiond demo` with `--set mqtt.enabled=true` (real time, so that the status and its
/// alarms tick): a subscriber sees the retained status online, rate-limited cycles with the
/// JSON Lines fields, the operating point, the alarm of a run without recording, and the
/// status offline once the demo ends.
#[test]
fn the_demo_publishes_cycles_points_alarms_and_its_status() {
    let broker = Broker::start(BrokerConf::Anonymous);
    let live = Subscriber::start(broker.port, "frictiond/#", None);
    live.wait_subscribed();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_frictiond"))
        .args([
            "demo",
            "--duration-s",
            "12",
            "--no-record",
            "--set",
            "mqtt.enabled=true",
            "--set",
            &format!("mqtt.broker=\"127.0.0.1:{}\"", broker.port),
            "--set",
            "rig.name=\"cell-7\"",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("mqtt: publishing to"), "{stderr}");
    assert!(wait_until(WAIT, || live.count("frictiond/cell-7/point") >= 1));
    let cycles = live.payloads("frictiond/cycle");
    assert!(cycles.is_empty());
    let cycles: Vec<serde_json::Value> = live
        .payloads("frictiond/cell-7/cycle")
        .iter()
        .map(|p| serde_json::from_str(p).unwrap())
        .collect();
    // 12 s at real time, at most one cycle a second (`mqtt.cycle_interval_ms` = 1000).
    assert!((5..=14).contains(&cycles.len()), "{} cycles", cycles.len());
    for c in &cycles {
        for key in [
            "cycle",
            "t_end_ns",
            "valid",
            "fmep_bar",
            "cylinders",
            "temperatures_c",
        ] {
            assert!(c.get(key).is_some(), "{key} missing: {c}");
        }
    }
    let points: Vec<serde_json::Value> = live
        .payloads("frictiond/cell-7/point")
        .iter()
        .map(|p| serde_json::from_str(p).unwrap())
        .collect();
    assert!(
        points[0]["fmep_bar"]["mean"].as_f64().unwrap() > 1.0,
        "{points:?}"
    );
    let alarms = live.payloads("frictiond/cell-7/alarm");
    assert!(
        alarms
            .iter()
            .any(|a| a.contains("\"state\":\"raised\"") && a.contains("not_recording")),
        "{alarms:?}"
    );
    let status = live.payloads("frictiond/cell-7/status");
    assert!(
        status
            .first()
            .is_some_and(|s| s.contains("\"state\":\"online\"")),
        "{status:?}"
    );
    assert_eq!(
        status.last().map(String::as_str),
        Some(r#"{"state":"offline"}"#)
    );
}

/// A TLS spec that trusts `ca`, with the test client certificate when `client`.
fn tls(ca: &std::path::Path, pki: &Pki, client: bool) -> Option<MqttTls> {
    let read = |p: &std::path::Path| std::fs::read(p).unwrap();
    Some(MqttTls {
        ca_pem: read(ca),
        client: client.then(|| (read(&pki.client_cert), read(&pki.client_key))),
    })
}

/// Starts a sink on `spec`, waits for its first connection error and returns its text,
/// checking that nothing was delivered and that it was logged once, at `level`.
fn first_error(spec: &MqttSpec, level: tracing::Level) -> String {
    let (client, feed) = mqtt::start(spec).unwrap();
    feed.point(&json!({"seq": 0}));
    assert!(wait_until(WAIT, || feed.counters().last_error.is_some()));
    let c = feed.counters();
    let text = c.last_error.clone().unwrap();
    eprintln!("{}: {text}", spec.client_id);
    assert!(!c.connected, "{c:?}");
    assert_eq!((c.points_sent, c.points_queued_now), (0, 1), "{c:?}");
    let logged: Vec<_> = logs_mentioning(&text)
        .into_iter()
        .filter(|(l, _)| matches!(*l, tracing::Level::ERROR | tracing::Level::WARN))
        .collect();
    assert_eq!(logged.len(), 1, "{logged:?}");
    assert_eq!(logged[0].0, level, "{logged:?}");
    client.stop();
    text
}

/// TLS to a broker that requires a client certificate: points arrive with the broker's CA
/// and our certificate, by its address and by its name; a foreign CA, a missing client
/// certificate and the plain port are each refused with the key to check, and nothing is
/// delivered without TLS on the TLS port.
#[test]
fn tls_delivers_with_the_brokers_ca_and_names_what_is_wrong_otherwise() {
    capture_logs();
    let broker = Broker::start(BrokerConf::Tls);
    let pki = broker.pki.as_ref().unwrap();
    let tls_port = broker.tls_port.unwrap();
    let sub = Subscriber::start(broker.port, "rig-t/#", None);
    sub.wait_subscribed();
    for host in ["127.0.0.1", "localhost"] {
        let good = MqttSpec {
            broker: format!("{host}:{tls_port}"),
            client_id: format!("frictiond-tls-{host}"),
            tls: tls(&pki.ca, pki, true),
            ..spec(broker.port, "rig-t")
        };
        let before = sub.count("rig-t/point");
        let (client, feed) = mqtt::start(&good).unwrap();
        for seq in 0..3 {
            feed.point(&json!({ "seq": seq, "host": host }));
        }
        assert!(
            wait_until(WAIT, || sub.count("rig-t/point") == before + 3),
            "{:?}\n{}",
            feed.counters(),
            broker.log_text()
        );
        assert_eq!(feed.counters().connection_errors, 0);
        client.stop();
    }
    let tls_spec = |id: &str, t| MqttSpec {
        broker: format!("127.0.0.1:{tls_port}"),
        client_id: id.into(),
        tls: t,
        ..spec(broker.port, "rig-t")
    };
    let at = format!("mqtt broker 127.0.0.1:{tls_port}: TLS: ");

    let error = tracing::Level::ERROR;
    let text = first_error(
        &tls_spec("foreign-ca", tls(&pki.other_ca, pki, true)),
        error,
    );
    assert!(text.starts_with(&at), "{text}");
    assert!(
        text.contains("the broker's certificate was not issued by a CA of mqtt.ca_file"),
        "{text}"
    );

    let text = first_error(&tls_spec("no-client-cert", tls(&pki.ca, pki, false)), error);
    assert!(text.starts_with(&at), "{text}");
    assert!(
        text.contains(
            "the broker wants a client certificate: set mqtt.cert_file and mqtt.key_file"
        ),
        "{text}"
    );

    let plain = MqttSpec {
        tls: tls(&pki.ca, pki, true),
        client_id: "tls-to-plain".into(),
        ..spec(broker.port, "rig-t")
    };
    // A hang-up in the handshake may also be a broker going down: a warning, with the hint.
    let text = first_error(&plain, tracing::Level::WARN);
    assert_eq!(
        text,
        format!("mqtt broker 127.0.0.1:{}: the broker closed the connection during the TLS handshake (is the port of mqtt.broker its TLS listener?); retrying", broker.port)
    );

    // Without TLS the TLS listener never answers an MQTT CONNECT.
    let (client, feed) = mqtt::start(&tls_spec("plain-to-tls", None)).unwrap();
    feed.point(&json!({"seq": 0}));
    assert!(wait_until(WAIT, || feed.counters().connection_errors >= 1));
    assert_eq!(feed.counters().points_sent, 0);
    eprintln!("plain-to-tls: {:?}", feed.counters().last_error);
    client.stop();
    assert_eq!(sub.count("rig-t/point"), 6);

    // The daemon's own path: `[mqtt]` with its TLS files, in `frictiond demo --fast`.
    let set = |k: &str, p: &std::path::Path| format!("mqtt.{k}={:?}", p.display().to_string());
    let demo = Subscriber::start(broker.port, "frictiond/cell-tls/#", None);
    demo.wait_subscribed();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_frictiond"))
        .args(["demo", "--fast", "--duration-s", "40", "--no-record"])
        .args(["--set", "mqtt.enabled=true", "--set", "mqtt.tls=true"])
        .args(["--set", &format!("mqtt.broker=\"localhost:{tls_port}\"")])
        .args(["--set", &set("ca_file", &pki.ca)])
        .args(["--set", &set("cert_file", &pki.client_cert)])
        .args(["--set", &set("key_file", &pki.client_key)])
        .args(["--set", "rig.name=\"cell-tls\""])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        wait_until(WAIT, || demo.count("frictiond/cell-tls/point") == 1),
        "{stderr}\n{:?}",
        demo.received()
    );
}

/// `frictiond validate` names the key and file of every TLS problem.
#[test]
fn validate_names_each_tls_problem_with_its_key() {
    let dir = tempfile::tempdir().unwrap();
    let pki = Pki::new(dir.path());
    let validate = |sets: &[String]| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_frictiond"));
        c.args(["validate", "--config"])
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/config/demo.toml"))
            .args(["--set", "mqtt.enabled=true", "--set", "mqtt.tls=true"]);
        for s in sets {
            c.args(["--set", s]);
        }
        let out = c.output().unwrap();
        let text = String::from_utf8_lossy(&out.stderr).to_string()
            + &String::from_utf8_lossy(&out.stdout);
        (out.status.success(), text)
    };
    let file = |k: &str, p: &std::path::Path| format!("mqtt.{k}={:?}", p.display().to_string());

    let (ok, text) = validate(&[
        file("ca_file", &pki.ca),
        file("cert_file", &pki.client_cert),
        file("key_file", &pki.client_key),
    ]);
    assert!(ok, "{text}");

    let (ok, text) = validate(&[]);
    assert!(
        !ok && text.contains("mqtt.ca_file: required with mqtt.tls = true"),
        "{text}"
    );

    let (ok, text) = validate(&[file("ca_file", &pki.client_key)]);
    assert!(
        !ok && text.contains("mqtt.ca_file") && text.contains("holds no certificate"),
        "{text}"
    );

    let (ok, text) = validate(&[
        file("ca_file", &pki.ca),
        file("cert_file", &pki.client_cert),
    ]);
    assert!(
        !ok && text.contains("mqtt.key_file: required with mqtt.cert_file"),
        "{text}"
    );

    // The key of another certificate.
    let (ok, text) = validate(&[
        file("ca_file", &pki.ca),
        file("cert_file", &pki.client_cert),
        file("key_file", &pki.server_key),
    ]);
    assert!(
        !ok && text.contains("mqtt.key_file") && text.contains("does not go with the certificate"),
        "{text}"
    );

    // rumqttc would check the certificate against "[::1]", brackets included.
    let (ok, text) = validate(&[
        file("ca_file", &pki.ca),
        "mqtt.broker=\"[::1]:8883\"".into(),
    ]);
    assert!(
        !ok && text.contains("mqtt.broker") && text.contains("give the broker's DNS name"),
        "{text}"
    );

    let missing = dir.path().join("nope.crt");
    let (ok, text) = validate(&[file("ca_file", &missing)]);
    assert!(
        !ok && text.contains("mqtt.ca_file") && text.contains("cannot read it"),
        "{text}"
    );
}
