//! `frictiond export` end to end: a recording with a steady hold and an operator's mark is
//! exported as CSV and Parquet, and an independent reader (DuckDB, `tests/read_tables.py`)
//! checks the column names, the row counts and values against the JSON results of
//! `frictiond replay --results --points`. Needs python3 with the duckdb package (tests/all.sh
//! installs it); without them the test fails and says so.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use frictiond::config::Config;
use frictiond::core::Core;
use frictiond::record::{OperatorEvent, Record};
use frictiond::recording::{Recorder, RecorderOptions};
use frictiond::sinks::table::{CycleTable, PointTable};

const MARK: &str = "oil 90 C, \"point 7\"";

const DBC: &str = include_str!("../../config/frictiond.dbc");

fn config() -> Config {
    config_of(include_str!("../../config/demo.toml"))
}

fn config_of(toml: &str) -> Config {
    crate::common::shipped_config(
        toml,
        "demo.toml",
        &[
            "steady.cycles=10",
            "points.cycles=20",
            "points.stage=\"full\"",
        ],
    )
}

/// `cycles` simulated cycles written like the live logger does (raw first, then results,
/// traces and points), with an operator's mark after cycle 40.
fn record(config: &Config, dir: &Path, cycles: usize) -> (PathBuf, usize) {
    let mut sim = frictiond::sim::Simulator::new(&config.core, &config.sim).unwrap();
    let mut core = Core::new(&config.core).unwrap();
    let mut rec = Recorder::create(
        dir,
        "exp",
        &RecorderOptions::default(),
        &config.recording_metadata(),
    )
    .unwrap();
    rec.attach(
        "frictiond.dbc",
        frictiond::daemon::record_to::DBC_MEDIA_TYPE,
        DBC.as_bytes(),
    )
    .unwrap();
    let (mut records, mut results, mut seq, mut points) = (Vec::new(), Vec::new(), 0u64, 0);
    for c in 0..cycles {
        records.clear();
        sim.next_cycle(&mut records);
        if c == 40 {
            let t_ns = records.iter().find_map(Record::end_ns).unwrap_or(0);
            records.push(Record::Event(OperatorEvent {
                t_ns,
                kind: "mark".into(),
                text: MARK.into(),
            }));
        }
        for r in records.drain(..) {
            rec.write_raw(seq, &r).unwrap();
            seq += 1;
            core.push(&r, &mut results);
            for r in results.drain(..) {
                rec.write_result(&r).unwrap();
            }
            for t in core.drain_traces() {
                rec.write_trace(&t).unwrap();
            }
            for p in core.drain_points() {
                rec.write_point(&p).unwrap();
                points += 1;
            }
        }
    }
    let summary = rec.finish().unwrap();
    (summary.files[0].path.clone(), points)
}

fn frictiond(args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_frictiond"))
        .args(args)
        .output()
        .expect("the frictiond binary runs");
    assert!(
        out.status.success(),
        "frictiond {args:?}: {:?}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `replay --results --points` of `rec` into `results.jsonl` and `points.jsonl` in `dir`;
/// the number of cycles it gave.
fn replay_to_jsonl(rec: &str, dir: &Path) -> usize {
    let p = |name: &str| dir.join(name).display().to_string();
    frictiond(&[
        "replay",
        rec,
        "--results",
        &p("results.jsonl"),
        "--points",
        &p("points.jsonl"),
    ]);
    std::fs::read_to_string(dir.join("results.jsonl"))
        .unwrap()
        .lines()
        .count()
}

#[test]
fn csv_and_parquet_read_back_with_duckdb_equal_to_the_json() {
    let (logged_points, columns) = tables_read_back(&config(), 120);
    assert!(logged_points >= 2, "{logged_points} operating points");
    assert!(!columns.iter().any(|c| c.contains("mfb50")), "{columns:?}");
}

/// A fired engine's tables hold its burn columns, each cylinder's after its other ones.
#[test]
fn a_fired_recording_exports_its_burn_columns() {
    let config = config_of(include_str!("../../config/demo-fired.toml"));
    let (_, columns) = tables_read_back(&config, 90);
    for k in 1..=4 {
        for name in [
            "mfb10_deg",
            "mfb50_deg",
            "mfb90_deg",
            "heat_release_j",
            "dpdtheta_max_bar_per_deg",
        ] {
            let col = format!("cyl{k}_{name}");
            assert!(columns.contains(&col), "no {col} in {columns:?}");
        }
    }
    assert!(columns.contains(&"imep_net_cov_pct".to_string()));
}

/// Records `cycles` of `config`, replays and exports them as CSV and Parquet and has DuckDB
/// read them back against the JSON: the operating points logged and the cycle columns.
fn tables_read_back(config: &Config, cycles: usize) -> (usize, Vec<String>) {
    let dir = tempfile::tempdir().unwrap();
    let (file, logged_points) = record(config, dir.path(), cycles);
    let d = dir.path();
    let p = |name: &str| d.join(name).display().to_string();
    let rec = file.display().to_string();
    // Export writes every cycle that the replay gives.
    let replayed_cycles = replay_to_jsonl(&rec, d);
    for ext in ["csv", "parquet"] {
        let out = frictiond(&[
            "export",
            &rec,
            "--cycles",
            &p(&format!("cycles.{ext}")),
            "--points",
            &p(&format!("points.{ext}")),
        ]);
        let e = String::from_utf8_lossy(&out.stderr);
        let said = format!(
            "export: {replayed_cycles} cycles to {}",
            p(&format!("cycles.{ext}"))
        );
        assert!(e.contains(&said), "no `{said}` in:\n{e}");
    }
    // The replayed points are the logged ones (same settings), so export's choice of the
    // replay's points loses nothing; the mark's text survives with its comma and quotes.
    let jsonl = std::fs::read_to_string(d.join("points.jsonl")).unwrap();
    let replayed: Vec<frictiond::result::OperatingPoint> = jsonl
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        replayed,
        frictiond::replay::operating_points(std::slice::from_ref(&file)).unwrap()
    );
    assert!(
        replayed.iter().any(|p| p.label.as_deref() == Some(MARK)),
        "{replayed:#?}"
    );
    assert!(replayed.iter().all(|p| p.stage.as_deref() == Some("full")));
    // `--recorded-points` gives the same table here.
    frictiond(&[
        "export",
        &rec,
        "--points",
        &p("points-logged.csv"),
        "--recorded-points",
    ]);
    assert_eq!(
        std::fs::read(d.join("points-logged.csv")).unwrap(),
        std::fs::read(d.join("points.csv")).unwrap()
    );

    let names = |c: Vec<frictiond::sinks::table::Column>| -> Vec<String> {
        c.into_iter().map(|c| c.name).collect()
    };
    let columns = serde_json::json!({
        "cycles": names(CycleTable::new(&config.core).columns()),
        "points": names(PointTable::for_points(&config.core, &replayed).columns()),
    });
    std::fs::write(d.join("columns.json"), columns.to_string()).unwrap();

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_tables.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(d)
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run python3 ({e}): the export test needs python3 with duckdb (`pip install duckdb`)")
        });
    assert!(
        out.status.success(),
        "tests/read_tables.py failed (status {:?}; if duckdb is missing: `pip install duckdb`)\n\
         stdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("all checks passed"), "{stdout}");
    let cycle_columns = columns["cycles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap().to_string())
        .collect();
    (logged_points, cycle_columns)
}

/// Cycles, points and traces as MDF4, read back by asammdf (`tests/read_mdf4.py`, which
/// `tests/all.sh` installs with it): names, units, comments, masters and the recording's
/// metadata in the header, the values equal to the JSON of a replay and the traces to those
/// the core logged.
#[test]
fn mdf4_reads_back_with_asammdf_equal_to_the_json_and_the_logged_traces() {
    let config = config();
    let dir = tempfile::tempdir().unwrap();
    let (file, _) = record(&config, dir.path(), 120);
    let d = dir.path();
    let p = |name: &str| d.join(name).display().to_string();
    let rec = file.display().to_string();
    let out = frictiond(&[
        "export",
        &rec,
        "--cycles",
        &p("cycles.mf4"),
        "--points",
        &p("points.mf4"),
        "--traces",
        &p("traces.mf4"),
    ]);
    let e = String::from_utf8_lossy(&out.stderr);
    // The spooled traces are gone.
    let left: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".part"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    // Export says how many cycles it wrote: every one the replay gives.
    let replayed_cycles = replay_to_jsonl(&rec, d);
    for said in [
        format!("export: {replayed_cycles} cycles to {}", p("cycles.mf4")),
        format!(" cylinder traces to {}", p("traces.mf4")),
    ] {
        assert!(e.contains(&said), "no `{said}` in:\n{e}");
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_mdf4.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(d)
        .arg(&file)
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3 ({e}): the test needs asammdf"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("all checks passed"),
        "tests/read_mdf4.py failed (status {:?}; `pip install asammdf mcap`)\nstdout:\n{stdout}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{stdout}");
    // The traces need an .mf4 name.
    let bad = Command::new(env!("CARGO_BIN_EXE_frictiond"))
        .args(["export", &rec, "--traces", &p("traces.csv")])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("must end in .mf4"));
}

#[test]
fn export_refuses_an_unknown_format_and_nothing_to_do() {
    let config = config();
    let dir = tempfile::tempdir().unwrap();
    let (file, _) = record(&config, dir.path(), 12);
    let rec = file.display().to_string();
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_frictiond"))
            .args(args)
            .output()
            .unwrap()
    };
    let xlsx = dir.path().join("c.xlsx").display().to_string();
    let bad = run(&["export", &rec, "--cycles", &xlsx]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("must end in .csv, .parquet or .mf4"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    assert!(!dir.path().join("c.xlsx").exists());
    let none = run(&["export", &rec]);
    assert_eq!(none.status.code(), Some(2));
}
