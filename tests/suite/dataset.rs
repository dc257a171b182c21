//! `frictiond export --dataset`: two rigs' demo recordings (different rig names, one of them a
//! strip-down stage) go into one Hive-partitioned Parquet dataset, and DuckDB answers one query
//! over both, compared with the JSON results of `frictiond replay` of each. Needs python3 with
//! the duckdb package (tests/all.sh installs it); without it the test fails and says so.

use std::path::Path;
use std::process::{Command, Output};

fn frictiond(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_frictiond"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("frictiond runs")
}

fn ok(out: Output) -> Output {
    assert!(
        out.status.success(),
        "status {:?}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A 20 s demo recording of `rig`, with an operating point, in `rec-RIG/`.
fn record(dir: &Path, rig: &str, stage: &str) {
    ok(frictiond(
        dir,
        &[
            "demo",
            "--fast",
            "--duration-s",
            "20",
            "--set",
            "http.enabled=false",
            "--set",
            &format!("rig.name=\"{rig}\""),
            "--set",
            "rig.campaign=\"oil-ageing\"",
            "--set",
            &format!("points.stage=\"{stage}\""),
            "--set",
            "steady.cycles=10",
            "--set",
            "points.cycles=20",
            "--record-dir",
            &format!("rec-{rig}"),
            "--results",
            "/dev/null",
        ],
    ));
}

#[test]
fn two_rigs_in_one_dataset_answer_one_duckdb_query() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let rigs = [("cell-a", "full"), ("cell-b", "no_pistons")];
    for (rig, stage) in rigs {
        record(d, rig, stage);
        let rec = format!("rec-{rig}/demo-0001.mcap");
        // The names are recorded apart from the config too, for any reader of the file.
        let meta = frictiond::recording::reader::Reader::open(&d.join(&rec))
            .find_map(|item| match item {
                Ok(frictiond::recording::reader::Item::Metadata { name, entries })
                    if name == "rig" =>
                {
                    Some(entries)
                }
                _ => None,
            })
            .expect("a rig metadata record");
        assert_eq!(
            (
                meta["name"].as_str(),
                meta["campaign"].as_str(),
                meta["stage"].as_str()
            ),
            (rig, "oil-ageing", stage)
        );
        let out = ok(frictiond(d, &["export", &rec, "--dataset", "fleet"]));
        let said = String::from_utf8_lossy(&out.stderr);
        assert!(
            said.contains(&format!(
                "fleet/cycles/rig={rig}/campaign=oil-ageing/stage={stage}/demo-0001.parquet"
            )),
            "{said}"
        );
        ok(frictiond(
            d,
            &[
                "replay",
                &rec,
                "--results",
                &format!("{rig}.jsonl"),
                "--points",
                &format!("{rig}-points.jsonl"),
            ],
        ));
    }

    // The dataset only grows: the same recording again is refused, and nothing changes.
    let files = |d: &Path| -> Vec<String> {
        let mut v: Vec<String> = walk(&d.join("fleet"));
        v.sort();
        v
    };
    let before = files(d);
    let again = frictiond(
        d,
        &["export", "rec-cell-a/demo-0001.mcap", "--dataset", "fleet"],
    );
    assert_eq!(again.status.code(), Some(2));
    let said = String::from_utf8_lossy(&again.stderr);
    assert!(said.contains("is in the dataset already"), "{said}");
    assert_eq!(files(d), before);
    assert_eq!(before.len(), 4, "{before:?}");

    // A recording whose config names no rig is refused with the keys to set; given by --set,
    // they put it in.
    ok(frictiond(
        d,
        &[
            "demo",
            "--fast",
            "--duration-s",
            "5",
            "--set",
            "http.enabled=false",
            "--record-dir",
            "rec-unnamed",
            "--results",
            "/dev/null",
        ],
    ));
    let unnamed = frictiond(
        d,
        &["export", "rec-unnamed/demo-0001.mcap", "--dataset", "other"],
    );
    assert_eq!(unnamed.status.code(), Some(2));
    let said = String::from_utf8_lossy(&unnamed.stderr);
    assert!(
        said.contains("names no rig and campaign") && said.contains("rig.name"),
        "{said}"
    );
    ok(frictiond(
        d,
        &[
            "export",
            "rec-unnamed/demo-0001.mcap",
            "--set",
            "rig.name=\"cell-c\"",
            "--set",
            "rig.campaign=\"x\"",
            "--dataset",
            "other",
        ],
    ));
    assert!(d
        .join("other/points/rig=cell-c/campaign=x/stage=full/demo-0001.parquet")
        .exists());
    let bad = frictiond(
        d,
        &[
            "export",
            "rec-cell-a/demo-0001.mcap",
            "--set",
            "rig.name=\"cell/3\"",
            "--dataset",
            "x",
        ],
    );
    assert_eq!(bad.status.code(), Some(2));
    let said = String::from_utf8_lossy(&bad.stderr);
    assert!(said.contains("rig.name = \"cell/3\""), "{said}");

    let script = r#"
import json, sys
import duckdb
fleet = sys.argv[1]
q = lambda t: f"read_parquet('{fleet}/{t}/**/*.parquet', hive_partitioning = true, union_by_name = true)"
rows = duckdb.sql(f"""
    SELECT c.rig, c.campaign, c.stage, count(*) AS cycles, avg(c.fmep_bar) AS fmep,
           (SELECT count(*) FROM {q('points')} p WHERE p.rig = c.rig) AS points
    FROM {q('cycles')} c GROUP BY ALL ORDER BY c.rig""").fetchall()
print(json.dumps(rows))
"#;
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(d.join("fleet"))
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3 ({e}): the test needs python3 with duckdb"));
    assert!(
        out.status.success(),
        "the DuckDB query failed (if duckdb is missing: `pip install duckdb`):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<(String, String, String, u64, f64, u64)> =
        serde_json::from_slice(&out.stdout).expect("the query's rows as JSON");
    assert_eq!(rows.len(), 2, "{rows:?}");
    for ((rig, stage), row) in rigs.iter().zip(&rows) {
        let lines = std::fs::read_to_string(d.join(format!("{rig}.jsonl"))).unwrap();
        let fmep: Vec<f64> = lines
            .lines()
            .filter_map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()["fmep_bar"].as_f64()
            })
            .collect();
        let points = std::fs::read_to_string(d.join(format!("{rig}-points.jsonl"))).unwrap();
        assert_eq!(
            (&row.0[..], &row.1[..], &row.2[..]),
            (*rig, "oil-ageing", *stage),
            "{row:?}"
        );
        assert_eq!(row.3 as usize, lines.lines().count(), "{row:?}");
        let mean = fmep.iter().sum::<f64>() / fmep.len() as f64;
        assert!((row.4 - mean).abs() < 1e-9, "{row:?} against {mean}");
        assert_eq!(row.5 as usize, points.lines().count(), "{row:?}");
        assert!(row.5 >= 1, "a point per rig: {row:?}");
    }
}

fn walk(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p.display().to_string());
        }
    }
    out
}
