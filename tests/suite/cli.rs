//! The `frictiond` binary end to end: exit codes, messages, and `analyze` on measured data.

use std::path::PathBuf;
use std::process::{Command, Output};

use crate::common;

use common::frictiond;

fn yanmar() -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/yanmar-l100v-fired-1800rpm-18nm.txt");
    assert!(
        p.exists(),
        "{} is missing: the tests need ../shared",
        p.display()
    );
    p.display().to_string()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn results(o: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("each line is one JSON object"))
        .collect()
}

fn mean(rs: &[serde_json::Value], key: &str) -> f64 {
    rs.iter().map(|r| r[key].as_f64().unwrap()).sum::<f64>() / rs.len() as f64
}

#[test]
fn validate_exit_codes_and_messages() {
    let ok = frictiond(&["validate", "--config", "config/demo.toml"]);
    assert!(ok.status.success(), "{}", stderr(&ok));
    let ok = frictiond(&["validate", "--config", "config/rig.toml"]);
    assert!(ok.status.success(), "{}", stderr(&ok));
    assert!(String::from_utf8_lossy(&ok.stdout).contains("3 signal(s) mapped"));
    let ok = frictiond(&["validate", "--config", "config/yanmar-l100v.toml"]);
    assert!(ok.status.success(), "{}", stderr(&ok));
    let bad = frictiond(&[
        "validate",
        "--config",
        "config/demo.toml",
        "--set",
        "engine.conrod_mm=30",
        "--set",
        "filter.pressure.order=12",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    let e = stderr(&bad);
    assert!(e.contains("config/demo.toml: 2 problem(s)"), "{e}");
    assert!(
        e.contains("engine.conrod_mm = 30: must exceed the crank radius 43 mm"),
        "{e}"
    );
    assert!(e.contains("filter.pressure.order = 12"), "{e}");
    let missing = frictiond(&["validate", "--config", "config/nope.toml"]);
    assert_eq!(missing.status.code(), Some(2));
    assert!(stderr(&missing).contains("config/nope.toml: cannot read"));
    let usage = frictiond(&["validate"]);
    assert_eq!(usage.status.code(), Some(2));
}

#[test]
fn analyze_the_measured_yanmar_trace() {
    let out = frictiond(&[
        "analyze",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        &yanmar(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rs = results(&out);
    assert_eq!(rs.len(), 60);
    // The data README: a plain trapezoid over the full 720 deg gives IMEPn 4.77 bar as
    // recorded; BMEP = 4 pi 18 / 435e-6 = 5.20 bar; so FMEP is negative (-0.43 bar), which
    // no engine has: every cycle is flagged and none is valid.
    for (i, r) in rs.iter().enumerate() {
        assert_eq!(r["cycle"], i as u64);
        assert_eq!(r["valid"], false, "{r}");
        assert_eq!(r["flags"], serde_json::json!(["negative_fmep"]), "{r}");
    }
    let imep = mean(&rs, "imep_net_bar");
    let bmep = mean(&rs, "bmep_bar");
    let fmep = mean(&rs, "fmep_bar");
    assert!((imep - 4.77).abs() < 0.01, "{imep}");
    assert!((bmep - 5.19).abs() < 0.01, "{bmep}");
    assert!((fmep + 0.43).abs() < 0.01, "{fmep}");
    assert!((mean(&rs, "speed_rpm") - 1799.9).abs() < 0.01);
    let e = stderr(&out);
    assert!(e.contains("60 cycles, 0 valid, 60 invalid"), "{e}");
    assert!(
        e.contains("  invalid cycles by flag: negative_fmep 60\n"),
        "{e}"
    );
    assert!(
        e.contains("  negative FMEP in 60 cycles (mean -0.4269 bar): friction cannot be negative"),
        "{e}"
    );
    assert!(
        e.contains("  likely cause: the TDC offset; at a TDC sensitivity of 0.5883 bar/deg, a TDC error of 0.73 deg explains it"),
        "{e}"
    );

    // With the authors' 0.4 deg loss-angle shift IMEPn is 5.00 bar.
    let out = frictiond(&[
        "analyze",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        &yanmar(),
        "--set",
        "tdc.offset_deg=0.4",
    ]);
    let rs = results(&out);
    let imep = mean(&rs, "imep_net_bar");
    assert!((imep - 5.00).abs() < 0.01, "{imep}");
    // The reported sensitivity explains the change.
    let sens = mean(&rs, "tdc_sensitivity_bar_per_deg");
    assert!(((imep - 4.765) - 0.4 * sens).abs() < 0.01, "{sens}");
}

#[test]
fn analyze_writes_a_results_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let file = dir.join("r.jsonl");
    let out = frictiond(&[
        "analyze",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        &yanmar(),
        "--results",
        file.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(out.stdout.is_empty());
    assert_eq!(std::fs::read_to_string(&file).unwrap().lines().count(), 60);
}

#[test]
fn analyze_bad_input_names_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "0.0\t1.0\n0.5\t1.1\n0.5\t1.2\n1.5\t1.0\n").unwrap();
    let out = frictiond(&[
        "analyze",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let e = stderr(&out);
    assert!(e.contains("bad.csv:3:"), "{e}");
    assert!(e.contains("does not increase"), "{e}");

    // A file that does not cover 720 deg per cycle.
    let short = dir.join("short.csv");
    let text: String = (0..100)
        .map(|i| format!("{}\t1.0\n", i as f64 * 0.2))
        .collect();
    std::fs::write(&short, text).unwrap();
    let out = frictiond(&[
        "analyze",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        short.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("720 deg"), "{}", stderr(&out));

    // Zero speed.
    let out = frictiond(&[
        "analyze",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        &yanmar(),
        "--speed-rpm",
        "0",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let e = stderr(&out);
    assert!(
        e.contains("--speed-rpm") && e.contains("greater than 0"),
        "{e}"
    );
    let out = frictiond(&[
        "analyze",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        &yanmar(),
        "--speed-rpm",
        "-5",
    ]);
    assert_eq!(out.status.code(), Some(2));
}

/// A wide file is still being read while its first cycles are evaluated: a damaged cell in a
/// late cycle's column is still the error of the whole file, and nothing is written.
#[test]
fn a_damaged_cell_late_in_a_wide_file_fails_it_whole() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let text = std::fs::read_to_string(yanmar()).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut cells: Vec<&str> = lines[1999].split('\t').collect();
    cells[49] = "1.2.3";
    lines[1999] = cells.join("\t");
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, lines.join("\n") + "\n").unwrap();
    let results = dir.join("r.jsonl");
    let recording = dir.join("r.mcap");
    let commands: [&[&str]; 2] = [
        &["analyze", "--results", results.to_str().unwrap()],
        &["import", "--out", recording.to_str().unwrap()],
    ];
    for command in commands {
        let mut args = command.to_vec();
        args.extend([
            "--config",
            "config/yanmar-l100v.toml",
            "--csv",
            bad.to_str().unwrap(),
        ]);
        let out = frictiond(&args);
        assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
        let e = stderr(&out);
        assert!(
            e.contains(r#"bad.csv:2000: column 50: "1.2.3" is not a number"#),
            "{e}"
        );
    }
    assert!(!results.exists() && !recording.exists());
}

/// The demo runs the simulated rig and the daemon in one process over the real shared-memory
/// path and a CAN path; its recording replays to the very same bytes of results.
#[test]
fn demo_over_shared_memory_and_can_replays_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let live = dir.join("live.jsonl");
    let out = frictiond(&[
        "demo",
        "--duration-s",
        "4",
        "--record-dir",
        dir.to_str().unwrap(),
        "--results",
        live.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(lines.len() >= 2, "{stdout}");
    for l in &lines {
        assert!(l.starts_with("cycle "), "{l}");
        for unit in ["rpm", "IMEPn", "BMEP", "FMEP", "N m", "bar"] {
            assert!(l.contains(unit), "{unit} missing in {l}");
        }
        assert!(l.ends_with("valid"), "{l}");
    }
    let e = stderr(&out);
    assert!(e.contains("over iceoryx2 shared memory"), "{e}");
    assert!(
        e.contains("CAN over SocketCAN vcan0") || e.contains("CAN over an in-process bus"),
        "{e}"
    );
    assert!(e.contains("frictiond demo summary:"), "{e}");
    assert!(e.contains("0 invalid"), "{e}");
    assert!(e.contains("FMEP "), "{e}");
    assert!(e.contains("0 dropped at the core's queue"), "{e}");
    assert!(e.contains("0 gaps"), "{e}");
    assert!(e.contains("0 dropped (queue full)"), "{e}");

    // The recording replays to the same results, byte for byte.
    let file = dir.join("demo-0001.mcap");
    assert!(file.exists(), "{e}");
    let replayed = dir.join("replayed.jsonl");
    let out = frictiond(&[
        "replay",
        file.to_str().unwrap(),
        "--results",
        replayed.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let live = std::fs::read(&live).unwrap();
    let replayed = std::fs::read(&replayed).unwrap();
    let cycles = live.iter().filter(|&&b| b == b'\n').count();
    // 2000 rpm is 16.7 cycles a second.
    assert!(cycles >= 60, "{cycles} cycles");
    assert!(live == replayed, "the replay differs from the live results");
}

/// A recording killed with SIGKILL loses at most the last second; `recover` gives an indexed
/// file of the rest.
#[test]
fn kill_9_loses_at_most_the_last_second_and_recover_indexes_the_rest() {
    use std::io::BufRead;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut child = Command::new(env!("CARGO_BIN_EXE_frictiond"))
        .args(["demo", "--record-dir", dir.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Read live lines for about four seconds, then kill right after one arrives.
    let stdout = child.stdout.take().unwrap();
    let mut last_cycle = 0u64;
    for line in std::io::BufReader::new(stdout).lines().take(5) {
        let line = line.unwrap();
        last_cycle = line.split_whitespace().nth(1).unwrap().parse().unwrap();
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let file = dir.join("demo-0001.mcap");
    let out = frictiond(&["replay", file.to_str().unwrap(), "--results", "-"]);
    // The truncated file replays every complete chunk, then stops with exit 1 and the offset.
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let e = stderr(&out);
    assert!(e.contains("truncated") && e.contains("byte"), "{e}");
    let rs = results(&out);
    // 2000 rpm is 16.7 cycles a second; the core emits a cycle about 2 cycles after its end.
    let lost = last_cycle as i64 + 1 - rs.len() as i64;
    assert!(
        lost <= 17 + 2,
        "lost {lost} cycles (last live cycle {last_cycle}, replayed {})",
        rs.len()
    );

    let fixed = dir.join("fixed.mcap");
    let out = frictiond(&[
        "recover",
        file.to_str().unwrap(),
        "--out",
        fixed.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    // The summary is for a person: the messages by topic and where the input was cut.
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("/raw/samples") && text.contains("the input is cut at byte"),
        "{text}"
    );
    assert!(!text.contains('{'), "a debug struct: {text}");
    let out = frictiond(&["replay", fixed.to_str().unwrap(), "--results", "-"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(results(&out).len(), rs.len());
    let summary = mcap_summary_has_index(&fixed);
    assert!(summary, "the recovered file has no chunk index");
}

/// Whether an MCAP file ends with a summary section that indexes its chunks.
fn mcap_summary_has_index(path: &std::path::Path) -> bool {
    let data = std::fs::read(path).unwrap();
    matches!(
        mcap::Summary::read(&data),
        Ok(Some(s)) if !s.chunk_indexes.is_empty()
    )
}

#[test]
fn calibrate_tdc_finds_the_simulated_encoder_offset() {
    // The demo rig's encoder is 0.93 deg off; its loss angle at 2000 rpm is 0.512 deg.
    let out = frictiond(&[
        "calibrate-tdc",
        "--config",
        "config/demo.toml",
        "--method",
        "loss-angle",
        "--set",
        "tdc.loss_angle_deg=0.512",
        "--set",
        "tdc.offset_deg=0",
        "--cycles",
        "60",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.starts_with("offset_deg = ["))
        .unwrap_or_else(|| panic!("no config line in {text}"));
    let values: Vec<f64> = line
        .trim_start_matches("offset_deg = [")
        .trim_end_matches(']')
        .split(", ")
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(values.len(), 4);
    for v in values {
        assert!((v - 0.93).abs() < 0.02, "{v}");
    }
}

#[test]
fn analyze_long_layout_equals_wide() {
    // The Yanmar file rewritten in the long layout: cycle, angle_deg, p_cyl1, torque.
    let text = std::fs::read_to_string(yanmar()).unwrap();
    let rows: Vec<Vec<&str>> = text
        .lines()
        .map(|l| l.split('\t').filter(|c| !c.is_empty()).collect())
        .collect();
    let mut long = String::from("cycle,angle_deg,p_cyl1,torque\n");
    for c in 1..rows[0].len() {
        for r in &rows {
            long.push_str(&format!("{},{},{},18.0\n", c, r[0], r[c]));
        }
    }
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let path = dir.join("long.csv");
    std::fs::write(&path, long).unwrap();
    let wide = frictiond(&[
        "analyze",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        &yanmar(),
    ]);
    let out = frictiond(&[
        "analyze",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        path.to_str().unwrap(),
        "--layout",
        "long",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let (a, b) = (results(&wide), results(&out));
    assert_eq!(a.len(), 60);
    assert_eq!(b.len(), 60);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x["imep_net_bar"], y["imep_net_bar"]);
        assert_eq!(x["fmep_bar"], y["fmep_bar"]);
    }
}

#[test]
fn analyze_equals_import_plus_replay() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mcap = dir.join("yanmar.mcap");
    let cfg = "config/yanmar-l100v.toml";
    let analyzed = frictiond(&["analyze", "--config", cfg, "--csv", &yanmar()]);
    assert!(analyzed.status.success(), "{}", stderr(&analyzed));
    let imported = frictiond(&[
        "import",
        "--config",
        cfg,
        "--csv",
        &yanmar(),
        "--out",
        mcap.to_str().unwrap(),
    ]);
    assert!(imported.status.success(), "{}", stderr(&imported));
    let replayed = frictiond(&["replay", mcap.to_str().unwrap(), "--results", "-"]);
    assert!(replayed.status.success(), "{}", stderr(&replayed));
    assert_eq!(results(&replayed).len(), 60);
    assert!(
        analyzed.stdout == replayed.stdout,
        "analyze and import + replay differ"
    );

    // A candump log becomes a recording of CAN frames.
    let log = dir.join("bus.log");
    std::fs::write(
        &log,
        "(1700000000.000100) vcan0 123#0102\n(1700000000.000200) vcan0 1ABCDEF0#\n(1700000000.000300) vcan0 321##1AABB\n",
    )
    .unwrap();
    let can = dir.join("bus.mcap");
    let out = frictiond(&[
        "import",
        "--config",
        "config/demo.toml",
        "--candump",
        log.to_str().unwrap(),
        "--out",
        can.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = frictiond(&["replay", can.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("3 records"), "{}", stderr(&out));
    // A bad candump line is an error naming file and line.
    std::fs::write(&log, "(1.0) vcan0 123#01\n(2.0) vcan0 XYZ#01\n").unwrap();
    let out = frictiond(&[
        "import",
        "--config",
        "config/demo.toml",
        "--candump",
        log.to_str().unwrap(),
        "--out",
        can.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("bus.log:2:"), "{}", stderr(&out));
}

/// Every numeric option and `--set` take a negative value: a motored rig's flange torque is
/// negative. Options whose value must be positive say so instead of calling the value an
/// unknown argument.
#[test]
fn numeric_options_take_negative_values() {
    let dir = tempfile::tempdir().unwrap();
    let clap_refused = |o: &Output| stderr(o).contains("unexpected argument");

    // analyze: the torque as given, the TDC offset by --set.
    let out = frictiond(&[
        "analyze",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        &yanmar(),
        "--torque-nm",
        "-6.8",
        "--set",
        "tdc.offset_deg=-0.3",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rs = results(&out);
    assert_eq!(rs.len(), 60);
    // The torque is a sampled channel: f32 precision.
    assert!((mean(&rs, "torque_nm") + 6.8).abs() < 1e-5);
    assert!(mean(&rs, "bmep_bar") < 0.0);
    assert_eq!(rs[0]["cylinders"][0]["tdc_offset_deg"], -0.3);

    // import: the same options.
    let mcap = dir.path().join("imported.mcap");
    let out = frictiond(&[
        "import",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        &yanmar(),
        "--torque-nm",
        "-6.8",
        "--set",
        "tdc.offset_deg=-0.3",
        "--out",
        mcap.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));

    // replay and export: --set with a negative value.
    let out = frictiond(&[
        "replay",
        mcap.to_str().unwrap(),
        "--set",
        "tdc.offset_deg=-0.2",
        "--results",
        "-",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(results(&out)[0]["cylinders"][0]["tdc_offset_deg"], -0.2);
    let csv = dir.path().join("cycles.csv");
    let out = frictiond(&[
        "export",
        mcap.to_str().unwrap(),
        "--set",
        "tdc.offset_deg=-0.2",
        "--cycles",
        csv.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));

    // validate, calibrate-tdc and demo with negative --set values and options.
    let out = frictiond(&[
        "validate",
        "--config",
        "config/demo.toml",
        "--set",
        "tdc.offset_deg=-0.3",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = frictiond(&[
        "calibrate-tdc",
        "--config",
        "config/demo.toml",
        "--cycles",
        "20",
        "--torque-nm",
        "-6.8",
        "--set",
        "tdc.offset_deg=-0.3",
    ]);
    assert!(!clap_refused(&out), "{}", stderr(&out));
    let out = frictiond(&[
        "demo",
        "--fast",
        "--no-record",
        "--duration-s",
        "0.5",
        "--set",
        "tdc.offset_deg=-0.3",
        "--results",
        "-",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(!results(&out).is_empty());

    // map and report: temperatures below zero are levels like any other.
    let out = frictiond(&[
        "map",
        mcap.to_str().unwrap(),
        "--temperature-levels",
        "-20,0,20",
        "--out",
        dir.path().join("map").to_str().unwrap(),
    ]);
    assert!(!clap_refused(&out), "{}", stderr(&out));

    // Durations, rates, speeds and steps must be positive: a clear message, exit 2.
    for args in [
        &["demo", "--duration-s", "-1"][..],
        &["sim", "--config", "config/demo.toml", "--duration-s", "-1"],
        &["replay", "x.mcap", "--rate", "-2"],
        &[
            "analyze",
            "--config",
            "config/yanmar-l100v.toml",
            "--csv",
            "x.csv",
            "--speed-rpm",
            "-1800",
        ],
        &[
            "map",
            "x.mcap",
            "--out",
            "m",
            "--speed-levels",
            "1000,-2000",
        ],
        &[
            "report",
            "x.mcap",
            "--out",
            "r.html",
            "--temperature-step-c",
            "-5",
        ],
    ] {
        let out = frictiond(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        let e = stderr(&out);
        assert!(
            e.contains("must be a finite number greater than 0"),
            "{args:?}: {e}"
        );
    }
}
