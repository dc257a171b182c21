//! Friction campaigns end to end: simulator recordings (`frictiond demo --fast`) → operating
//! points → `frictiond map` (table rows and bins, pictures) → `frictiond breakdown` →
//! `frictiond report`; and the breakdown on synthetic points with known components.
//!
//! Stage recordings: the "stage 0" runs are the simulator's strip-down stage without pistons
//! and conrods (`sim.stage = "no_pistons"`: no compression, no piston-group friction) with
//! `points.stage = "stage0"`. `FRICTIOND_CAMPAIGN_RECORDINGS=DIR` with `DIR/full/*.mcap` and
//! `DIR/stage0/*.mcap` points the test at other stage recordings; the checks stay.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use frictiond::campaign::breakdown::{self, BearingRow};
use frictiond::campaign::map::{self, MapRow, MapSpec};
use frictiond::result::{MeanCi, OperatingPoint, PointTrigger};

mod common;

use common::{bin, example};

fn run(args: &[&str]) -> String {
    let out = Command::new(bin()).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "frictiond {args:?}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// One simulated run of 8 s into `dir`; returns its files.
fn record(dir: &Path, sets: &[String]) -> Vec<PathBuf> {
    let mut args: Vec<String> = [
        "demo",
        "--fast",
        "--duration-s",
        "8",
        "--record-dir",
        dir.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for s in sets {
        args.push("--set".into());
        args.push(s.clone());
    }
    args.extend(["--set".into(), "points.cycles=30".into()]);
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    run(&a);
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: no recording", dir.display());
    files
}

fn op_sets(speed: f64, intake: f64, oil: f64, stage: &str) -> Vec<String> {
    vec![
        format!("sim.speed_rpm={speed}"),
        format!("sim.intake_pressure_bar={intake}"),
        format!("sim.oil_temperature_c={oil}"),
        format!("sim.coolant_temperature_c={oil}"),
        format!("points.stage=\"{stage}\""),
    ]
}

/// The settings of a stage-0 run: the simulator without pistons and conrods.
fn stage_sets(speed: f64, oil: f64) -> Vec<String> {
    let mut s = op_sets(speed, 1.0, oil, "stage0");
    s.push("sim.stage=\"no_pistons\"".into());
    s
}

fn recordings_of(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .flat_map(|e| {
            let p = e.unwrap().path();
            if p.is_dir() {
                recordings_of(&p)
            } else {
                vec![p]
            }
        })
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    v.sort();
    v
}

fn check_svg(path: &Path) {
    let text = std::fs::read_to_string(path).unwrap();
    let doc = roxmltree::Document::parse(&text)
        .unwrap_or_else(|e| panic!("{}: not XML: {e}", path.display()));
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    assert!(
        doc.descendants().count() > 50,
        "{}: nearly empty",
        path.display()
    );
    assert!(text.contains("<text"), "{}: no text", path.display());
}

fn check_png(path: &Path, size: (u32, u32)) {
    let file = std::fs::File::open(path).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{}: not PNG: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), size, "{}", path.display());
    let px = &buf[..info.buffer_size()];
    // Ink: pixels that are not white.
    let ink = px.chunks(3).filter(|p| p.iter().any(|c| *c < 200)).count();
    let total = (info.width * info.height) as usize;
    assert!(
        ink * 100 > total,
        "{}: only {ink} of {total} pixels drawn",
        path.display()
    );
}

fn check_picture(dir: &Path, name: &str, size: (u32, u32)) {
    check_svg(&dir.join(format!("{name}.svg")));
    check_png(&dir.join(format!("{name}.png")), size);
}

fn write_bearings(path: &Path, rows: &[BearingRow], with_pmax: bool) {
    let mut s = String::from("# simulated bearing friction\n");
    s.push_str(if with_pmax {
        "speed_rpm,pmax_bar,oil_temperature_c,fmep_bearing_bar,fmep_bearing_u_bar\n"
    } else {
        "speed_rpm,oil_temperature_c,fmep_bearing_bar,fmep_bearing_u_bar\n"
    });
    for r in rows {
        if with_pmax {
            s.push_str(&format!(
                "{},{},{},{},{}\n",
                r.speed_rpm,
                r.pmax_bar.unwrap(),
                r.oil_temperature_c,
                r.fmep_bearing_bar,
                r.fmep_bearing_u_bar
            ));
        } else {
            s.push_str(&format!(
                "{},{},{},{}\n",
                r.speed_rpm, r.oil_temperature_c, r.fmep_bearing_bar, r.fmep_bearing_u_bar
            ));
        }
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn map_breakdown_and_report_from_simulated_recordings() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let (full, stage0) = match std::env::var_os("FRICTIOND_CAMPAIGN_RECORDINGS") {
        Some(dir) => {
            let dir = PathBuf::from(dir);
            (
                recordings_of(&dir.join("full")),
                recordings_of(&dir.join("stage0")),
            )
        }
        None => {
            let mut full = Vec::new();
            let mut k = 0;
            for (speed, intake, oil) in [
                (1500.0, 1.5, 90.0),
                (1500.0, 2.3, 90.0),
                (2500.0, 1.5, 90.0),
                (2500.0, 2.3, 90.0),
                (1500.0, 2.3, 110.0),
            ] {
                k += 1;
                full.extend(record(
                    &root.join(format!("full-{k}")),
                    &op_sets(speed, intake, oil, "full"),
                ));
            }
            let mut stage0 = Vec::new();
            for speed in [1500.0, 2500.0] {
                k += 1;
                stage0.extend(record(
                    &root.join(format!("stage0-{k}")),
                    &stage_sets(speed, 90.0),
                ));
            }
            (full, stage0)
        }
    };

    // Points, as the live daemon would find them: one per steady run, each with its stage.
    let points = frictiond::campaign::points_from_recordings(&full).unwrap();
    assert_eq!(points.len(), full.len(), "{points:#?}");
    assert!(points.iter().all(|p| p.stage.as_deref() == Some("full")));
    assert!(points
        .iter()
        .all(|p| p.cycles == 30 && p.fmep_uncertainty_bar.unwrap() > 0.0));

    // The map through the command line.
    let map_full = root.join("map-full");
    let map_stage0 = root.join("map-stage0");
    let mut args = vec!["map".to_string()];
    args.extend(full.iter().map(|p| p.display().to_string()));
    args.extend(["--out".into(), map_full.display().to_string()]);
    run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let mut args = vec!["map".to_string()];
    args.extend(stage0.iter().map(|p| p.display().to_string()));
    args.extend(["--out".into(), map_stage0.display().to_string()]);
    run(&args.iter().map(String::as_str).collect::<Vec<_>>());

    let rows = map::read_csv(&map_full.join("map.csv")).unwrap();
    let bins: Vec<(String, f64, f64, f64)> = rows
        .iter()
        .map(|r| (r.stage.clone(), r.temperature_c, r.load_bar, r.speed_rpm))
        .collect();
    if std::env::var_os("FRICTIOND_CAMPAIGN_RECORDINGS").is_none() {
        // pmax levels: the observed groups (about 64 and 99 bar at 1.5 and 2.3 bar intake).
        let loads = map::levels(&rows, |r| r.load_bar);
        assert_eq!(loads.len(), 2, "{bins:?}");
        assert!(
            loads[0] > 50.0 && loads[0] < 80.0 && loads[1] > 90.0,
            "{loads:?}"
        );
        assert_eq!(rows.len(), 5, "{bins:?}");
        assert_eq!(map::levels(&rows, |r| r.speed_rpm), vec![1500.0, 2500.0]);
        assert_eq!(map::levels(&rows, |r| r.temperature_c), vec![90.0, 110.0]);
        let at = |t: f64, l: f64, s: f64| {
            rows.iter()
                .find(|r| r.temperature_c == t && map::same(r.load_bar, l) && r.speed_rpm == s)
                .unwrap_or_else(|| panic!("no bin {t} C {l} bar {s} rpm in {bins:?}"))
        };
        // The simulator's friction grows with speed and pmax and falls with oil temperature.
        assert!(at(90.0, loads[0], 2500.0).fmep_bar > at(90.0, loads[0], 1500.0).fmep_bar);
        assert!(at(90.0, loads[1], 1500.0).fmep_bar > at(90.0, loads[0], 1500.0).fmep_bar);
        assert!(at(110.0, loads[1], 1500.0).fmep_bar < at(90.0, loads[1], 1500.0).fmep_bar);
        for r in &rows {
            assert_eq!((r.points, r.cycles), (1, 30));
            assert!((r.speed_mean_rpm - r.speed_rpm).abs() < 25.0, "{r:?}");
            assert!(
                (r.oil_temperature_mean_c - r.temperature_c).abs() < 2.5,
                "{r:?}"
            );
            assert!(
                r.fmep_u_bar >= r.fmep_ci95_bar && r.fmep_ci95_bar > 0.0,
                "{r:?}"
            );
        }
        check_picture(&map_full, "heatmap-full-90C", (900, 640));
        check_picture(&map_full, "heatmap-full-110C", (900, 640));
        check_picture(&map_full, "fmep-speed-full", (960, 640));
        check_picture(&map_stage0, "heatmap-stage0-90C", (900, 640));
    }

    // Bearing tables at the map's bins: the full engine's with pmax, stage 0's without.
    let stage0_rows = map::read_csv(&map_stage0.join("map.csv")).unwrap();
    let bf: Vec<BearingRow> = rows
        .iter()
        .map(|r| BearingRow {
            speed_rpm: r.speed_rpm,
            pmax_bar: Some(r.load_bar),
            oil_temperature_c: r.temperature_c,
            fmep_bearing_bar: 0.3 + 0.1 * r.speed_rpm / 1000.0,
            fmep_bearing_u_bar: 0.02,
        })
        .collect();
    let b0: Vec<BearingRow> = stage0_rows
        .iter()
        .map(|r| BearingRow {
            speed_rpm: r.speed_rpm,
            pmax_bar: None,
            oil_temperature_c: r.temperature_c,
            fmep_bearing_bar: 0.2 + 0.1 * r.speed_rpm / 1000.0,
            fmep_bearing_u_bar: 0.015,
        })
        .collect();
    write_bearings(&root.join("bf.csv"), &bf, true);
    write_bearings(&root.join("b0.csv"), &b0, false);
    let out_b = root.join("breakdown");
    let full_csv = map_full.join("map.csv").display().to_string();
    let stage0_csv = map_stage0.join("map.csv").display().to_string();
    let bf_csv = root.join("bf.csv").display().to_string();
    let b0_csv = root.join("b0.csv").display().to_string();
    run(&[
        "breakdown",
        "--full",
        &full_csv,
        "--stage0",
        &stage0_csv,
        "--bearings-full",
        &bf_csv,
        "--bearings-stage0",
        &b0_csv,
        "--out",
        out_b.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(out_b.join("breakdown.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let head: Vec<&str> = lines[0].split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    // Stage 0 was run at 90 C only: the 110 C point has no partner and is not split.
    let expected = rows.iter().filter(|r| r.temperature_c == 90.0).count();
    assert_eq!(lines.len() - 1, expected, "{text}");
    for line in &lines[1..] {
        let v: Vec<f64> = line.split(',').map(|c| c.parse().unwrap()).collect();
        let g = |n: &str| v[col(n)];
        let vt = g("fmep_stage0_bar") - g("fmep_bearing_stage0_bar");
        assert!((g("fmep_valve_train_bar") - vt).abs() < 1e-12);
        let pg = g("fmep_full_bar") - vt - g("fmep_bearing_full_bar");
        assert!((g("fmep_piston_group_bar") - pg).abs() < 1e-12);
        let u_pg = [
            "fmep_full_u_bar",
            "fmep_stage0_u_bar",
            "fmep_bearing_full_u_bar",
            "fmep_bearing_stage0_u_bar",
        ]
        .iter()
        .map(|n| g(n).powi(2))
        .sum::<f64>()
        .sqrt();
        assert!((g("fmep_piston_group_u_bar") - u_pg).abs() < 1e-12);
        // Stage 0 has one load level: it is matched at its own pmax, not the full engine's.
        assert!(g("stage0_pmax_bar") < 60.0, "{line}");
    }
    let pics: Vec<String> = std::fs::read_dir(&out_b)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".png"))
        .collect();
    assert!(!pics.is_empty());
    for p in &pics {
        let stem = p.trim_end_matches(".png");
        check_picture(&out_b, stem, (960, 640));
    }

    // The report, with the breakdown.
    let html_path = root.join("report.html");
    let mut args = vec!["report".to_string()];
    args.extend(full.iter().map(|p| p.display().to_string()));
    args.extend(
        [
            "--out",
            html_path.to_str().unwrap(),
            "--full",
            &full_csv,
            "--stage0",
            &stage0_csv,
            "--bearings-full",
            &bf_csv,
            "--bearings-stage0",
            &b0_csv,
        ]
        .map(String::from),
    );
    run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let html = std::fs::read_to_string(&html_path).unwrap();
    check_report(&html, full.len());
}

fn check_report(html: &str, runs: usize) {
    for id in ["setup", "points", "trend", "traces", "map", "breakdown"] {
        assert!(
            html.contains(&format!("<section id=\"{id}\">")),
            "no section {id}"
        );
    }
    for needle in [
        "software_version",
        "Engine geometry",
        "bore_mm",
        "TDC calibration",
        "p_cyl1",
        "oil_supply",
        "cylinder 4",
        "FMEP_piston_group",
        "fig-heatmap-full-90C",
        "fig-fmep-speed-full",
        "fig-breakdown-bars-",
        "fig-trend-run1",
        "-p-v",
        "-p-theta",
    ] {
        assert!(html.contains(needle), "the report lacks {needle:?}");
    }
    // Pictures inline; nothing fetched from anywhere.
    let svgs = html.matches("<svg").count();
    assert!(svgs >= runs * 3 + 3, "{svgs} pictures");
    let without_ns = html.replace("http://www.w3.org/2000/svg", "");
    for bad in [
        "http://",
        "https://",
        "<script",
        "<link",
        "<img src=\"http",
        "url(",
        "@import",
    ] {
        assert!(!without_ns.contains(bad), "the report contains {bad:?}");
    }
    // Each inline SVG is well-formed XML.
    let mut rest = html;
    while let Some(i) = rest.find("<svg") {
        let end = rest[i..].find("</svg>").unwrap() + i + 6;
        roxmltree::Document::parse(&rest[i..end]).unwrap();
        rest = &rest[end..];
    }
}

fn mean(m: f64, ci: f64) -> Option<MeanCi> {
    Some(MeanCi {
        mean: m,
        std: ci,
        ci95: ci,
        n: 100,
    })
}

fn point(
    stage: &str,
    n: u32,
    speed: f64,
    pmax: f64,
    oil: f64,
    fmep: f64,
    u: f64,
) -> OperatingPoint {
    OperatingPoint {
        point: n,
        trigger: PointTrigger::Steady,
        label: None,
        stage: Some(stage.into()),
        first_cycle: 100 * n as u64,
        last_cycle: 100 * n as u64 + 99,
        t_start_ns: 0,
        t_end_ns: 0,
        cycles: 100,
        invalid_cycles: 0,
        speed_rpm: mean(speed, 1.0),
        fmep_bar: mean(fmep, u / 3.0),
        fmep_uncertainty_bar: Some(u),
        friction_torque_nm: mean(fmep * 15.9, 0.1),
        friction_power_kw: None,
        imep_net_bar: None,
        bmep_bar: None,
        torque_nm: None,
        pmax_bar: mean(pmax, 0.2),
        intake_pressure_bar: None,
        oil_pressure_bar: None,
        cam_torque_mean_nm: None,
        cam_torque_event_mean_nm: None,
        cam_drive_fmep_bar: None,
        temperatures_c: BTreeMap::from([(
            "oil_supply".to_string(),
            MeanCi {
                mean: oil,
                std: 0.1,
                ci95: 0.02,
                n: 100,
            },
        )]),
    }
}

/// Known components: bearings (full, stage 0), valve train, piston group (bar) at a point.
fn truth(speed: f64, pmax: f64, oil: f64) -> (f64, f64, f64, f64) {
    let k = speed / 1000.0;
    let visc = (-0.01 * (oil - 90.0)).exp();
    let bearing_full = (0.15 + 0.06 * k + 0.001 * pmax) * visc;
    let bearing_stage0 = (0.12 + 0.06 * k) * visc;
    let valve_train = (0.35 - 0.04 * k) * visc;
    let piston_group = (0.30 + 0.12 * k + 0.002 * pmax) * visc;
    (bearing_full, bearing_stage0, valve_train, piston_group)
}

#[test]
fn breakdown_recovers_known_components_within_the_stated_uncertainty() {
    let mut full = Vec::new();
    let mut stage0 = Vec::new();
    let mut bf = Vec::new();
    let mut b0 = Vec::new();
    let (u_full, u_0, u_bf, u_b0) = (0.03, 0.02, 0.025, 0.02);
    let mut n = 0;
    // A small deterministic measurement error, well inside the uncertainties.
    let err = |n: u32| 0.004 * (((n * 7919) % 11) as f64 - 5.0) / 5.0;
    for oil in [70.0, 90.0, 110.0] {
        for speed in [1000.0, 2000.0, 3000.0] {
            // Stage 0: no pistons, so pmax is about atmospheric (one load level).
            let (_, b_0, vt, _) = truth(speed, 1.0, oil);
            stage0.push(point(
                "stage0",
                n,
                speed + 3.0,
                1.2,
                oil + 0.4,
                vt + b_0 + err(n),
                u_0,
            ));
            b0.push(BearingRow {
                speed_rpm: speed,
                pmax_bar: None,
                oil_temperature_c: oil,
                fmep_bearing_bar: b_0,
                fmep_bearing_u_bar: u_b0,
            });
            n += 1;
            for pmax in [60.0, 100.0] {
                let (b_f, _, vt, pg) = truth(speed, pmax, oil);
                full.push(point(
                    "full",
                    n,
                    speed - 4.0,
                    pmax + 0.7,
                    oil - 0.3,
                    b_f + vt + pg + err(n),
                    u_full,
                ));
                bf.push(BearingRow {
                    speed_rpm: speed,
                    pmax_bar: Some(pmax),
                    oil_temperature_c: oil,
                    fmep_bearing_bar: b_f,
                    fmep_bearing_u_bar: u_bf,
                });
                n += 1;
            }
        }
    }
    let spec = MapSpec::default();
    let full_map = map::build_map(&full, &spec);
    let stage0_map = map::build_map(&stage0, &spec);
    assert!(full_map.skipped.is_empty() && stage0_map.skipped.is_empty());
    assert_eq!(full_map.rows.len(), 18);
    assert_eq!(stage0_map.rows.len(), 9);
    // The map's table reads back as written (NaN cells for what no point had).
    let back: Vec<MapRow> =
        map::from_csv(&map::to_csv(&full_map.rows), Path::new("m.csv")).unwrap();
    assert_eq!(map::to_csv(&back), map::to_csv(&full_map.rows));
    assert_eq!(back[0].fmep_bar, full_map.rows[0].fmep_bar);
    assert!(back[0].bmep_bar.is_nan());

    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    std::fs::write(d.join("full.csv"), map::to_csv(&full_map.rows)).unwrap();
    std::fs::write(d.join("stage0.csv"), map::to_csv(&stage0_map.rows)).unwrap();
    write_bearings(&d.join("bf.csv"), &bf, true);
    write_bearings(&d.join("b0.csv"), &b0, false);
    let p = |n: &str| d.join(n).display().to_string();
    run(&[
        "breakdown",
        "--full",
        &p("full.csv"),
        "--stage0",
        &p("stage0.csv"),
        "--bearings-full",
        &p("bf.csv"),
        "--bearings-stage0",
        &p("b0.csv"),
        "--out",
        &p("out"),
    ]);
    // The library's rows (the same computation the command wrote).
    let b = breakdown::breakdown(
        &full_map.rows,
        &stage0_map.rows,
        &[],
        &bf,
        &b0,
        &breakdown::MatchSpec::default(),
    );
    assert!(b.unmatched.is_empty(), "{:?}", b.unmatched);
    assert_eq!(b.rows.len(), 18);
    let csv = std::fs::read_to_string(d.join("out/breakdown.csv")).unwrap();
    assert_eq!(csv, breakdown::to_csv(&b));
    let expected_u_pg = (u_full * u_full + u_0 * u_0 + u_bf * u_bf + u_b0 * u_b0).sqrt();
    for r in &b.rows {
        // The bin's load level is the points' rounded mean (61, 101 bar); the truth was made
        // at the bearing table's 60 and 100 bar.
        let pmax = if r.pmax_bar < 80.0 { 60.0 } else { 100.0 };
        assert!((r.pmax_bar - pmax - 1.0).abs() < 1e-9, "{r:?}");
        let (b_f, b_0, vt, pg) = truth(r.speed_rpm, pmax, r.oil_temperature_c);
        assert!((r.bearing_full.value - b_f).abs() < 1e-12);
        assert!((r.bearing_stage0.value - b_0).abs() < 1e-12);
        assert!(
            (r.valve_train.value - vt).abs() <= r.valve_train.u,
            "valve train {r:?} vs {vt}"
        );
        assert!(
            (r.piston_group.value - pg).abs() <= r.piston_group.u,
            "piston group {r:?} vs {pg}"
        );
        // The recovered values are much closer than the uncertainty: only err() is in them.
        assert!((r.valve_train.value - vt).abs() < 0.005);
        assert!((r.piston_group.value - pg).abs() < 0.01);
        assert!((r.valve_train.u - (u_0 * u_0 + u_b0 * u_b0).sqrt()).abs() < 1e-12);
        assert!((r.piston_group.u - expected_u_pg).abs() < 1e-12);
    }
    for t in ["70", "90", "110"] {
        for l in ["61", "101"] {
            check_picture(
                &d.join("out"),
                &format!("breakdown-bars-{t}C-{l}bar"),
                (960, 640),
            );
            check_picture(
                &d.join("out"),
                &format!("breakdown-lines-{t}C-{l}bar"),
                (960, 640),
            );
        }
    }
}

#[test]
fn a_bad_bearing_table_names_its_file_line_and_column() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    std::fs::write(d.join("m.csv"), map::to_csv(&[])).unwrap();
    std::fs::write(
        d.join("b.csv"),
        "speed_rpm,oil_temperature_c,fmep_bearing_bar,fmep_bearing_u_bar\n1000,90,x,0.1\n",
    )
    .unwrap();
    let p = |n: &str| d.join(n).display().to_string();
    let out = Command::new(bin())
        .args([
            "breakdown",
            "--full",
            &p("m.csv"),
            "--stage0",
            &p("m.csv"),
            "--bearings-full",
            &p("b.csv"),
            "--bearings-stage0",
            &p("b.csv"),
            "--out",
            &p("out"),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("b.csv:2:") && err.contains("fmep_bearing_bar"),
        "{err}"
    );
}

/// A CSV file as header → column index and rows of numbers (text cells as NaN).
fn numeric_csv(path: &Path) -> (BTreeMap<String, usize>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let head = lines
        .next()
        .unwrap_or_else(|| panic!("{}: empty", path.display()));
    let cols = head
        .split(',')
        .enumerate()
        .map(|(i, h)| (h.to_string(), i))
        .collect();
    let rows = lines
        .map(|l| {
            l.split(',')
                .map(|c| c.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    (cols, rows)
}

/// `replay/campaign.sh` as shipped: it records 3 speeds x 2 loads x 2 temperatures on the full
/// engine and on stage 0 (`no_pistons`) plus a turbocharger sweep, and runs `map`,
/// `breakdown`, `report` and `turbo` on them. The breakdown must recover the simulator's split:
/// the bearing table within its stated U of the truth, the valve train within its U of the
/// simulator's valve train at stage 0, the piston group within its U of the simulator's piston
/// group plus the gas-load part of the valve train (which stage 0, without compression, cannot
/// see: the strip-down method books it to the piston group).
#[test]
fn the_campaign_script_records_and_evaluates_a_small_campaign() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("campaign");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/replay/campaign.sh");
    let started = std::time::Instant::now();
    let campaign = Command::new("bash")
        .arg(script)
        .arg(&out)
        .env("FRICTIOND", bin())
        .output()
        .unwrap();
    assert!(
        campaign.status.success(),
        "{script}: {}\n{}\n{}",
        campaign.status,
        String::from_utf8_lossy(&campaign.stdout),
        String::from_utf8_lossy(&campaign.stderr)
    );
    eprintln!(
        "replay/campaign.sh: {:.1} s",
        started.elapsed().as_secs_f64()
    );

    // The map: every hold of the full engine is a bin of its own.
    let full = map::read_csv(&out.join("map-full/map.csv")).unwrap();
    assert_eq!(full.len(), 12, "{full:#?}");
    assert_eq!(
        map::levels(&full, |r| r.speed_rpm),
        vec![1000.0, 2000.0, 3000.0]
    );
    assert_eq!(map::levels(&full, |r| r.temperature_c), vec![70.0, 90.0]);
    assert_eq!(map::levels(&full, |r| r.load_bar).len(), 2);
    assert!(full.iter().all(|r| r.points == 1 && r.stage == "full"));
    // The Parquet copy, read by DuckDB: the same rows.
    let parquet = out.join("map-full/map.parquet");
    let duck = Command::new("python3")
        .arg("-c")
        .arg(format!(
            "import duckdb; print(duckdb.sql(\"select count(*), sum(points), round(sum(fmep_bar), 6) from '{}'\").fetchall())",
            parquet.display()
        ))
        .output()
        .unwrap();
    assert!(
        duck.status.success(),
        "duckdb: {}",
        String::from_utf8_lossy(&duck.stderr)
    );
    let fmep_sum: f64 = full.iter().map(|r| r.fmep_bar).sum();
    assert_eq!(
        String::from_utf8_lossy(&duck.stdout).trim(),
        format!("[(12, 12, {})]", (fmep_sum * 1e6).round() / 1e6),
        "{}",
        parquet.display()
    );
    let stage0 = map::read_csv(&out.join("map-no_pistons/map.csv")).unwrap();
    for s in [1000.0, 2000.0, 3000.0] {
        for t in [70.0, 90.0] {
            assert!(
                stage0
                    .iter()
                    .any(|r| r.speed_rpm == s && r.temperature_c == t),
                "stage 0 has no bin at {s} rpm, {t} C: {stage0:#?}"
            );
        }
    }
    check_picture(&out.join("map-full"), "heatmap-full-90C", (900, 640));
    check_picture(&out.join("map-full"), "fmep-speed-full", (960, 640));

    // The breakdown against the simulator's components at each hold's means.
    check_breakdown(&out, &out.join("breakdown/breakdown.csv"));

    // The bearing hand-off's round trip: the rig's inputs per point, the simulator's bearing
    // model as the simulation, its tables into the breakdown.
    let inputs = out.join("bearing-inputs");
    let mut args = vec!["bearing-inputs".to_string()];
    for r in recordings_of(&out.join("full"))
        .into_iter()
        .chain(recordings_of(&out.join("no_pistons")))
    {
        args.push(r.display().to_string());
    }
    args.extend(["--out".to_string(), inputs.display().to_string()]);
    run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let simulated = out.join("bearing-simulation");
    let sim = Command::new(example("bearing_simulation"))
        .arg(inputs.join("points.csv"))
        .arg(&simulated)
        .output()
        .unwrap();
    assert!(
        sim.status.success(),
        "bearing_simulation: {}",
        String::from_utf8_lossy(&sim.stderr)
    );
    check_bearing_inputs(&out, &inputs, &simulated);
    let split = out.join("breakdown-simulated");
    run(&[
        "breakdown",
        "--full",
        &out.join("map-full/map.csv").display().to_string(),
        "--stage0",
        &out.join("map-no_pistons/map.csv").display().to_string(),
        "--bearings-full",
        &simulated.join("bearings-full.csv").display().to_string(),
        "--bearings-stage0",
        &simulated
            .join("bearings-no_pistons.csv")
            .display()
            .to_string(),
        "--out",
        &split.display().to_string(),
    ]);
    check_breakdown(&out, &split.join("breakdown.csv"));
    check_picture(
        &out.join("breakdown"),
        "breakdown-bars-90C-64bar",
        (960, 640),
    );

    // The report of both stages, with the breakdown.
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    check_report(&html, 2);

    // The turbocharger sweep: a point per speed step and oil temperature, P_f within twice its
    // 95 % interval of the truth (as in tests/suite/campaign.rs, which checks the analysis closely),
    // and the picture.
    let (tc, table) = numeric_csv(&out.join("turbo-table.csv"));
    assert_eq!(table.len(), 12, "{table:?}");
    let truth: Vec<serde_json::Value> = std::fs::read_to_string(out.join("turbo-truth.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for row in &table {
        let (n, t, pf, ci) = (
            row[tc["speed_rpm"]],
            row[tc["oil_temperature_c"]],
            row[tc["friction_power_w"]],
            row[tc["friction_power_ci95_w"]],
        );
        let hold = truth
            .iter()
            .find(|h| {
                (h["rotor_speed_rpm"].as_f64().unwrap() - n).abs() < 500.0
                    && (h["oil_temperature_c"].as_f64().unwrap() - t).abs() < 1.0
            })
            .unwrap_or_else(|| panic!("no truth for {n} rpm, {t} C: {truth:?}"));
        let pf_truth = hold["friction_power_w"].as_f64().unwrap();
        assert!(
            (pf - pf_truth).abs() <= 2.0 * ci,
            "P_f {pf} ± {ci} W vs truth {pf_truth} W at {n} rpm, {t} C"
        );
    }
    check_picture(&out.join("turbo"), "turbo-friction-power", (960, 640));
}

/// The breakdown in `breakdown` against the simulator's components at each hold's means
/// (the holds' truth from the simulated bearing tables of the campaign in `out`).
fn check_breakdown(out: &Path, breakdown: &Path) {
    let sim = frictiond::sim::SimParams::default();
    let t_ref = sim.fmep_reference_temperature_c;
    let (piston, valve_train) = (sim.component("piston"), sim.component("valvetrain"));
    let (bc, bf) = numeric_csv(&out.join("bearings-full.csv"));
    let (_, b0) = numeric_csv(&out.join("bearings-no_pistons.csv"));
    let (c, rows) = numeric_csv(breakdown);
    assert_eq!(rows.len(), 12, "{rows:?}");
    let hold = |table: &[Vec<f64>], speed: f64, oil: f64, pmax: Option<f64>| -> Vec<f64> {
        table
            .iter()
            .filter(|h| {
                (h[bc["speed_rpm"]] - speed).abs() < 100.0
                    && (h[bc["oil_temperature_c"]] - oil).abs() < 3.0
            })
            .min_by(|a, b| {
                let d = |h: &Vec<f64>| pmax.map_or(0.0, |p| (h[bc["pmax_bar"]] - p).abs());
                d(a).total_cmp(&d(b))
            })
            .unwrap_or_else(|| panic!("no hold at {speed} rpm, {oil} C"))
            .clone()
    };
    eprintln!("speed  pmax  oil | valve train meas/truth/U | piston group meas/truth/gas part/U");
    for r in &rows {
        let g = |n: &str| r[c[n]];
        let h = hold(
            &bf,
            g("speed_rpm"),
            g("oil_temperature_c"),
            Some(g("pmax_bar")),
        );
        let h0 = hold(&b0, g("speed_rpm"), g("oil_temperature_c"), None);
        let (krpm, pmax, oil) = (
            h[bc["speed_rpm"]] / 1000.0,
            h[bc["pmax_bar"]],
            h[bc["oil_temperature_c"]],
        );
        let (krpm0, oil0) = (h0[bc["speed_rpm"]] / 1000.0, h0[bc["oil_temperature_c"]]);
        let bearing_truth = h[bc["fmep_bearing_truth_bar"]];
        assert!(
            (g("fmep_bearing_full_bar") - bearing_truth).abs() <= g("fmep_bearing_full_u_bar"),
            "bearings {r:?}"
        );
        let vt_truth = valve_train.fmep_bar(krpm0, 0.0, oil0, t_ref);
        let vt = g("fmep_valve_train_bar");
        assert!(
            (vt - vt_truth).abs() <= g("fmep_valve_train_u_bar"),
            "valve train {vt} vs truth {vt_truth} ± {}: {r:?}",
            g("fmep_valve_train_u_bar")
        );
        let pg_truth = piston.fmep_bar(krpm, pmax, oil, t_ref);
        let gas = valve_train.fmep_bar(krpm, pmax, oil, t_ref)
            - valve_train.fmep_bar(krpm, 0.0, oil, t_ref);
        let pg = g("fmep_piston_group_bar");
        eprintln!(
            "{:5.0} {:5.1} {:4.1} | {vt:.3} {vt_truth:.3} {:.3} | {pg:.3} {pg_truth:.3} {gas:.3} {:.3}",
            g("speed_rpm"),
            pmax,
            oil,
            g("fmep_valve_train_u_bar"),
            g("fmep_piston_group_u_bar")
        );
        assert!(
            (pg - (pg_truth + gas)).abs() <= g("fmep_piston_group_u_bar"),
            "piston group {pg} vs truth {pg_truth} + {gas} ± {}: {r:?}",
            g("fmep_piston_group_u_bar")
        );
    }
}

/// `bearing-inputs` of the campaign in `out` and the simulation's answer to it: the
/// equivalent temperatures as documented, the oil pressure and the curves' peaks as measured,
/// and the simulated bearing friction within 1 % of the simulator's truth at each hold.
fn check_bearing_inputs(out: &Path, inputs: &Path, simulated: &Path) {
    let (c, rows) = numeric_csv(&inputs.join("points.csv"));
    let text = std::fs::read_to_string(inputs.join("points.csv")).unwrap();
    let stages: Vec<&str> = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap())
        .collect();
    assert_eq!(rows.len(), 24, "{text}");
    let sim = frictiond::sim::SimParams::default();
    for r in &rows {
        let g = |n: &str| r[c[n]];
        let shells = (g("shell_main_bearing_1_c") + g("shell_main_bearing_2_c")) / 2.0;
        let w = g("shell_weight");
        let main = (1.0 - w) * g("oil_supply_temperature_c") + w * shells;
        assert!(
            (g("main_bearing_temperature_c") - main).abs() < 2e-3,
            "{r:?}"
        );
        assert!(
            (g("big_end_temperature_c") - main - g("big_end_offset_k")).abs() < 2e-3,
            "{r:?}"
        );
        // The shells run warmer than the supply by the simulated film heating.
        let rise = sim.bearing_shell_rise_k(g("speed_rpm"));
        assert!(
            (shells - g("oil_supply_temperature_c") - rise).abs() < 0.5,
            "{r:?}"
        );
        let oil_p = sim.oil_pressure_bar(g("speed_rpm"), g("oil_supply_temperature_c"));
        assert!((g("oil_supply_pressure_bar") - oil_p).abs() < 0.02, "{r:?}");
        assert_eq!(g("cycles"), 100.0, "{r:?}");
    }
    let points =
        frictiond::campaign::bearing_inputs::read_points(&inputs.join("points.csv")).unwrap();
    for p in &points {
        let (pc, curve) = numeric_csv(&p.pressure_file);
        assert_eq!(curve.len(), 1441, "{}", p.pressure_file.display());
        assert_eq!(curve[0][pc["crank_angle_deg"]], -360.0);
        assert_eq!(curve[1440][pc["crank_angle_deg"]], 360.0);
        let peaks: Vec<f64> = (1..=4)
            .map(|k| {
                let col = pc[&format!("p_cyl{k}_bar")];
                curve.iter().map(|row| row[col]).fold(f64::MIN, f64::max)
            })
            .collect();
        let mean = peaks.iter().sum::<f64>() / 4.0;
        assert!((mean - p.pmax_bar).abs() < 2e-3, "{p:?}: {peaks:?}");
    }
    // The answer against the truth: the simulator's own bearing tables of the same holds.
    for stage in ["full", "no_pistons"] {
        assert_eq!(stages.iter().filter(|s| **s == stage).count(), 12);
        let (tc, truth) = numeric_csv(&out.join(format!("bearings-{stage}.csv")));
        let (sc, answer) = numeric_csv(&simulated.join(format!("bearings-{stage}.csv")));
        assert_eq!(answer.len(), 12);
        for a in &answer {
            let h = truth
                .iter()
                .filter(|h| {
                    (h[tc["speed_rpm"]] - a[sc["speed_rpm"]]).abs() < 100.0
                        && (h[tc["oil_temperature_c"]] - a[sc["oil_temperature_c"]]).abs() < 3.0
                })
                .min_by(|x, y| {
                    let d = |h: &Vec<f64>| (h[tc["pmax_bar"]] - a[sc["pmax_bar"]]).abs();
                    d(x).total_cmp(&d(y))
                })
                .unwrap_or_else(|| panic!("{stage}: no hold for {a:?}"));
            let (f, t) = (a[sc["fmep_bearing_bar"]], h[tc["fmep_bearing_truth_bar"]]);
            eprintln!("bearing hand-off {stage}: {a:?}: {f:.4} bar against the truth {t:.4} bar");
            assert!(
                (f - t).abs() <= 0.01 * t,
                "{stage}: simulated {f} bar against the truth {t} bar: {a:?}"
            );
        }
    }
}
