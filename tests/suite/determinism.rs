//! Determinism, as in copper-rs: run the simulated rig live into a recording, replay it, and
//! compare the per-cycle results byte for byte with those computed (and logged) live; and the
//! operating points likewise.

use std::path::{Path, PathBuf};

use frictiond::config::{Config, DbcSource};
use frictiond::daemon::record_to::RecordTo;
use frictiond::recording::reader::{Item, Reader};
use frictiond::replay::{self, ReplayOptions};
use frictiond::result::{CycleResult, OperatingPoint};
use frictiond::simulated::{self, SimulatedOptions};

const DEMO: &str = include_str!("../../config/demo.toml");

fn json<T: serde::Serialize>(results: &[T]) -> Vec<String> {
    results
        .iter()
        .map(|r| serde_json::to_string(r).unwrap())
        .collect()
}

/// Asserts two result streams are byte for byte equal; names the first cycle that differs.
fn assert_same(a: &[String], b: &[String], what: &str) {
    assert_eq!(
        a.len(),
        b.len(),
        "{what}: {} vs {} cycles",
        a.len(),
        b.len()
    );
    if let Some(i) = (0..a.len()).find(|&i| a[i] != b[i]) {
        let at = a[i]
            .bytes()
            .zip(b[i].bytes())
            .position(|(x, y)| x != y)
            .unwrap_or(0);
        let lo = at.saturating_sub(60);
        panic!(
            "{what}: cycle {i} differs at byte {at}:\n  {}\n  {}",
            &a[i][lo..(at + 60).min(a[i].len())],
            &b[i][lo..(at + 60).min(b[i].len())]
        );
    }
}

fn files_in(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    v.sort();
    v
}

/// Takes the live run's results and operating points.
#[derive(Default)]
struct Collect {
    results: Vec<CycleResult>,
    points: Vec<OperatingPoint>,
}

impl frictiond::daemon::Observer for Collect {
    fn result(&mut self, r: &CycleResult, _completed: std::time::Instant) {
        self.results.push(r.clone());
    }
    fn point(&mut self, p: &OperatingPoint) {
        self.points.push(p.clone());
    }
}

fn replay_all(files: &[PathBuf], sets: &[&str]) -> Vec<CycleResult> {
    replay_with_points(files, sets).0
}

fn replay_with_points(files: &[PathBuf], sets: &[&str]) -> (Vec<CycleResult>, Vec<OperatingPoint>) {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let config = replay::replay_config(files, None, &sets).unwrap();
    let mut out = Vec::new();
    let s = replay::replay(
        files,
        &config,
        &ReplayOptions::default(),
        |r| out.push(r.clone()),
        |_| {},
    )
    .unwrap();
    assert!(s.stopped_by.is_none(), "{:?}", s.stopped_by);
    // The recording's own DBC attachment decoded its CAN frames.
    assert!(config.core.signal_map.is_some());
    assert!(s.counters.can.decoded > 0, "{:?}", s.counters.can);
    assert_eq!(s.counters.can.undecoded, 0);
    assert!(s.skipped.is_empty(), "{:?}", s.skipped);
    // The live run's results are in the recording, counted though not decoded.
    assert_eq!(s.recorded_results as usize, out.len());
    (out, s.points)
}

#[test]
fn record_replay_compare_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    // With the DBC, the simulated rig sends torque (1 kHz) and temperatures as CAN frames, and the
    // replay decodes them with the DBC text attached to the recording.
    let dbc = [DbcSource {
        name: "frictiond.dbc".into(),
        origin: "frictiond.dbc".into(),
        text: include_str!("../../config/frictiond.dbc").into(),
    }];
    let config = Config::from_toml_str_with_dbc(
        DEMO,
        Path::new("demo.toml"),
        // Short steady windows and points, so that the 6 s run (about 100 cycles) has one.
        &[
            "sim.torque_over_can=true".into(),
            "steady.cycles=10".into(),
            "points.cycles=20".into(),
        ],
        &dbc,
    )
    .unwrap();
    let options = SimulatedOptions {
        duration_s: Some(6.0),
        record: Some(RecordTo {
            dir: dir.to_path_buf(),
            prefix: "det".into(),
            // Small files so that the run spans several: rotation must not change anything.
            options: frictiond::recording::writer::RecorderOptions {
                max_file_duration_ns: 2_000_000_000,
                ..Default::default()
            },
            queue_capacity: 1 << 16,
            attachments: vec![("demo.toml".into(), "application/toml".into(), DEMO.into())],
        }),
    };
    let mut live = Collect::default();
    let summary = simulated::run(
        &config,
        &options,
        &frictiond::daemon::Shutdown::new(),
        &mut live,
    )
    .unwrap();
    let Collect {
        results: live_results,
        points: live_points,
    } = live;
    assert!(
        summary.counters.can.decoded > 5_000,
        "{:?}",
        summary.counters.can
    );
    let logger = summary.logger.unwrap();
    assert_eq!(logger.status.overflow, 0);
    assert!(logger.status.error.is_none(), "{:?}", logger.status.error);
    assert!(live_results.len() >= 95, "{} cycles", live_results.len());
    let files = files_in(dir);
    assert!(files.len() >= 3, "{files:?}");

    // The raw CAN frames keep both stamps: in process, the receive time is the simulated
    // module's time, which is also its hardware stamp.
    let mut frames = 0;
    for item in Reader::new(&files) {
        if let Item::Raw {
            record: frictiond::record::Record::Can(f),
            ..
        } = item.unwrap()
        {
            assert_eq!(f.hw_t_ns, Some(f.t_ns), "{f:?}");
            frames += 1;
        }
    }
    assert!(frames > 5_000, "{frames} CAN frames recorded");

    // The results logged live are the live results.
    let logged: Vec<CycleResult> = Reader::new(&files)
        .filter_map(|i| match i.unwrap() {
            Item::Result(r) => Some(*r),
            _ => None,
        })
        .collect();
    assert_same(&json(&logged), &json(&live_results), "logged vs live");

    // The operating points: the observer's are the logged ones, and a replay finds the same.
    // The demo rig holds one operating point: one steady point (a hold gives one).
    assert!(
        !live_points.is_empty(),
        "no operating point in {} cycles",
        live_results.len()
    );
    let logged_points = replay::operating_points(&files).unwrap();
    assert_same(
        &json(&logged_points),
        &json(&live_points),
        "logged vs live points",
    );

    // Replay reproduces them byte for byte, twice.
    let (first, replayed_points) = replay_with_points(&files, &[]);
    assert_same(&json(&first), &json(&live_results), "replay vs live");
    assert_same(
        &json(&replayed_points),
        &json(&logged_points),
        "replayed vs logged points",
    );
    let second = replay_all(&files, &[]);
    assert_same(&json(&second), &json(&first), "second replay vs first");

    // A processing override changes only what depends on it.
    let moved = replay_all(&files, &["tdc.offset_deg=1.03"]);
    assert_eq!(moved.len(), first.len());
    for (a, b) in first.iter().zip(&moved) {
        assert_eq!(a.cycle, b.cycle);
        assert_eq!(a.t_end_ns, b.t_end_ns);
        assert_eq!(a.speed_rpm, b.speed_rpm);
        assert_eq!(a.torque_nm, b.torque_nm);
        assert_eq!(a.bmep_bar, b.bmep_bar);
        assert_eq!(a.temperatures_c, b.temperatures_c);
        assert_ne!(a.imep_net_bar, b.imep_net_bar);
        assert_ne!(a.fmep_bar, b.fmep_bar);
        for (ca, cb) in a.cylinders.iter().zip(&b.cylinders) {
            assert!((cb.tdc_offset_deg - ca.tdc_offset_deg - 0.1).abs() < 1e-12);
            let d = cb.imep_net_bar.unwrap() - ca.imep_net_bar.unwrap();
            let predicted = ca.tdc_sensitivity_bar_per_deg.unwrap() * 0.1;
            assert!((d - predicted).abs() < 0.01 * predicted.abs());
        }
    }
}
