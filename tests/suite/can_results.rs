//! CAN output: the frames of a result decode through the shipped DBC to the
//! values of the result; missing values are sent as "not available"; the sender delivers
//! frames over the in-process bus at its period (frames counted against virtual time).

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use frictiond::can_codec::dbc::{Dbc, DecodeOutcome, SignalMap};
use frictiond::can_codec::results::{ResultFrames, RESULT_MESSAGES};
use frictiond::config::{Config, DbcSource, LoadError};
use frictiond::daemon::{OnResult, Shutdown};
use frictiond::record::{CanFrame, ScalarSample};
use frictiond::result::{CycleResult, Flag};
use frictiond::simulated::{self, SimulatedOptions};
use frictiond::sinks::can_results::{
    run_result_sender, CanOut, ResultSenderCounters, ResultSenderError,
};
use frictiond::sources::can::{CanPort, CanRx, InProcessBus};
use tokio::sync::watch;

const DEMO: &str = include_str!("../../config/demo.toml");

fn demo_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/demo.toml")
}

fn shipped() -> Dbc {
    Dbc::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/frictiond.dbc")).unwrap()
}

/// Every results signal, with its message, its resolution (one LSB, as the DBC is meant to
/// define it) and the result's value it carries. Written out here rather than taken from the
/// encoder, so that the test checks the encoder against an independent statement.
type Expect = fn(&CycleResult) -> Option<f64>;
const SIGNALS: &[(&str, &str, f64, Expect)] = &[
    ("RESULTS_MEP", "FMEP", 0.001, |r| r.fmep_bar),
    ("RESULTS_MEP", "IMEPn", 0.001, |r| r.imep_net_bar),
    ("RESULTS_MEP", "BMEP", 0.001, |r| r.bmep_bar),
    ("RESULTS_MEP", "CycleCounter", 1.0, |r| {
        Some((r.cycle % 65536) as f64)
    }),
    ("RESULTS_STATE", "FrictionTorque", 0.001, |r| {
        r.friction_torque_nm
    }),
    ("RESULTS_STATE", "ResultSpeed", 0.25, |r| r.speed_rpm),
    ("RESULTS_STATE", "Valid", 1.0, |r| {
        Some(if r.valid { 1.0 } else { 0.0 })
    }),
    ("RESULTS_FMEP_STATS", "FMEPMean", 0.001, |r| {
        r.stats.as_ref().map(|s| s.fmep_mean_bar)
    }),
    ("RESULTS_FMEP_STATS", "FMEPCI95", 0.0001, |r| {
        r.stats.as_ref().map(|s| s.fmep_ci95_bar)
    }),
    ("RESULTS_FMEP_STATS", "FMEPUncertainty", 0.0001, |r| {
        r.stats.as_ref().map(|s| s.fmep_uncertainty_bar)
    }),
    ("RESULTS_FMEP_STATS", "WindowCycles", 1.0, |r| {
        r.stats.as_ref().map(|s| f64::from(s.cycles))
    }),
    ("RESULTS_TORQUE_STATS", "FrictionTorqueMean", 0.001, |r| {
        r.stats.as_ref().map(|s| s.friction_torque_mean_nm)
    }),
    ("RESULTS_TORQUE_STATS", "FrictionTorqueCI95", 0.001, |r| {
        r.stats.as_ref().map(|s| s.friction_torque_ci95_nm)
    }),
    (
        "RESULTS_TORQUE_STATS",
        "FrictionTorqueUncertainty",
        0.001,
        |r| r.stats.as_ref().map(|s| s.friction_torque_uncertainty_nm),
    ),
    ("RESULTS_MEP_STATS", "IMEPnMean", 0.001, |r| {
        r.stats.as_ref().map(|s| s.imep_net_mean_bar)
    }),
    ("RESULTS_MEP_STATS", "BMEPMean", 0.001, |r| {
        r.stats.as_ref().map(|s| s.bmep_mean_bar)
    }),
    ("RESULTS_MEP_STATS", "FMEPStd", 0.0001, |r| {
        r.stats.as_ref().map(|s| s.fmep_std_bar)
    }),
    ("RESULTS_MEP_STATS", "FMEPCoV", 0.01, |r| {
        r.stats.as_ref().map(|s| s.fmep_cov_pct)
    }),
];

/// The demo config with its `[can]` table replaced by one that maps every results signal
/// (and InvalidReason) to a channel named after it, so that the daemon's own CAN decoder
/// reads the frames back.
fn decoding_config_text() -> String {
    let start = DEMO
        .find("\n[can]\n")
        .expect("the demo config has a [can] table")
        + 1;
    let end = start + DEMO[start..].find("\n[").expect("a table follows [can]") + 1;
    let mut names: Vec<(&str, &str)> = SIGNALS.iter().map(|s| (s.0, s.1)).collect();
    names.push(("RESULTS_STATE", "InvalidReason"));
    let mut text = format!("{}{}", &DEMO[..start], &DEMO[end..]);
    for (_, sig) in &names {
        text.push_str(&format!(
            "\n[[channels]]\nname = \"{sig}\"\nkind = \"temperature\"\nunit = \"c\"\n"
        ));
    }
    text.push_str("\n[can]\ndbc_files = [\"frictiond.dbc\"]\nsignals = [\n");
    for (msg, sig) in &names {
        text.push_str(&format!(
            "    {{ message = \"{msg}\", signal = \"{sig}\", channel = \"{sig}\" }},\n"
        ));
    }
    text.push_str("]\n");
    text
}

/// The decoder of the shipped DBC with every results signal mapped, and the channel names.
fn decoder() -> (SignalMap, Vec<String>) {
    let c = Config::from_toml_str(&decoding_config_text(), &demo_path(), &[]).unwrap();
    let map = c.signal_map(&shipped()).unwrap();
    (
        map,
        c.core.channels.iter().map(|ch| ch.name.clone()).collect(),
    )
}

/// Every decoded value of the frames by signal name, with whether it lay outside the
/// signal's DBC range.
fn decode_all(frames: &[CanFrame]) -> Vec<(String, f64, bool)> {
    let (map, names) = decoder();
    let mut out = Vec::new();
    for f in frames {
        let mut samples: Vec<(ScalarSample, bool)> = Vec::new();
        let o = map.decode_flagged(f, &mut samples);
        assert!(
            matches!(o, DecodeOutcome::Decoded { .. }),
            "{:#x}: {o:?}",
            f.id
        );
        for (s, bad) in samples {
            out.push((names[s.channel as usize].clone(), s.value, bad));
        }
    }
    out
}

fn value<'a>(decoded: &'a [(String, f64, bool)], signal: &str) -> &'a (String, f64, bool) {
    decoded
        .iter()
        .find(|d| d.0 == signal)
        .unwrap_or_else(|| panic!("{signal} was not decoded"))
}

/// The demo config (with its DBC) and results of the simulated rig, the last ones with
/// rolling statistics over a window of five cycles.
fn simulated() -> (Config, Vec<CycleResult>) {
    let config = Config::load(&demo_path(), &["friction.window_cycles=5".to_string()]).unwrap();
    let mut results = Vec::new();
    let options = SimulatedOptions {
        duration_s: Some(1.5),
        ..Default::default()
    };
    simulated::run(
        &config,
        &options,
        &Shutdown::new(),
        &mut OnResult(|r: &CycleResult| results.push(r.clone())),
    )
    .unwrap();
    assert!(results.len() >= 8, "{} cycles", results.len());
    (config, results)
}

#[test]
fn frames_of_a_simulated_result_decode_through_the_shipped_dbc_to_its_values() {
    let (config, results) = simulated();
    let enc = config.result_frames().unwrap();
    assert_eq!(enc.frames_per_result(), 5);
    let r = results.last().unwrap();
    assert!(r.stats.is_some() && r.fmep_bar.is_some() && r.friction_torque_nm.is_some());
    let mut frames = Vec::new();
    enc.frames(r, &mut frames);
    let ids: Vec<u32> = frames.iter().map(|f| f.id).collect();
    assert_eq!(ids, [0x500, 0x501, 0x502, 0x503, 0x504]);
    for f in &frames {
        assert_eq!(f.data.len(), 8);
        assert_eq!(f.flags, 0, "classic frames with standard identifiers");
        assert_eq!(f.t_ns, r.t_end_ns);
    }
    let decoded = decode_all(&frames);
    for &(msg, sig, lsb, expect) in SIGNALS {
        let v = expect(r).unwrap_or_else(|| panic!("the result has no {sig}"));
        let (_, got, bad) = value(&decoded, sig);
        // Rounding to the nearest raw value is within half a step.
        assert!(
            (got - v).abs() <= lsb / 2.0 + 1e-9,
            "{msg}.{sig}: {v} came back as {got} (resolution {lsb})"
        );
        assert!(!bad, "{msg}.{sig} = {got} lies outside its DBC range");
    }
    let reason = value(&decoded, "InvalidReason").1;
    assert_eq!(reason, if r.valid { 0.0 } else { reason.max(1.0) });
}

#[test]
fn every_simulated_result_round_trips() {
    let (config, results) = simulated();
    let enc = config.result_frames().unwrap();
    let mut frames = Vec::new();
    for r in &results {
        frames.clear();
        enc.frames(r, &mut frames);
        let decoded = decode_all(&frames);
        for &(msg, sig, lsb, expect) in SIGNALS {
            let (_, got, bad) = value(&decoded, sig);
            match expect(r) {
                Some(v) if v.is_finite() => assert!(
                    (got - v).abs() <= lsb / 2.0 + 1e-9,
                    "cycle {}: {msg}.{sig}: {v} came back as {got}",
                    r.cycle
                ),
                // The first cycles have no rolling statistics: not available, which lies
                // outside the range.
                _ => assert!(bad, "cycle {}: {msg}.{sig} = {got} is not flagged", r.cycle),
            }
        }
    }
}

#[test]
fn missing_values_are_sent_as_not_available() {
    let (config, results) = simulated();
    let enc = config.result_frames().unwrap();
    let mut r = results.last().unwrap().clone();
    r.fmep_bar = None;
    r.bmep_bar = None;
    r.friction_torque_nm = None;
    r.speed_rpm = None;
    r.stats = None;
    r.valid = false;
    r.flags = vec![Flag::TorqueMissing, Flag::SpeedLow];
    let mut frames = Vec::new();
    enc.frames(&r, &mut frames);
    // FMEP and BMEP (signed 16 bits) are raw 0x8000, least significant byte first; IMEPn is
    // still there.
    assert_eq!(frames[0].data[0..2], [0x00, 0x80]);
    assert_eq!(frames[0].data[4..6], [0x00, 0x80]);
    assert_ne!(frames[0].data[2..4], [0x00, 0x80]);
    // FrictionTorque (signed 32 bits) is 0x80000000 and ResultSpeed (unsigned) 0xFFFF.
    assert_eq!(frames[1].data[0..4], [0, 0, 0, 0x80]);
    assert_eq!(frames[1].data[4..6], [0xFF, 0xFF]);
    // Valid is 0 and InvalidReason 6 (torque_missing), the first flag: byte 6 is 6 << 1.
    assert_eq!(frames[1].data[6], 6 << 1);
    // Every statistic is not available: FMEPMean 0x8000, then unsigned 0xFFFF, and so on.
    assert_eq!(
        frames[2].data,
        [0x00, 0x80, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]
    );
    assert_eq!(
        frames[3].data,
        [0x00, 0x00, 0x80, 0xFF, 0xFF, 0xFF, 0xFF, 0x00]
    );
    assert_eq!(
        frames[4].data,
        [0x00, 0x80, 0x00, 0x80, 0xFF, 0xFF, 0xFF, 0xFF]
    );
    // Through the decoder, each not-available value is outside its DBC range.
    let decoded = decode_all(&frames);
    for sig in [
        "FMEP",
        "BMEP",
        "FrictionTorque",
        "ResultSpeed",
        "FMEPMean",
        "FMEPCI95",
        "WindowCycles",
        "FrictionTorqueMean",
        "FMEPCoV",
    ] {
        assert!(value(&decoded, sig).2, "{sig} is not flagged");
    }
    assert!((value(&decoded, "FMEP").1 + 32.768).abs() < 1e-9);
    assert_eq!(value(&decoded, "ResultSpeed").1, 65535.0 * 0.25);
    assert!(!value(&decoded, "IMEPn").2);
    assert_eq!(value(&decoded, "Valid").1, 0.0);
    assert_eq!(value(&decoded, "InvalidReason").1, 6.0);
    // An invalid cycle with no flag says "unspecified" (127).
    r.flags.clear();
    frames.clear();
    enc.frames(&r, &mut frames);
    assert_eq!(value(&decode_all(&frames), "InvalidReason").1, 127.0);
}

#[test]
fn values_beyond_the_range_are_sent_at_its_limit_never_as_not_available() {
    let enc = ResultFrames::new(&shipped()).unwrap();
    let (_, results) = simulated();
    let mut r = results.last().unwrap().clone();
    r.fmep_bar = Some(-1e6);
    r.imep_net_bar = Some(45.0);
    r.speed_rpm = Some(-3.0);
    r.friction_torque_nm = Some(f64::NAN);
    // The cycle counter reserves no raw value: all ones is cycle 65535.
    r.cycle = 3 * 65536 + 65535;
    let mut frames = Vec::new();
    enc.frames(&r, &mut frames);
    let decoded = decode_all(&frames);
    assert!((value(&decoded, "FMEP").1 + 30.0).abs() < 1e-9);
    assert!((value(&decoded, "IMEPn").1 - 30.0).abs() < 1e-9);
    assert_eq!(value(&decoded, "ResultSpeed").1, 0.0);
    assert_eq!(value(&decoded, "CycleCounter").1, 65535.0);
    // A value that is not a number is not available.
    assert!(value(&decoded, "FrictionTorque").2);
}

#[test]
fn a_dbc_without_the_results_messages_is_refused_by_name() {
    let text = "VERSION \"\"\n\nBU_: A\n\nBO_ 1280 RESULTS_MEP: 8 A\n \
                SG_ FMEP : 0|16@1- (0.001,0) [-30|30] \"bar\" A\n";
    let dbc = Dbc::parse(text, Path::new("partial.dbc")).unwrap();
    let e = ResultFrames::new(&dbc).unwrap_err().to_string();
    assert!(e.contains("RESULTS_MEP") && e.contains("IMEPn"), "{e}");
    let mut all = Dbc::default();
    for (m, _) in RESULT_MESSAGES.iter().skip(1) {
        assert!(shipped().signal_names(m).is_some(), "{m}");
    }
    all.merge(shipped()).unwrap();
    assert!(ResultFrames::new(&all).is_ok());
}

/// The demo config with a `[can_out]` table appended.
fn with_can_out(table: &str, dbc: &[DbcSource]) -> Result<Config, LoadError> {
    let text = format!("{DEMO}\n[can_out]\n{table}\n");
    Config::from_toml_str_with_dbc(&text, &demo_path(), &[], dbc)
}

fn shipped_source() -> Vec<DbcSource> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/frictiond.dbc");
    vec![DbcSource {
        name: "frictiond.dbc".into(),
        text: std::fs::read_to_string(&path).unwrap(),
        origin: path,
    }]
}

#[test]
fn the_can_out_table_is_validated_with_its_keys() {
    let ok = with_can_out("interface = \"vcan0\"\nperiod_ms = 100", &shipped_source()).unwrap();
    assert_eq!(
        ok.can_out(),
        Some(CanOut {
            interface: "vcan0".into(),
            period: Duration::from_millis(100),
        })
    );
    // No interface: no results are sent.
    let off = with_can_out("period_ms = 100", &shipped_source()).unwrap();
    assert_eq!(off.can_out(), None);
    let demo = Config::from_toml_str(DEMO, &demo_path(), &[]).unwrap();
    assert_eq!(demo.can_out(), None);

    let err = |table: &str, dbc: &[DbcSource]| with_can_out(table, dbc).unwrap_err().to_string();
    let e = err(
        "interface = \"vcan0\"\ndbc_file = \"x.dbc\"",
        &shipped_source(),
    );
    assert!(e.contains("dbc_file"), "{e}");
    let e = err("interface = \"\"", &shipped_source());
    assert!(e.contains("can_out.interface = \"\""), "{e}");
    let e = err("interface = \"a/b\"", &shipped_source());
    assert!(e.contains("can_out.interface"), "{e}");
    let e = err(
        "interface = \"vcan0\"\nperiod_ms = 70000",
        &shipped_source(),
    );
    assert!(e.contains("can_out.period_ms = 70000"), "{e}");
    let e = err("interface = \"vcan0\"\nperiod_ms = -1", &shipped_source());
    assert!(e.contains("period_ms"), "{e}");
    // Without DBC files, or with one that lacks the results messages.
    let no_dbc = DEMO
        .replace("dbc_files = [\"frictiond.dbc\"]", "dbc_files = []")
        .replace("signals = [", "signals_unused = [");
    let start = no_dbc.find("signals_unused").unwrap();
    let end = start + no_dbc[start..].find("]\n").unwrap() + 2;
    let no_dbc = format!(
        "{}{}\n[can_out]\ninterface = \"vcan0\"\n",
        &no_dbc[..start],
        &no_dbc[end..]
    );
    let e = Config::from_toml_str(&no_dbc, &demo_path(), &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("can_out.interface") && e.contains("can.dbc_files"),
        "{e}"
    );
    let mut partial = shipped_source();
    let cut = partial[0].text.find("BO_ 1282").unwrap();
    let rest = partial[0].text[cut..].find("\n\n").unwrap() + cut;
    partial[0].text.replace_range(cut..rest, "");
    partial[0].text = partial[0]
        .text
        .lines()
        .filter(|l| !l.contains(" 1282 "))
        .collect::<Vec<_>>()
        .join("\n");
    let e = err("interface = \"vcan0\"", &partial);
    assert!(
        e.contains("can_out") && e.contains("RESULTS_FMEP_STATS"),
        "{e}"
    );
}

/// A result numbered `cycle`, from a simulated one.
fn numbered(base: &CycleResult, cycle: u64) -> Arc<CycleResult> {
    let mut r = base.clone();
    r.cycle = cycle;
    Arc::new(r)
}

/// The results sender of `config` on its own in-process bus, with a receiver on that bus.
struct Sender {
    bus: InProcessBus,
    rx: CanRx,
    tx: watch::Sender<Option<Arc<CycleResult>>>,
    counters: Arc<ResultSenderCounters>,
    shutdown: Shutdown,
    task: tokio::task::JoinHandle<Result<(), ResultSenderError>>,
}

async fn start_sender(config: &Config, bus: &str, period: Duration) -> Sender {
    let bus = InProcessBus::new(bus);
    let port = CanPort::InProcess(bus.clone());
    let rx = port.open_rx().await.unwrap();
    let (tx, results_rx) = watch::channel(None);
    let counters = Arc::new(ResultSenderCounters::default());
    let shutdown = Shutdown::new();
    let task = tokio::spawn(run_result_sender(
        port,
        config.result_frames().unwrap(),
        results_rx,
        period,
        shutdown.clone(),
        counters.clone(),
    ));
    Sender {
        bus,
        rx,
        tx,
        counters,
        shutdown,
        task,
    }
}

/// The cycle counter of a RESULTS_MEP frame.
fn counter(f: &CanFrame) -> u16 {
    u16::from_le_bytes([f.data[6], f.data[7]])
}

#[tokio::test(start_paused = true)]
async fn with_period_zero_every_result_is_sent() {
    let (config, results) = simulated();
    let Sender {
        bus: _,
        mut rx,
        tx,
        counters,
        shutdown,
        task,
    } = start_sender(&config, "results0", Duration::ZERO).await;
    let base = results.last().unwrap();
    for cycle in 0..20u64 {
        // The core's side: a non-blocking replace of the latest result.
        tx.send_replace(Some(numbered(base, 1000 + cycle)));
        let frames: Vec<CanFrame> = {
            let mut v = Vec::new();
            for _ in 0..5 {
                v.push(rx.recv().await.unwrap());
            }
            v
        };
        assert_eq!(frames[0].id, 0x500);
        assert_eq!(counter(&frames[0]), 1000 + cycle as u16);
        assert_eq!(frames[4].id, 0x504);
    }
    shutdown.trigger();
    task.await.unwrap().unwrap();
    assert_eq!(counters.results.load(Ordering::Relaxed), 20);
    assert_eq!(counters.frames_sent.load(Ordering::Relaxed), 100);
    assert_eq!(counters.send_errors.load(Ordering::Relaxed), 0);
    assert!(rx.try_recv().is_none(), "nothing beyond the 100 frames");
}

#[tokio::test(start_paused = true)]
async fn with_a_period_the_latest_result_is_sent_at_most_once_per_period() {
    let (config, results) = simulated();
    let Sender {
        bus: _,
        mut rx,
        tx,
        counters,
        shutdown,
        task,
    } = start_sender(&config, "results1", Duration::from_millis(100)).await;
    // A result every 10 ms of virtual time for one second: 100 results, of which one per
    // 100 ms period goes out.
    let base = results.last().unwrap();
    for cycle in 0..100u64 {
        tx.send_replace(Some(numbered(base, cycle)));
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    shutdown.trigger();
    task.await.unwrap().unwrap();
    let mut frames = Vec::new();
    while let Some(f) = rx.try_recv() {
        frames.push(f.unwrap());
    }
    let sent = counters.results.load(Ordering::Relaxed);
    assert_eq!(counters.frames_sent.load(Ordering::Relaxed), 5 * sent);
    assert_eq!(frames.len() as u64, 5 * sent);
    assert!((10..=11).contains(&sent), "{sent} results in 1 s at 100 ms");
    // The results sent are the latest at each period: ten cycles apart.
    let counters_sent: Vec<u16> = frames
        .iter()
        .filter(|f| f.id == 0x500)
        .map(counter)
        .collect();
    assert_eq!(counters_sent[0], 0);
    // Ten cycles apart, except that the last one may be the result waiting when the shutdown
    // came (the timer and the shutdown race in virtual time).
    let (last, steady) = counters_sent.split_last().unwrap();
    for w in steady.windows(2) {
        assert_eq!(w[1] - w[0], 10, "{counters_sent:?}");
    }
    let gap = last - steady.last().unwrap();
    assert!((1..=10).contains(&gap), "{counters_sent:?}");
}

#[tokio::test(start_paused = true)]
async fn a_bus_that_is_down_is_counted_and_the_sender_recovers() {
    let (config, results) = simulated();
    let Sender {
        bus,
        mut rx,
        tx,
        counters,
        shutdown,
        task,
    } = start_sender(&config, "results2", Duration::ZERO).await;
    let base = results.last().unwrap();
    bus.set_up(false);
    tx.send_replace(Some(numbered(base, 1)));
    tokio::time::sleep(Duration::from_millis(50)).await;
    let errors =
        counters.send_errors.load(Ordering::Relaxed) + counters.open_errors.load(Ordering::Relaxed);
    assert!(errors >= 1, "a send on a bus that is down is counted");
    assert_eq!(counters.frames_sent.load(Ordering::Relaxed), 0);
    bus.set_up(true);
    let mut rx2 = CanPort::InProcess(bus.clone()).open_rx().await.unwrap();
    tx.send_replace(Some(numbered(base, 2)));
    let f = rx2.recv().await.unwrap();
    assert_eq!((f.id, counter(&f)), (0x500, 2));
    shutdown.trigger();
    task.await.unwrap().unwrap();
    // The receiver open while the bus went down saw the link loss.
    assert!(rx.recv().await.is_err());
}
