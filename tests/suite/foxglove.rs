//! The Foxglove WebSocket server: a real WebSocket client (tokio-tungstenite) checks the
//! handshake, the advertised channels against the recording's topics and schemas, the
//! MessageData frames against the codec, that nothing is encoded without a subscriber, that
//! the live messages are the recording's messages with the recording's times, the
//! `[foxglove]` config, and `frictiond demo` serving it. Everything listens on 127.0.0.1 with
//! a port the kernel picks.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use frictiond::config::Config;
use frictiond::daemon::record_to::RecordTo;
use frictiond::daemon::{Observer, Shutdown};
use frictiond::record::{EncoderBlock, Record, SampleBlock, SampleClock};
use frictiond::recording::codec::{self, Decoded, TOPICS, TOPIC_CYCLE, TOPIC_POINT, TOPIC_TRACE};
use frictiond::recording::reader::{RawItem, RawReader};
use frictiond::result::{CycleResult, CylinderResult, Flag, ProcessedTrace, RollingStats};
use frictiond::sequencer::Sequenced;
use frictiond::simulated::{self, SimulatedOptions};
use frictiond::sinks::foxglove::{self, FoxgloveFeed, FoxgloveOptions, FoxgloveServer};
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

const DEMO_CONFIG: &str = include_str!("../../config/demo.toml");
/// The SDK server's subprotocol with the schemas inline in `advertise`.
const SUBPROTOCOL: &str = "foxglove.sdk.v1";
/// How long any one expected message may take before the test fails (a guard, not a bound).
const PATIENCE: Duration = Duration::from_secs(30);

fn start() -> (FoxgloveServer, FoxgloveFeed) {
    foxglove::start(&FoxgloveOptions {
        listen: "127.0.0.1:0".parse().unwrap(),
    })
    .expect("the server starts on a free port")
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap()
}

/// A Foxglove WebSocket client that has read `serverInfo` and the advertised channels.
struct Client {
    ws: WebSocketStream<MaybeTlsStream<TcpStream>>,
    server_info: Value,
    /// Topic → advertised channel.
    channels: BTreeMap<String, Value>,
    /// Subscription id → topic.
    subscriptions: BTreeMap<u32, String>,
}

/// One MessageData frame.
struct Data {
    subscription: u32,
    timestamp: u64,
    payload: Vec<u8>,
}

impl Client {
    async fn connect(addr: SocketAddr) -> Client {
        let mut request = format!("ws://{addr}/").into_client_request().unwrap();
        request.headers_mut().insert(
            "sec-websocket-protocol",
            HeaderValue::from_static(SUBPROTOCOL),
        );
        let (ws, response) = tokio_tungstenite::connect_async(request)
            .await
            .expect("the WebSocket handshake succeeds");
        assert_eq!(
            response
                .headers()
                .get("sec-websocket-protocol")
                .map(|v| v.to_str().unwrap()),
            Some(SUBPROTOCOL)
        );
        let mut client = Client {
            ws,
            server_info: Value::Null,
            channels: BTreeMap::new(),
            subscriptions: BTreeMap::new(),
        };
        client.server_info = client.next_json().await;
        assert_eq!(
            client.server_info["op"], "serverInfo",
            "{}",
            client.server_info
        );
        while client.channels.len() < TOPICS.len() {
            let m = client.next_json().await;
            assert_eq!(m["op"], "advertise", "{m}");
            for c in m["channels"].as_array().unwrap() {
                let topic = c["topic"].as_str().unwrap().to_string();
                assert!(
                    client.channels.insert(topic.clone(), c.clone()).is_none(),
                    "{topic} advertised twice"
                );
            }
        }
        client
    }

    async fn next_message(&mut self) -> Message {
        loop {
            let m = tokio::time::timeout(PATIENCE, self.ws.next())
                .await
                .expect("the server sends within the time")
                .expect("the connection stays open")
                .expect("a WebSocket message");
            if !matches!(m, Message::Ping(_) | Message::Pong(_)) {
                return m;
            }
        }
    }

    async fn next_json(&mut self) -> Value {
        match self.next_message().await {
            Message::Text(t) => serde_json::from_str(&t).unwrap(),
            other => panic!("expected a JSON message, got {other:?}"),
        }
    }

    /// The next MessageData frame (JSON messages, a status, in between are skipped).
    async fn next_data(&mut self) -> Data {
        loop {
            if let Message::Binary(b) = self.next_message().await {
                assert!(b.len() >= 13, "a MessageData frame of {} bytes", b.len());
                assert_eq!(b[0], 0x01, "opcode of MessageData");
                return Data {
                    subscription: u32::from_le_bytes(b[1..5].try_into().unwrap()),
                    timestamp: u64::from_le_bytes(b[5..13].try_into().unwrap()),
                    payload: b[13..].to_vec(),
                };
            }
        }
    }

    /// Subscribes to `topics`, with subscription ids 1, 2, ... in that order.
    async fn subscribe(&mut self, topics: &[&str]) {
        let mut subs = Vec::new();
        for topic in topics {
            let id = self.subscriptions.len() as u32 + 1;
            let channel = self.channels[*topic]["id"].as_u64().unwrap();
            subs.push(json!({"id": id, "channelId": channel}));
            self.subscriptions.insert(id, topic.to_string());
        }
        let m = json!({"op": "subscribe", "subscriptions": subs}).to_string();
        self.ws.send(Message::Text(m.into())).await.unwrap();
    }
}

/// Waits until the server has the subscriptions of `topics` (the feed skips a message on a
/// topic nobody has subscribed to yet).
async fn until_subscribed(feed: &FoxgloveFeed, topics: &[&str]) {
    let start = Instant::now();
    while !topics.iter().all(|t| feed.has_subscriber(t)) {
        assert!(
            start.elapsed() < PATIENCE,
            "the server never registered the subscriptions to {topics:?}"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

fn result(cycle: u64) -> CycleResult {
    CycleResult {
        cycle,
        t_end_ns: 1_765_000_000_123 + cycle as i64 * 60_000_000,
        speed_rpm: Some(2000.4 + cycle as f64 / 3.0),
        speed_min_rpm: None,
        speed_max_rpm: Some(2010.0),
        valid: cycle % 2 == 0,
        flags: if cycle % 2 == 0 {
            vec![]
        } else {
            vec![Flag::TorqueMissing]
        },
        imep_net_bar: Some(-0.61),
        imep_gross_bar: Some(-0.52),
        pmep_bar: Some(-0.09),
        bmep_bar: None,
        fmep_bar: Some(0.1 + 0.2),
        fmep_u_bar: None,
        torque_nm: None,
        friction_torque_nm: Some(22.6),
        friction_power_kw: Some(4.73),
        pmax_bar: Some(101.3),
        intake_pressure_bar: None,
        oil_pressure_bar: None,
        cam_torque_mean_nm: None,
        cam_torque_event_mean_nm: None,
        cam_drive_fmep_bar: None,
        tdc_sensitivity_bar_per_deg: Some(0.5),
        imep_net_cov_pct: None,
        imep_net_lnv_pct: None,
        cylinders: vec![CylinderResult {
            cylinder: 1,
            imep_net_bar: Some(-0.6),
            imep_gross_bar: Some(-0.51),
            pmep_bar: Some(-0.09),
            pmax_bar: Some(101.3),
            pmax_deg: Some(-0.6),
            n_comp: Some(1.33),
            n_exp: Some(1.36),
            tdc_offset_deg: 0.82,
            tdc_offset_std_deg: 0.01,
            tdc_sensitivity_bar_per_deg: Some(0.5),
            peg_offset_bar: None,
            peg_u_bar: None,
            soc_deg: None,
            mfb5_deg: None,
            mfb10_deg: None,
            mfb50_deg: None,
            mfb90_deg: None,
            burn_10_90_deg: None,
            heat_release_j: None,
            dpdtheta_max_bar_per_deg: None,
            dpdtheta_max_deg: None,
            valid: true,
            flags: vec![],
        }],
        temperatures_c: [("oil_supply".to_string(), 90.1)].into_iter().collect(),
        slow: vec![],
        stats: (cycle > 0).then(|| RollingStats {
            cycles: cycle as u32,
            fmep_mean_bar: 1.5366,
            fmep_std_bar: 0.04,
            fmep_cov_pct: 2.6,
            fmep_ci95_bar: 0.0112,
            friction_torque_mean_nm: 24.4,
            friction_torque_std_nm: 0.6,
            friction_torque_ci95_nm: 0.18,
            imep_net_mean_bar: -1.1885,
            bmep_mean_bar: -2.7255,
            fmep_uncertainty_bar: 0.05,
            friction_torque_uncertainty_nm: 0.8,
        }),
    }
}

/// An operating point ending with cycle 2.
fn point() -> frictiond::result::OperatingPoint {
    serde_json::from_value(serde_json::json!({
        "point": 0, "trigger": "mark", "label": "point 7", "stage": null,
        "first_cycle": 0, "last_cycle": 2,
        "t_start_ns": 1_765_000_000_123i64, "t_end_ns": 1_765_120_000_123i64,
        "cycles": 3, "invalid_cycles": 0,
        "speed_rpm": {"mean": 2000.4, "std": 0.5, "ci95": 1.2, "n": 3},
        "fmep_bar": {"mean": 1.42, "std": 0.01, "ci95": 0.025, "n": 3},
        "fmep_uncertainty_bar": 0.03, "friction_torque_nm": null, "friction_power_kw": null,
        "imep_net_bar": null, "bmep_bar": null, "torque_nm": null, "pmax_bar": null,
        "temperatures_c": {"oil_supply": {"mean": 90.1, "std": 0.0, "ci95": 0.0, "n": 3}}
    }))
    .unwrap()
}

fn trace(cycle: u64) -> ProcessedTrace {
    ProcessedTrace {
        cycle,
        cylinder: 3,
        t_end_ns: 1_765_000_000_123 + cycle as i64 * 60_000_000,
        angle_start_deg: -360.0,
        angle_step_deg: 0.5,
        pressure_bar: (0..1440).map(|i| 1.0 + (i as f32 * 0.01).sin()).collect(),
        volume_cm3: (0..1440).map(|i| 50.0 + i as f32 * 0.3).collect(),
        cam_torque_nm: Vec::new(),
        heat_release_start_deg: None,
        heat_release_j_per_deg: Vec::new(),
    }
}

#[test]
fn advertises_the_recording_topics_and_streams_results_and_traces() {
    let (server, mut feed) = start();
    let addr = server.local_addr();
    assert!(addr.ip().is_loopback() && addr.port() != 0);
    assert_eq!(server.url(), format!("ws://{addr}/"));
    runtime().block_on(async {
        let mut client = Client::connect(addr).await;
        assert_eq!(client.server_info["name"], foxglove::SERVER_NAME);

        // The channels are the recording's, one for one.
        let topics: Vec<&str> = client.channels.keys().map(String::as_str).collect();
        let mut expected: Vec<&str> = TOPICS.iter().map(|t| t.topic).collect();
        expected.sort();
        assert_eq!(topics, expected);
        for spec in TOPICS {
            let c = &client.channels[spec.topic];
            assert_eq!(c["encoding"], spec.message_encoding, "{}", spec.topic);
            assert_eq!(c["schemaName"], spec.schema_name, "{}", spec.topic);
            assert_eq!(c["schemaEncoding"], spec.schema_encoding, "{}", spec.topic);
            // The SDK sends binary schemas (protobuf's descriptor set) in base64, text as it is.
            let schema = c["schema"].as_str().unwrap();
            if spec.schema_encoding == "protobuf" {
                use base64::Engine as _;
                let data = base64::engine::general_purpose::STANDARD
                    .decode(schema)
                    .unwrap();
                assert_eq!(data, spec.schema_data.bytes(), "{}", spec.topic);
            } else {
                assert_eq!(
                    schema.as_bytes(),
                    spec.schema_data.bytes(),
                    "{}",
                    spec.topic
                );
            }
        }
        let cycle = &client.channels[TOPIC_CYCLE];
        assert_eq!(cycle["encoding"], "json");
        assert_eq!(cycle["schemaEncoding"], "jsonschema");
        assert_eq!(cycle["schema"], codec::CYCLE_SCHEMA);
        assert_eq!(
            client.channels["/raw/samples"]["encoding"],
            codec::PROTOBUF_ENCODING
        );
        assert_eq!(
            client.channels["/raw/samples"]["schemaName"],
            "frictiond.raw.SampleBlock"
        );

        client
            .subscribe(&[TOPIC_CYCLE, TOPIC_TRACE, TOPIC_POINT])
            .await;
        until_subscribed(&feed, &[TOPIC_CYCLE, TOPIC_TRACE, TOPIC_POINT]).await;
        let results: Vec<CycleResult> = (0..3).map(result).collect();
        feed.result(&results[0]);
        feed.trace(&trace(0));
        feed.result(&results[1]);
        feed.result(&results[2]);
        let p = point();
        feed.point(&p);

        let mut got_results = Vec::new();
        let mut got_traces = Vec::new();
        let mut got_points = Vec::new();
        for _ in 0..5 {
            let d = client.next_data().await;
            match client.subscriptions[&d.subscription].as_str() {
                TOPIC_CYCLE => {
                    let r = codec::decode_result(&d.payload).expect("a result payload");
                    assert_eq!(d.timestamp, r.t_end_ns as u64);
                    got_results.push(r);
                }
                TOPIC_TRACE => match codec::decode_message(TOPIC_TRACE, &d.payload) {
                    Ok(Decoded::Trace(t)) => {
                        assert_eq!(d.timestamp, t.t_end_ns as u64);
                        got_traces.push(*t);
                    }
                    other => panic!("a trace payload, got {other:?}"),
                },
                TOPIC_POINT => {
                    let p = codec::decode_point(&d.payload).expect("a point payload");
                    assert_eq!(d.timestamp, p.t_end_ns as u64);
                    got_points.push(p);
                }
                other => panic!("a message on {other}, which was not subscribed"),
            }
        }
        assert_eq!(got_results, results);
        assert_eq!(got_traces, vec![trace(0)]);
        assert_eq!(got_points, vec![p]);
    });
    let counts = feed.counts();
    assert_eq!(counts.encoded_on(TOPIC_CYCLE), 3);
    assert_eq!(counts.encoded_on(TOPIC_TRACE), 1);
    assert_eq!(counts.encoded_on(TOPIC_POINT), 1);
    assert_eq!(counts.total_encoded(), 5);
    server.stop();
}

#[test]
fn the_old_ws_protocol_subprotocol_is_refused() {
    // The SDK's server speaks foxglove.sdk.v1 (and v1.1) only; a client that offers just the
    // ws-protocol name `foxglove.websocket.v1` gets HTTP 400.
    let (server, _feed) = start();
    let addr = server.local_addr();
    runtime().block_on(async {
        let mut request = format!("ws://{addr}/").into_client_request().unwrap();
        request.headers_mut().insert(
            "sec-websocket-protocol",
            HeaderValue::from_static("foxglove.websocket.v1"),
        );
        match tokio_tungstenite::connect_async(request).await {
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
                assert_eq!(r.status(), 400)
            }
            Err(e) => panic!("expected HTTP 400, got {e}"),
            Ok(_) => panic!("the server accepted foxglove.websocket.v1"),
        }
    });
    server.stop();
}

#[test]
fn nothing_is_encoded_without_a_subscriber() {
    let (server, mut feed) = start();
    let encoder = Sequenced {
        seq: 0,
        record: Record::Encoder(EncoderBlock {
            first_edge: 0,
            t_ns: vec![1_000, 2_000],
            marks: vec![1, 0],
        }),
    };
    feed.record(&encoder);
    feed.result(&result(0));
    feed.trace(&trace(0));
    let none = feed.counts();
    assert_eq!(none.total_encoded(), 0);
    assert_eq!(none.skipped_on("/raw/encoder"), 1);
    assert_eq!(none.skipped_on(TOPIC_CYCLE), 1);
    assert_eq!(none.skipped_on(TOPIC_TRACE), 1);

    runtime().block_on(async {
        // Connected but not subscribed: still nothing is encoded.
        let mut client = Client::connect(server.local_addr()).await;
        assert_eq!(server.client_count(), 1);
        feed.result(&result(1));
        assert_eq!(feed.counts().total_encoded(), 0);

        // Subscribed to results only: results are encoded, traces and records are not.
        client.subscribe(&[TOPIC_CYCLE]).await;
        until_subscribed(&feed, &[TOPIC_CYCLE]).await;
        assert!(!feed.has_subscriber(TOPIC_TRACE));
        feed.record(&encoder);
        feed.trace(&trace(2));
        feed.result(&result(2));
        let d = client.next_data().await;
        assert_eq!(d.subscription, 1);
        assert_eq!(codec::decode_result(&d.payload).unwrap(), result(2));
    });
    let c = feed.counts();
    assert_eq!(c.encoded_on(TOPIC_CYCLE), 1);
    assert_eq!(c.total_encoded(), 1);
    assert_eq!(c.skipped_on(TOPIC_CYCLE), 2);
    assert_eq!(c.skipped_on(TOPIC_TRACE), 2);
    assert_eq!(c.skipped_on("/raw/encoder"), 2);
    server.stop();
}

/// The feed as the observer of an in-process run.
struct FeedObserver<'a>(&'a mut FoxgloveFeed);

impl Observer for FeedObserver<'_> {
    fn record(&mut self, s: &Sequenced) {
        self.0.record(s);
    }
    fn result(&mut self, r: &CycleResult, _completed: Instant) {
        self.0.result(r);
    }
    fn trace(&mut self, t: &ProcessedTrace) {
        self.0.trace(t);
    }
}

/// Every topic, every message: the live stream of a simulated run is the recording of the
/// same run, payload for payload and with the recording's `log_time`s (angle-clocked sample
/// blocks take their time from the encoder blocks, results and traces their `t_end_ns`).
#[test]
fn live_messages_are_the_recordings_messages_with_its_times() {
    let sets: Vec<String> = ["record.trace_every_cycles=1"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let config = Config::from_toml_str(DEMO_CONFIG, Path::new("demo.toml"), &sets).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (server, mut feed) = start();
    let rt = runtime();
    let mut client = rt.block_on(async {
        let mut client = Client::connect(server.local_addr()).await;
        let all: Vec<&str> = TOPICS.iter().map(|t| t.topic).collect();
        client.subscribe(&all).await;
        // Only the raw topics the simulator produces get messages; all are subscribed.
        until_subscribed(&feed, &all).await;
        client
    });
    // Few enough cycles that no client queue (1024 messages) overflows.
    let options = SimulatedOptions {
        duration_s: Some(0.15),
        record: Some(RecordTo {
            dir: dir.path().to_owned(),
            prefix: "fox".into(),
            options: config.recorder_options(),
            queue_capacity: 4096,
            attachments: vec![],
        }),
    };
    let summary = simulated::run(
        &config,
        &options,
        &Shutdown::new(),
        &mut FeedObserver(&mut feed),
    )
    .unwrap();
    assert!(summary.cycles >= 2, "{} cycles", summary.cycles);

    let mut files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let mut recorded: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    for item in RawReader::new(&files) {
        if let RawItem::Message(m) = item.unwrap() {
            recorded
                .entry(m.topic)
                .or_default()
                .push((m.log_time, m.data));
        }
    }
    let total: usize = recorded.values().map(Vec::len).sum();
    // More would overflow the client's queue, whose oldest messages the SDK then drops.
    assert!(total < 1024, "{total} messages: shorten the run");
    assert_eq!(feed.counts().total_encoded(), total as u64);
    assert!(!recorded[TOPIC_CYCLE].is_empty() && !recorded[TOPIC_TRACE].is_empty());
    assert!(!recorded["/raw/samples"].is_empty() && !recorded["/raw/encoder"].is_empty());

    let live = rt.block_on(async {
        let mut live: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
        for _ in 0..total {
            let d = client.next_data().await;
            let topic = client.subscriptions[&d.subscription].clone();
            live.entry(topic)
                .or_default()
                .push((d.timestamp, d.payload));
        }
        live
    });
    assert_eq!(
        live.keys().collect::<Vec<_>>(),
        recorded.keys().collect::<Vec<_>>()
    );
    for (topic, messages) in &recorded {
        let got = &live[topic];
        assert_eq!(got.len(), messages.len(), "{topic}: message count");
        for (i, (want, have)) in messages.iter().zip(got).enumerate() {
            assert_eq!(have.0, want.0, "{topic} message {i}: timestamp");
            assert!(have.1 == want.1, "{topic} message {i}: payload differs");
        }
    }
    drop(client);
    server.stop();
}

#[test]
fn raw_sample_block_is_stamped_from_the_encoder_block() {
    // The same rule as the recorder: an angle-clocked block at edge 2 of an encoder block
    // with edges 0..=3 at 1000, 2000, 3000, 4000 ns is at 3000 ns.
    let (server, mut feed) = start();
    runtime().block_on(async {
        let mut client = Client::connect(server.local_addr()).await;
        client.subscribe(&["/raw/samples"]).await;
        until_subscribed(&feed, &["/raw/samples"]).await;
        feed.record(&Sequenced {
            seq: 7,
            record: Record::Encoder(EncoderBlock {
                first_edge: 0,
                t_ns: vec![1_000, 2_000, 3_000, 4_000],
                marks: vec![1, 0, 0, 0],
            }),
        });
        let block = Record::Samples(SampleBlock {
            seq: 3,
            clock: SampleClock::Angle { first_edge: 2 },
            channels: vec![0, 1],
            samples_per_channel: 2,
            data: vec![1.0, 2.0, 3.0, f32::NAN],
        });
        feed.record(&Sequenced {
            seq: 8,
            record: block.clone(),
        });
        let d = client.next_data().await;
        assert_eq!(d.timestamp, 3_000);
        let (seq, back) = codec::decode("/raw/samples", &d.payload).unwrap();
        assert_eq!(seq, 8);
        assert_eq!(d.payload, codec::encode(8, &block).1);
        assert!(matches!(back, Record::Samples(b) if b.data[3].is_nan()));
    });
    server.stop();
}

#[test]
fn foxglove_config_defaults_and_errors_name_the_key() {
    let load = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::from_toml_str(DEMO_CONFIG, Path::new("demo.toml"), &sets)
    };
    let c = load(&[]).unwrap();
    assert!(!c.foxglove.enabled);
    assert_eq!(
        c.foxglove.listen,
        "127.0.0.1:8765".parse::<SocketAddr>().unwrap()
    );
    assert!(c.foxglove.is_loopback() && c.foxglove.exposure_warning().is_none());
    // Off, an open address is no exposure.
    assert!(load(&["foxglove.listen=0.0.0.0:8765"])
        .unwrap()
        .foxglove
        .exposure_warning()
        .is_none());
    let open = load(&["foxglove.enabled=true", "foxglove.listen=0.0.0.0:8765"]).unwrap();
    let warning = open.foxglove.exposure_warning().unwrap();
    assert!(
        warning.contains("foxglove.listen") && warning.contains("not a loopback address"),
        "{warning}"
    );
    assert!(load(&["foxglove.listen=[::1]:0"])
        .unwrap()
        .foxglove
        .is_loopback());

    let bad = load(&["foxglove.listen=localhost"])
        .unwrap_err()
        .to_string();
    assert!(
        bad.contains("foxglove.listen") && bad.contains("not a socket address"),
        "{bad}"
    );
    let bad = load(&["foxglove.port=1"]).unwrap_err().to_string();
    assert!(bad.contains("port"), "{bad}");
    let bad = load(&["foxglove.enabled=\"yes\""]).unwrap_err().to_string();
    assert!(bad.contains("enabled"), "{bad}");
}

#[test]
fn an_ipv6_loopback_listen_address_works() {
    // The SDK binds "HOST:PORT" as text, so the module must bracket an IPv6 host.
    // A machine without IPv6 loopback fails here rather than passing with nothing checked.
    std::net::TcpListener::bind("[::1]:0")
        .expect("this test needs an IPv6 loopback ([::1]) to bind; the machine has none");
    let (server, _feed) = foxglove::start(&FoxgloveOptions {
        listen: "[::1]:0".parse().unwrap(),
    })
    .expect("the server binds [::1]");
    assert!(server.local_addr().is_ipv6());
    assert!(server.url().starts_with("ws://[::1]:"), "{}", server.url());
    server.stop();
}

#[test]
fn a_taken_port_is_a_bind_error_naming_the_key() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap();
    let e = foxglove::start(&FoxgloveOptions { listen: addr })
        .err()
        .expect("a taken port does not bind");
    assert!(matches!(e, foxglove::FoxgloveError::Bind { .. }), "{e}");
    assert!(e.to_string().contains("foxglove.listen"), "{e}");
}

/// Runs `frictiond` with `args`; returns its stderr lines through a channel as they come and
/// the child.
fn spawn_frictiond(
    args: &[&str],
) -> (
    std::process::Child,
    std::sync::mpsc::Receiver<String>,
    std::thread::JoinHandle<Vec<String>>,
) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_frictiond"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let lines = std::thread::spawn(move || {
        let mut all = Vec::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line.clone());
            all.push(line);
        }
        all
    });
    (child, rx, lines)
}

#[test]
fn demo_streams_results_to_a_foxglove_client() {
    let (mut child, rx, lines) = spawn_frictiond(&[
        "demo",
        "--duration-s",
        "3",
        "--no-record",
        "--set",
        "foxglove.enabled=true",
        "--set",
        "foxglove.listen=127.0.0.1:0",
        "--set",
        "http.enabled=false",
    ]);
    let url = loop {
        let line = rx
            .recv_timeout(PATIENCE)
            .expect("demo prints the foxglove address");
        if let Some(url) = line.strip_prefix("foxglove: ") {
            break url.to_string();
        }
    };
    let addr: SocketAddr = url
        .strip_prefix("ws://")
        .and_then(|u| u.strip_suffix('/'))
        .unwrap_or_else(|| panic!("foxglove: {url}"))
        .parse()
        .unwrap();
    assert!(addr.ip().is_loopback() && addr.port() != 0);
    runtime().block_on(async {
        let mut client = Client::connect(addr).await;
        assert_eq!(client.channels.len(), TOPICS.len());
        client.subscribe(&[TOPIC_CYCLE]).await;
        let d = client.next_data().await;
        assert_eq!(d.subscription, 1);
        let r = codec::decode_result(&d.payload).expect("a /results/cycle payload");
        assert_eq!(d.timestamp, r.t_end_ns.max(0) as u64);
    });
    let status = child.wait().unwrap();
    let lines = lines.join().unwrap();
    assert!(status.success(), "{}", lines.join("\n"));
}

#[test]
fn demo_says_foxglove_is_off_by_default() {
    let (mut child, _rx, lines) = spawn_frictiond(&[
        "demo",
        "--fast",
        "--duration-s",
        "0.2",
        "--no-record",
        "--set",
        "http.enabled=false",
    ]);
    let status = child.wait().unwrap();
    let lines = lines.join().unwrap();
    assert!(status.success(), "{}", lines.join("\n"));
    assert!(
        lines
            .iter()
            .any(|l| l == "foxglove: off (foxglove.enabled = false)"),
        "{}",
        lines.join("\n")
    );
}

#[test]
fn demo_goes_on_when_the_foxglove_port_is_taken() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let listen = format!("foxglove.listen={}", taken.local_addr().unwrap());
    let (mut child, _rx, lines) = spawn_frictiond(&[
        "demo",
        "--fast",
        "--duration-s",
        "0.2",
        "--no-record",
        "--set",
        "http.enabled=false",
        "--set",
        "foxglove.enabled=true",
        "--set",
        &listen,
    ]);
    let status = child.wait().unwrap();
    let lines = lines.join().unwrap();
    assert!(status.success(), "{}", lines.join("\n"));
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("warning: foxglove.listen = ")
                && l.ends_with("running without the Foxglove server")),
        "{}",
        lines.join("\n")
    );
    assert!(
        lines.iter().any(|l| l.contains("demo summary")),
        "{}",
        lines.join("\n")
    );
    drop(taken);
}
