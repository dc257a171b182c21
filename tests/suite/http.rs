//! The HTTP server: the JSON endpoints, the Prometheus metrics through a real parser, the
//! WebSocket stream with a slow and a vanished client, the `[http]` config and `frictiond
//! demo` serving live results. Everything listens on 127.0.0.1 with a port the kernel picks.

use crate::common;

use common::http_get as get;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use frictiond::config::Config;
use frictiond::daemon::{CanStatus, LiveStatus, LoggerStatus};
use frictiond::result::{CycleResult, Flag, RollingStats};
use frictiond::sinks::http::{self, HttpFeed, HttpOptions, HttpServer, Pace, Pacer, StreamCounts};
use futures_util::StreamExt;

const DEMO_CONFIG: &str = include_str!("../../config/demo.toml");

fn options(max_updates_hz: f64, send_timeout: Duration) -> HttpOptions {
    HttpOptions {
        listen: "127.0.0.1:0".parse().unwrap(),
        max_updates_hz,
        send_timeout,
        sources: vec!["test".into()],
        ..HttpOptions::default()
    }
}

fn result(cycle: u64, temperatures: usize) -> CycleResult {
    let temperatures_c: BTreeMap<String, f64> = (0..temperatures)
        .map(|i| (format!("thermocouple_{i:05}"), 80.0 + i as f64 * 1e-3))
        .collect();
    CycleResult {
        cycle,
        t_end_ns: 1_000_000_000 + cycle as i64 * 60_000_000,
        speed_rpm: Some(2000.5),
        speed_min_rpm: Some(1990.25),
        speed_max_rpm: Some(2010.125),
        valid: cycle % 7 != 3,
        flags: if cycle % 7 == 3 {
            vec![Flag::SensorDropout]
        } else {
            vec![]
        },
        imep_net_bar: Some(-1.1875 + cycle as f64 * 1e-6),
        imep_gross_bar: Some(-1.125),
        pmep_bar: Some(-0.0625),
        bmep_bar: Some(-2.734_745_871_517_671),
        fmep_bar: Some(1.548_307_842_971_23),
        fmep_u_bar: None,
        torque_nm: Some(-43.5),
        friction_torque_nm: Some(24.620_262_334_222_726),
        friction_power_kw: Some(5.15625),
        pmax_bar: Some(31.5),
        intake_pressure_bar: None,
        oil_pressure_bar: None,
        cam_torque_mean_nm: None,
        cam_torque_event_mean_nm: None,
        cam_drive_fmep_bar: None,
        tdc_sensitivity_bar_per_deg: None,
        imep_net_cov_pct: None,
        imep_net_lnv_pct: None,
        cylinders: vec![],
        temperatures_c,
        slow: vec![],
        stats: Some(RollingStats {
            cycles: 50,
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

fn start(options: &HttpOptions) -> (HttpServer, HttpFeed) {
    http::start(options).unwrap()
}

/// Waits until `done` holds, checking every 10 ms; panics with `what` after 20 s.
fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    for _ in 0..2000 {
        if done() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    panic!("gave up waiting: {what}");
}

#[test]
fn json_endpoints_health_and_metrics() {
    let (server, feed) = start(&options(10.0, http::DEFAULT_SEND_TIMEOUT));
    let addr = server.local_addr();
    assert!(addr.ip().is_loopback() && addr.port() != 0);

    assert_eq!(get(addr, "/healthz").0, 200);
    let (code, page) = get(addr, "/");
    assert_eq!(code, 200);
    assert!(page.contains("/api/v1/latest"));
    assert_eq!(
        get(addr, "/api/v1/latest").0,
        503,
        "before the first result"
    );

    let first = result(41, 3);
    let last = result(42, 3);
    feed.result(&first);
    feed.result(&last);
    let (code, body) = get(addr, "/api/v1/latest");
    assert_eq!(code, 200);
    let served: CycleResult = serde_json::from_str(&body).unwrap();
    assert_eq!(served, last, "the latest result, bit for bit");

    let mut counters = frictiond::core::Counters {
        cycles: 42,
        invalid_cycles: 6,
        ..Default::default()
    };
    counters.records = 9000;
    counters.invalid_by_flag = [
        (frictiond::result::Flag::SlowGap, 4),
        (frictiond::result::Flag::TorqueMissing, 3),
    ]
    .into_iter()
    .collect();
    let can_counts = frictiond::sources::can::CanSourceCounters::default().snapshot();
    let status = LiveStatus {
        cycles: 43,
        records: 9001,
        dropped: 5,
        counters,
        shm: Some(Default::default()),
        can: vec![CanStatus {
            interface: "vcan0".into(),
            counters: can_counts,
        }],
        logger: Some(LoggerStatus {
            written: 100,
            overflow: 2,
            not_logged: 0,
            ..LoggerStatus::default()
        }),
        record_dir: Some("recordings".into()),
    };
    feed.status(&status);

    let (code, body) = get(addr, "/api/v1/status");
    assert_eq!(code, 200);
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(v["latest_cycle"], 42);
    assert_eq!(v["sources"][0], "test");
    assert_eq!(v["run"]["cycles"], 43);
    assert_eq!(v["run"]["dropped"], 5);
    assert_eq!(v["run"]["logger"]["overflow"], 2);
    assert_eq!(v["stream"]["published"], 2);

    let (code, text) = get(addr, "/metrics");
    assert_eq!(code, 200);
    let scrape = prometheus_parse::Scrape::parse(text.lines().map(|l| Ok(l.to_string()))).unwrap();
    let value = |name: &str| -> f64 {
        let s = scrape
            .samples
            .iter()
            .find(|s| s.metric == name)
            .unwrap_or_else(|| panic!("no sample {name}"));
        match s.value {
            prometheus_parse::Value::Counter(v)
            | prometheus_parse::Value::Gauge(v)
            | prometheus_parse::Value::Untyped(v) => v,
            _ => panic!("{name}: not a plain value"),
        }
    };
    assert_eq!(value("frictiond_cycles_total"), 43.0);
    assert_eq!(value("frictiond_invalid_cycles_total"), 6.0);
    assert_eq!(value("frictiond_dropped_records_total"), 5.0);
    let by_flag = |flag: &str| {
        scrape
            .samples
            .iter()
            .find(|s| {
                s.metric == "frictiond_invalid_cycles_by_flag_total"
                    && s.labels.get("flag") == Some(flag)
            })
            .map(|s| s.value.clone())
    };
    assert_eq!(
        by_flag("slow_gap"),
        Some(prometheus_parse::Value::Counter(4.0))
    );
    assert_eq!(
        by_flag("torque_missing"),
        Some(prometheus_parse::Value::Counter(3.0))
    );
    assert_eq!(value("frictiond_logger_overflow_total"), 2.0);
    assert_eq!(value("frictiond_shm_seq_gaps_total"), 0.0);
    assert_eq!(value("frictiond_latest_fmep_bar"), last.fmep_bar.unwrap());
    assert_eq!(
        value("frictiond_latest_imep_net_bar"),
        last.imep_net_bar.unwrap()
    );
    assert_eq!(value("frictiond_latest_bmep_bar"), last.bmep_bar.unwrap());
    assert_eq!(
        value("frictiond_latest_friction_torque_newton_metres"),
        last.friction_torque_nm.unwrap()
    );
    assert_eq!(value("frictiond_fmep_ci95_bar"), 0.0112);
    let can = scrape
        .samples
        .iter()
        .find(|s| s.metric == "frictiond_can_frames_total")
        .unwrap();
    assert_eq!(can.labels.get("interface"), Some("vcan0"));
    let types: Vec<_> = scrape.docs.keys().collect();
    assert!(types.len() > 20, "every family has its help: {types:?}");
    server.stop();
}

#[test]
fn points_endpoint_keeps_the_latest_200_oldest_first() {
    use frictiond::result::{OperatingPoint, PointTrigger};
    let (server, feed) = start(&options(10.0, http::DEFAULT_SEND_TIMEOUT));
    let (code, body) = get(server.local_addr(), "/api/v1/points");
    assert_eq!(code, 200);
    assert_eq!(body, "[]");
    let point = |n: u32| OperatingPoint {
        point: n,
        trigger: if n % 2 == 0 {
            PointTrigger::Steady
        } else {
            PointTrigger::Mark
        },
        label: (n % 2 == 1).then(|| format!("point {n}")),
        stage: Some("full".into()),
        first_cycle: u64::from(n) * 100,
        last_cycle: u64::from(n) * 100 + 19,
        t_start_ns: 0,
        t_end_ns: 1,
        cycles: 20,
        invalid_cycles: 0,
        speed_rpm: None,
        fmep_bar: None,
        fmep_uncertainty_bar: None,
        friction_torque_nm: None,
        friction_power_kw: None,
        imep_net_bar: None,
        bmep_bar: None,
        torque_nm: None,
        pmax_bar: None,
        intake_pressure_bar: None,
        oil_pressure_bar: None,
        cam_torque_mean_nm: None,
        cam_torque_event_mean_nm: None,
        cam_drive_fmep_bar: None,
        temperatures_c: BTreeMap::new(),
    };
    for n in 0..250 {
        feed.point(&point(n));
    }
    let (code, body) = get(server.local_addr(), "/api/v1/points");
    assert_eq!(code, 200);
    let got: Vec<OperatingPoint> = serde_json::from_str(&body).unwrap();
    assert_eq!(got.len(), http::MAX_POINTS);
    assert_eq!(got[0], point(50));
    assert_eq!(got.last(), Some(&point(249)));
    server.stop();
}

/// A stream client that reads every message: how many, and the last cycle it saw.
#[derive(Default)]
struct Reader {
    messages: AtomicU64,
    last_cycle: AtomicU64,
    out_of_order: AtomicU64,
}

#[test]
fn stream_keeps_pace_with_a_slow_and_a_vanished_client() {
    // Large results fill the slow client's socket buffers after some hundred sends.
    let (server, feed) = start(&options(1000.0, Duration::from_millis(200)));
    let url = format!("ws://{}/api/v1/stream", server.local_addr());
    let client_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();

    let reader = Arc::new(Reader::default());
    let (good, _) = client_rt
        .block_on(tokio_tungstenite::connect_async(&url))
        .unwrap();
    let r = reader.clone();
    client_rt.spawn(async move {
        let mut good = good;
        while let Some(Ok(m)) = good.next().await {
            if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
                let v: CycleResult = serde_json::from_str(&t).unwrap();
                if v.cycle < r.last_cycle.load(Ordering::Relaxed) {
                    r.out_of_order.fetch_add(1, Ordering::Relaxed);
                }
                r.last_cycle.store(v.cycle, Ordering::Relaxed);
                r.messages.fetch_add(1, Ordering::Relaxed);
            }
        }
    });
    // The slow client is connected and never reads; the vanished one goes away at once.
    let (slow, _) = client_rt
        .block_on(tokio_tungstenite::connect_async(&url))
        .unwrap();
    let (vanished, _) = client_rt
        .block_on(tokio_tungstenite::connect_async(&url))
        .unwrap();
    drop(vanished);
    wait_for("three clients accepted", || {
        feed.stream_counts().clients_accepted == 3
    });

    let mut pushed = 0u64;
    let counts = |f: &HttpFeed| -> StreamCounts { f.stream_counts() };
    while counts(&feed).clients_dropped_slow == 0 && pushed < 20_000 {
        feed.result(&result(pushed, 4000));
        pushed += 1;
        // The core's pace, roughly: every push returns at once whatever the clients do.
        assert_eq!(counts(&feed).published, pushed, "the hand-off never waits");
        std::thread::sleep(Duration::from_millis(1));
    }
    let last = pushed - 1;
    // One more after the drop: the good client still gets the newest result.
    feed.result(&result(pushed, 4000));
    wait_for("the good client got the last result", || {
        reader.last_cycle.load(Ordering::Relaxed) == pushed
    });
    wait_for("the vanished client counted as closed", || {
        counts(&feed).clients_closed >= 1
    });
    let c = counts(&feed);
    assert_eq!(c.published, pushed + 1);
    assert_eq!(
        c.clients_dropped_slow, 1,
        "the slow client is dropped: {c:?}"
    );
    assert_eq!(
        c.clients_connected, 1,
        "only the good client is left: {c:?}"
    );
    assert!(c.updates_sent >= reader.messages.load(Ordering::Relaxed));
    assert_eq!(reader.out_of_order.load(Ordering::Relaxed), 0);
    assert!(last > 0);

    // The status shows the stream's counts too.
    let (_, body) = get(server.local_addr(), "/api/v1/status");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(v["stream"]["clients_dropped_slow"], 1);
    drop(slow);
    server.stop();
    client_rt.shutdown_timeout(Duration::from_millis(200));
}

#[test]
fn stream_paces_a_client_to_max_updates_hz() {
    // At 1 update a second and 200 results pushed in a burst, the client gets the first one
    // it sees and skips the others; a second burst within its period is skipped too, but its
    // newest result goes out once the stream has been quiet for a period.
    let (server, feed) = start(&options(1.0, http::DEFAULT_SEND_TIMEOUT));
    let url = format!("ws://{}/api/v1/stream", server.local_addr());
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (mut client, _) = rt.block_on(tokio_tungstenite::connect_async(&url)).unwrap();
    wait_for("the client accepted", || {
        feed.stream_counts().clients_accepted == 1
    });
    for cycle in 0..200 {
        feed.result(&result(cycle, 0));
    }
    let first = rt.block_on(client.next()).unwrap().unwrap();
    let first: CycleResult = serde_json::from_str(first.to_text().unwrap()).unwrap();
    let burst = Instant::now();
    for cycle in 200..400 {
        feed.result(&result(cycle, 0));
    }
    let second = rt.block_on(client.next()).unwrap().unwrap();
    let quiet = burst.elapsed();
    let second: CycleResult = serde_json::from_str(second.to_text().unwrap()).unwrap();
    assert_eq!(second.cycle, 399, "the newest result of the second burst");
    assert!(
        quiet >= Duration::from_millis(900),
        "sent once the stream was quiet for a period: after {quiet:?}"
    );
    wait_for("the second send counted", || {
        feed.stream_counts().updates_sent == 2
    });
    let c = feed.stream_counts();
    assert_eq!(c.updates_skipped, second.cycle - first.cycle - 1);
    drop(client);
    server.stop();
}

/// Runs the pacer over results arriving at `arrivals` (offsets from a start) as a stream
/// task does: the held result goes out when it is due unless a newer one comes first.
/// Returns, for each send, the index of the result and when it went out.
fn pace(period: Duration, arrivals: &[Duration]) -> Vec<(usize, Duration)> {
    let t0 = Instant::now();
    let mut pacer = Pacer::new(period);
    let mut held = None;
    let mut sends = Vec::new();
    let fire_due = |pacer: &mut Pacer,
                    held: &mut Option<usize>,
                    sends: &mut Vec<(usize, Duration)>,
                    until: Option<Instant>| {
        if let Some(due) = pacer.due() {
            if until.is_none_or(|u| due <= u) {
                pacer.sent(due);
                sends.push((held.take().unwrap(), due - t0));
            }
        }
    };
    for (i, &at) in arrivals.iter().enumerate() {
        let now = t0 + at;
        fire_due(&mut pacer, &mut held, &mut sends, Some(now));
        match pacer.arrived(now) {
            Pace::Send => {
                pacer.sent(now);
                held = None;
                sends.push((i, at));
            }
            Pace::Skip => held = Some(i),
        }
    }
    fire_due(&mut pacer, &mut held, &mut sends, None);
    sends
}

/// Checks the pacing rule's three promises on one arrival pattern.
fn check_pacing(what: &str, period: Duration, arrivals: &[Duration]) -> Vec<(usize, Duration)> {
    let sends = pace(period, arrivals);
    // At most one send a period: sends at least a period apart.
    for w in sends.windows(2) {
        assert!(
            w[1].1 - w[0].1 >= period,
            "{what}: sends {:?} and {:?} closer than a period",
            w[0],
            w[1]
        );
    }
    // No send waits behind the pacing: a result that arrives a period or more after the
    // last send goes out at its arrival.
    for (i, &at) in arrivals.iter().enumerate() {
        let last = sends
            .iter()
            .filter(|s| s.0 < i && s.1 <= at)
            .map(|s| s.1)
            .max();
        if last.is_none_or(|l| at - l >= period) {
            assert!(
                sends.contains(&(i, at)),
                "{what}: result {i} at {at:?} not sent at once"
            );
        }
    }
    // The last result is always delivered, a period after it came at the latest.
    let (i, at) = *sends.last().unwrap();
    assert_eq!(i, arrivals.len() - 1, "{what}: the last result is sent");
    assert!(at <= *arrivals.last().unwrap() + period, "{what}");
    sends
}

#[test]
fn pacing_drops_never_delays_and_ends_with_the_latest() {
    let ms = Duration::from_millis;
    let period = ms(100); // 10 Hz
                          // The demo engine: a cycle every 60 ms for 30 s. Every other result goes out, each at
                          // its arrival; none waits.
    let engine: Vec<Duration> = (0..=500).map(|i| ms(60 * i)).collect();
    let sends = check_pacing("60 ms cycles", period, &engine);
    assert!(
        sends.iter().all(|&(i, at)| at == engine[i]),
        "no send delayed"
    );
    assert!(
        sends.len() as u64 <= 30 * 10 + 1,
        "{} sends in 30 s",
        sends.len()
    );
    assert_eq!(sends.len(), 251);

    // Faster than the pace (every 7 ms for 10 s): at most 10 a second, all at arrival
    // except the last, which comes a period after it.
    let fast: Vec<Duration> = (0..1430).map(|i| ms(7 * i)).collect();
    let sends = check_pacing("7 ms cycles", period, &fast);
    let span = fast.last().unwrap().as_secs_f64() + 0.1;
    assert!(
        sends.len() as f64 <= span * 10.0 + 1.0,
        "{} sends in {span} s",
        sends.len()
    );
    assert!(sends[..sends.len() - 1]
        .iter()
        .all(|&(i, at)| at == fast[i]));

    // Slower than the pace: every result goes out at once.
    let slow: Vec<Duration> = (0..50).map(|i| ms(150 * i)).collect();
    let sends = check_pacing("150 ms cycles", period, &slow);
    assert_eq!(sends.len(), slow.len());

    // A burst and then silence (the run's end): the first at once, the newest a period
    // after it came; a result that comes just after a send waits only for the quiet.
    let burst: Vec<Duration> = (0..100).map(|i| Duration::from_micros(10 * i)).collect();
    let sends = check_pacing("burst", period, &burst);
    assert_eq!(sends, vec![(0, ms(0)), (99, burst[99] + period)]);
    let sends = check_pacing("one late", period, &[ms(0), ms(30)]);
    assert_eq!(sends, vec![(0, ms(0)), (1, ms(130))]);

    // Irregular arrivals (a slow engine with jitter): the three promises hold.
    let mut t = 0u64;
    let jitter: Vec<Duration> = (0..2000u64)
        .map(|i| {
            t += (i * 7919 % 173) + 5;
            ms(t)
        })
        .collect();
    check_pacing("jittered", period, &jitter);
}

#[test]
fn stream_sends_at_once_and_ends_with_the_latest() {
    // The demo engine's pace (a result every 60 ms) against 10 updates a second: the results
    // that go out leave at once, not after a pacing sleep, and the last one arrives.
    let hz = 10.0;
    let (server, feed) = start(&options(hz, http::DEFAULT_SEND_TIMEOUT));
    let url = format!("ws://{}/api/v1/stream", server.local_addr());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let (mut client, _) = rt.block_on(tokio_tungstenite::connect_async(&url)).unwrap();
    wait_for("the client accepted", || {
        feed.stream_counts().clients_accepted == 1
    });
    let pushed = 40u64;
    let push_at = Arc::new(std::sync::Mutex::new(vec![
        None::<Instant>;
        pushed as usize
    ]));
    let receiver = {
        let push_at = push_at.clone();
        rt.spawn(async move {
            let mut got = Vec::new();
            while let Some(Ok(m)) = client.next().await {
                let at = Instant::now();
                if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
                    let v: CycleResult = serde_json::from_str(&t).unwrap();
                    let pushed_at = push_at.lock().unwrap()[v.cycle as usize].unwrap();
                    got.push((v.cycle, at, at - pushed_at));
                    if v.cycle == pushed - 1 {
                        break;
                    }
                }
            }
            got
        })
    };
    let t0 = Instant::now();
    for cycle in 0..pushed {
        let due = t0 + Duration::from_millis(60 * cycle);
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        push_at.lock().unwrap()[cycle as usize] = Some(Instant::now());
        feed.result(&result(cycle, 0));
    }
    let got = rt
        .block_on(async { tokio::time::timeout(Duration::from_secs(10), receiver).await })
        .expect("the last result arrives")
        .unwrap();
    let span = got.last().unwrap().1 - got[0].1;
    assert_eq!(got.last().unwrap().0, pushed - 1, "the last result arrives");
    assert!(
        got.len() as f64 <= span.as_secs_f64() * hz + 1.0,
        "{} updates in {span:?}",
        got.len()
    );
    // With a sleep after each send, a result came on average 50 ms late.
    let mut delays: Vec<Duration> = got.iter().map(|g| g.2).collect();
    delays.sort();
    let median = delays[delays.len() / 2];
    let within = delays
        .iter()
        .filter(|d| **d < Duration::from_millis(30))
        .count();
    assert!(
        median < Duration::from_millis(10) && within * 5 >= delays.len() * 4,
        "delays from the hand-over to the client: {delays:?}"
    );
    wait_for("the sends counted", || {
        feed.stream_counts().updates_sent == got.len() as u64
    });
    let c = feed.stream_counts();
    let first = got[0].0;
    assert_eq!(
        c.updates_skipped,
        pushed - first - got.len() as u64,
        "{c:?}"
    );
    server.stop();
    rt.shutdown_timeout(Duration::from_millis(200));
}

#[test]
fn http_config_defaults_and_problems() {
    let load = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::from_toml_str(DEMO_CONFIG, Path::new("demo.toml"), &sets)
    };
    let c = load(&[]).unwrap();
    assert!(c.http.enabled);
    assert_eq!(
        c.http.listen,
        "127.0.0.1:8080".parse::<SocketAddr>().unwrap()
    );
    assert_eq!(c.http.max_updates_hz, 10.0);
    assert!(c.http.is_loopback() && c.http.exposure_warning().is_none());

    let open = load(&["http.listen=0.0.0.0:8080"]).unwrap();
    let warning = open.http.exposure_warning().unwrap();
    assert!(warning.contains("not a loopback address"), "{warning}");
    assert!(load(&["http.listen=[::1]:0"]).unwrap().http.is_loopback());

    let bad = load(&["http.listen=localhost"]).unwrap_err().to_string();
    assert!(
        bad.contains("http.listen") && bad.contains("not a socket address"),
        "{bad}"
    );
    let bad = load(&["http.max_updates_hz=0"]).unwrap_err().to_string();
    assert!(bad.contains("http.max_updates_hz"), "{bad}");
    let bad = load(&["http.port=1"]).unwrap_err().to_string();
    assert!(bad.contains("port"), "{bad}");
}

#[test]
fn demo_serves_live_results() {
    let mut cmd = Command::new(common::bin());
    cmd.args([
        "demo",
        "--duration-s",
        "3",
        "--no-record",
        "--set",
        "http.listen=127.0.0.1:0",
    ]);
    let (mut child, addr, lines) = common::spawn_with_http(cmd, None, Duration::from_secs(30));
    assert!(addr.ip().is_loopback());
    let mut latest = None;
    // The first cycles come before the rolling window has any; wait for one that has.
    wait_for("a result with statistics on /api/v1/latest", || {
        let (code, body) = get(addr, "/api/v1/latest");
        if code == 200 {
            latest = Some(serde_json::from_str::<CycleResult>(&body).unwrap());
        }
        latest.as_ref().is_some_and(|l| l.stats.is_some())
    });
    let latest = latest.unwrap();
    assert!(latest.fmep_bar.is_some() && latest.stats.is_some());
    wait_for("the status has the run's counters", || {
        let (_, body) = get(addr, "/api/v1/status");
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        v["run"]["cycles"].as_u64().is_some_and(|c| c > 0)
    });
    let status = child.wait().unwrap();
    let lines = lines.join().unwrap();
    assert!(status.success(), "{}", lines.join("\n"));
}
