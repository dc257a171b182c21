//! Recordings of raw format 1 (made before the raw topics became protobuf: `x-frictiond-le`
//! blocks, JSON CAN frames and scalars) keep replaying exactly: the committed file
//! `tests/raw_format/v1-demo.mcap` (its README says how it was made) is replayed and compared
//! byte for byte with the results the code of its time replayed from it, read by the Python
//! reader, and recovered as a file of raw format 1.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use frictiond::record::Record;
use frictiond::recording::codec;
use frictiond::recording::{recover, Item, Reader};

use crate::common::bin;
use crate::recording::{python_expectations, read_with_python};

const FIXTURE: &str = "v1-demo.mcap";
const REPLAYED: &str = "v1-demo.replay.jsonl";

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/raw_format")
        .join(name)
}

fn read(path: &Path) -> Vec<Item> {
    let (items, errors) = Reader::read_all([path]);
    assert!(errors.is_empty(), "{}: {errors:?}", path.display());
    items
}

/// What the independent Python reader must find in a file whose items are `items`, read in
/// raw format `format`.
fn expectations_of(format: &str, items: &[Item]) -> serde_json::Value {
    let raw = items.iter().filter_map(|i| match i {
        Item::Raw { seq, record } => Some((*seq, record)),
        _ => None,
    });
    let last_fmep = items.iter().rev().find_map(|i| match i {
        Item::Result(r) => Some(r.fmep_bar),
        _ => None,
    });
    python_expectations(
        format,
        raw,
        serde_json::to_value(counts(items)).unwrap(),
        last_fmep.expect("a result"),
    )
}

/// Messages per topic of read items, as a recording summary counts them.
fn counts(items: &[Item]) -> BTreeMap<String, u64> {
    let mut counts = BTreeMap::new();
    for i in items {
        let topic = match i {
            Item::Raw { record, .. } => codec::topic_of(record),
            Item::Result(_) => codec::TOPIC_CYCLE,
            Item::Trace(_) => codec::TOPIC_TRACE,
            Item::Point(_) => codec::TOPIC_POINT,
            _ => continue,
        };
        *counts.entry(topic.to_string()).or_insert(0) += 1;
    }
    counts
}

#[test]
fn a_raw_format_1_recording_replays_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join(REPLAYED);
    let run = std::process::Command::new(bin())
        .arg("replay")
        .arg(fixture(FIXTURE))
        .arg("--results")
        .arg(&out)
        .output()
        .expect("the frictiond binary runs");
    assert!(
        run.status.success(),
        "frictiond replay {FIXTURE}: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let actual = std::fs::read(&out).unwrap();
    let expected_path = fixture(REPLAYED);
    // A change of the core that is meant to alter results rewrites the file, as the golden
    // files are rewritten (tests/suite/golden.rs).
    if std::env::var("FRICTIOND_BLESS").is_ok_and(|b| b.split(',').any(|n| n.trim() == REPLAYED)) {
        assert!(std::env::var_os("CI").is_none(), "no blessing in CI");
        std::fs::write(&expected_path, &actual).unwrap();
        return;
    }
    let expected = std::fs::read(&expected_path).unwrap();
    if actual != expected {
        let (a, e) = (
            String::from_utf8_lossy(&actual),
            String::from_utf8_lossy(&expected),
        );
        let line = a
            .lines()
            .zip(e.lines())
            .position(|(x, y)| x != y)
            .unwrap_or_else(|| a.lines().count().min(e.lines().count()));
        panic!(
            "the replay of {FIXTURE} differs from {REPLAYED} ({} bytes written, {} expected) in line {}:\n  written:  {}\n  expected: {}",
            actual.len(),
            expected.len(),
            line + 1,
            a.lines().nth(line).unwrap_or("(end)"),
            e.lines().nth(line).unwrap_or("(end)"),
        );
    }
}

#[test]
fn the_reader_decodes_every_raw_topic_of_raw_format_1() {
    let items = read(&fixture(FIXTURE));
    let c = counts(&items);
    let n = |t: &str| c.get(t).copied().unwrap_or(0);
    assert_eq!(
        [
            n("/raw/encoder"),
            n("/raw/samples"),
            n("/raw/can"),
            n("/raw/scalar")
        ],
        [71, 71, 2151, 66],
        "{c:?}"
    );
    // The file says it is of raw format 1: it has no raw_format key, and the layouts'
    // versions.
    let frictiond = items
        .iter()
        .find_map(|i| match i {
            Item::Metadata { name, entries } if name == "frictiond" => Some(entries),
            _ => None,
        })
        .expect("a frictiond metadata record");
    assert_eq!(frictiond.get(codec::RAW_FORMAT_KEY), None);
    assert_eq!(
        frictiond.get("encoder_format_version").map(String::as_str),
        Some("1")
    );
    // The sequence numbers of the raw records run on without a gap, across the topics.
    let seqs: Vec<u64> = items
        .iter()
        .filter_map(|i| match i {
            Item::Raw { seq, .. } => Some(*seq),
            _ => None,
        })
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "sequence gaps");
}

#[test]
fn an_independent_python_reader_decodes_raw_format_1() {
    let file = fixture(FIXTURE);
    let items = read(&file);
    let expected = expectations_of("1", &items);
    let dir = tempfile::tempdir().unwrap();
    println!("{}", read_with_python(dir.path(), &file, &expected));
}

#[test]
fn recover_keeps_a_raw_format_1_file_in_raw_format_1() {
    let input = fixture(FIXTURE);
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("recovered.mcap");
    let report = recover(&input, &output).unwrap();
    assert_eq!(report.skipped_other_encoding, 0, "{report}");
    assert!(report.read_errors.is_empty(), "{report}");
    // The payloads were copied as stored, under channels that say how they are encoded: the
    // recovered file reads as the original.
    let before = read(&input);
    let after = read(&output);
    let data = |items: &[Item]| -> Vec<Item> {
        items
            .iter()
            .filter(|i| !matches!(i, Item::Metadata { .. } | Item::Attachment { .. }))
            .cloned()
            .collect()
    };
    assert_eq!(data(&after).len(), data(&before).len());
    assert!(
        data(&after) == data(&before),
        "the recovered file reads differently"
    );
    assert!(after.iter().any(|i| matches!(
        i,
        Item::Raw {
            record: Record::Can(_),
            ..
        }
    )));
}

/// The `--set` that made the fixture: three of the demo's CAN signals, so that the others
/// reach the recording as `/raw/scalar` samples.
const SIGNALS: &str = r#"can.signals=[{ message = "FLANGE_TORQUE", signal = "Torque", channel = "torque" }, { message = "TEMPERATURES", signal = "OilSupply", channel = "oil_supply" }, { message = "TEMPERATURES", signal = "CoolantOut", channel = "coolant_out" }]"#;

#[test]
fn a_new_demo_recording_holds_the_fixtures_raw_records_and_python_reads_it() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let run = std::process::Command::new(bin())
        .args(["demo", "--fast", "--duration-s", "2", "--set", SIGNALS])
        .arg("--record-dir")
        .arg(&rec)
        .output()
        .expect("the frictiond binary runs");
    assert!(
        run.status.success(),
        "frictiond demo: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let file = rec.join("demo-0001.mcap");
    let items = read(&file);
    // The simulator is deterministic: the same demo in raw format 2 holds the very records
    // that the fixture holds in raw format 1, so the change of format lost nothing.
    let raw = |items: &[Item]| -> Vec<Item> {
        items
            .iter()
            .filter(|i| matches!(i, Item::Raw { .. }))
            .cloned()
            .collect()
    };
    let old = read(&fixture(FIXTURE));
    assert_eq!(raw(&items).len(), raw(&old).len());
    assert!(raw(&items) == raw(&old), "the raw records differ");
    // The file says which raw format it is.
    let frictiond = items.iter().find_map(|i| match i {
        Item::Metadata { name, entries } if name == "frictiond" => Some(entries),
        _ => None,
    });
    assert_eq!(
        frictiond.and_then(|f| f.get(codec::RAW_FORMAT_KEY)),
        Some(&codec::RAW_FORMAT.to_string())
    );
    println!(
        "{FIXTURE}: {} bytes in raw format 1, {} bytes in raw format 2",
        std::fs::metadata(fixture(FIXTURE)).unwrap().len(),
        std::fs::metadata(&file).unwrap().len()
    );

    let expected = expectations_of("2", &items);
    let out = read_with_python(dir.path(), &file, &expected);
    assert!(
        out.contains("/raw/can 2151") && out.contains("/raw/scalar 66"),
        "{out}"
    );
    println!("{out}");
}
