//! MCAP recording end to end: the simulator's records and the core's results written with the
//! `Recorder` and read back with the `Reader`; rotation, the once-a-second flush, truncated
//! and corrupt files, recovery, and an independent Python reader.

use std::path::{Path, PathBuf};
use std::time::Instant;

use frictiond::config::Config;
use frictiond::core::Core;
use frictiond::record::{CanFrame, EncoderBlock, OperatorEvent, Record, SampleBlock, SampleClock};
use frictiond::recording::reader::RawReader;
use frictiond::recording::{
    recover, Item, Metadata, ReadError, Reader, Recorder, RecorderOptions, RecordingSummary,
};
use frictiond::result::CycleResult;

/// The demo config with short operating points, so that the operator's marks in
/// [`simulate`] give points on `/results/operating_point`.
fn demo_config() -> Config {
    Config::from_toml_str(
        include_str!("../../config/demo.toml"),
        Path::new("demo.toml"),
        &["points.cycles=4".to_string()],
    )
    .expect("the demo config is valid")
}

/// What was written: raw records with their sequence numbers, and results, in write order.
#[derive(Debug, Clone, PartialEq)]
enum Written {
    Raw(u64, Record),
    Result(Box<CycleResult>),
    Trace(Box<frictiond::result::ProcessedTrace>),
    Point(Box<frictiond::result::OperatingPoint>),
}

/// `cycles` simulated cycles through the core, in sequencer order, with a CAN frame and an
/// operator event mixed in so that every topic is used.
fn simulate(config: &Config, cycles: usize) -> Vec<Written> {
    let mut sim =
        frictiond::sim::Simulator::new(&config.core, &config.sim).expect("the simulator starts");
    let mut core = Core::new(&config.core).expect("the core starts");
    let mut records = Vec::new();
    let mut results = Vec::new();
    let mut out = Vec::new();
    let mut seq = 0u64;
    for c in 0..cycles {
        records.clear();
        sim.next_cycle(&mut records);
        let t = records
            .iter()
            .find_map(|r| match r {
                Record::Encoder(b) => b.t_ns.first().copied(),
                _ => None,
            })
            .unwrap_or(0);
        if c % 10 == 3 {
            records.push(Record::Can(CanFrame {
                interface: "vcan0".into(),
                id: 0x18ff_0001,
                flags: 1,
                data: vec![c as u8, 1, 2, 3, 4, 5, 6, 7],
                t_ns: t,
                hw_t_ns: Some(t - 1000),
            }));
            records.push(Record::Event(OperatorEvent {
                t_ns: t,
                kind: "mark".into(),
                text: format!("cycle {c}"),
            }));
        }
        for r in records.drain(..) {
            results.clear();
            core.push(&r, &mut results);
            out.push(Written::Raw(seq, r));
            seq += 1;
            out.extend(results.drain(..).map(|r| Written::Result(Box::new(r))));
            out.extend(core.drain_traces().map(|t| Written::Trace(Box::new(t))));
            out.extend(core.drain_points().map(|p| Written::Point(Box::new(p))));
        }
    }
    out
}

fn write_all(
    dir: &Path,
    prefix: &str,
    options: &RecorderOptions,
    metadata: &Metadata,
    items: &[Written],
) -> RecordingSummary {
    let mut rec = Recorder::create(dir, prefix, options, metadata).expect("recorder");
    for w in items {
        match w {
            Written::Raw(seq, r) => rec.write_raw(*seq, r).expect("write_raw"),
            Written::Result(r) => rec.write_result(r).expect("write_result"),
            Written::Trace(t) => rec.write_trace(t).expect("write_trace"),
            Written::Point(p) => rec.write_point(p).expect("write_point"),
        }
    }
    rec.finish().expect("finish")
}

/// The raw records and results of reader items (metadata and attachments left out).
fn data_items(items: &[Item]) -> Vec<Written> {
    items
        .iter()
        .filter_map(|i| match i {
            Item::Raw { seq, record } => Some(Written::Raw(*seq, record.clone())),
            Item::Result(r) => Some(Written::Result(r.clone())),
            Item::Trace(t) => Some(Written::Trace(t.clone())),
            Item::Point(p) => Some(Written::Point(p.clone())),
            _ => None,
        })
        .collect()
}

/// A short name of an item for messages: its topic and sequence number or cycle.
fn label(w: &Written) -> String {
    match w {
        Written::Raw(seq, r) => format!("{} #{seq}", frictiond::recording::codec::topic_of(r)),
        Written::Result(r) => format!("/results/cycle {}", r.cycle),
        Written::Trace(t) => format!("/results/trace {} {}", t.cycle, t.cylinder),
        Written::Point(p) => format!("/results/operating_point {}", p.point),
    }
}

/// Asserts that two item lists are equal, naming the first difference (not printing both).
#[track_caller]
fn assert_items(got: &[Written], want: &[Written], what: &str) {
    if let Some(i) = (0..got.len().min(want.len())).find(|&i| got[i] != want[i]) {
        panic!(
            "{what}: item {i} is {} but should be {}",
            label(&got[i]),
            label(&want[i])
        );
    }
    assert_eq!(got.len(), want.len(), "{what}: item count");
}

fn files_of(summary: &RecordingSummary) -> Vec<PathBuf> {
    summary.files.iter().map(|f| f.path.clone()).collect()
}

fn pressure_samples(items: &[Written]) -> u64 {
    items
        .iter()
        .map(|w| match w {
            // Four of the six fast channels are cylinder pressures.
            Written::Raw(_, Record::Samples(b)) => 4 * b.samples_per_channel as u64,
            _ => 0,
        })
        .sum()
}

fn raw_bytes(items: &[Written]) -> u64 {
    items
        .iter()
        .map(|w| match w {
            Written::Raw(_, r) => frictiond::recording::codec::encode(0, r).1.len() as u64,
            Written::Result(r) => frictiond::recording::codec::encode_result(r).len() as u64,
            Written::Trace(t) => frictiond::recording::codec::encode_trace(t).len() as u64,
            Written::Point(p) => frictiond::recording::codec::encode_point(p).len() as u64,
        })
        .sum()
}

#[test]
fn simulator_recording_reads_back_identically() {
    let config = demo_config();
    let items = simulate(&config, 100);
    assert!(items.iter().any(|w| matches!(w, Written::Result(_))));
    let dir = tempfile::tempdir().unwrap();
    let mut metadata = config.recording_metadata();
    metadata.insert("test", [("purpose", "round trip")]);

    let t = Instant::now();
    let mut rec =
        Recorder::create(dir.path(), "demo", &RecorderOptions::default(), &metadata).unwrap();
    rec.attach(
        "demo.toml",
        "application/toml",
        include_bytes!("../../config/demo.toml"),
    )
    .unwrap();
    for w in &items {
        match w {
            Written::Raw(seq, r) => rec.write_raw(*seq, r).unwrap(),
            Written::Result(r) => rec.write_result(r).unwrap(),
            Written::Trace(t) => rec.write_trace(t).unwrap(),
            Written::Point(p) => rec.write_point(p).unwrap(),
        }
    }
    let summary = rec.finish().unwrap();
    let write_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let (read, errors) = Reader::read_all(files_of(&summary));
    let read_s = t.elapsed().as_secs_f64();
    assert!(errors.is_empty(), "{errors:?}");
    assert_items(&data_items(&read), &items, "read back");

    // Every topic was used and counted.
    for (topic, n) in &summary.messages_per_topic {
        assert!(*n > 0, "no messages on {topic}");
    }
    assert_eq!(
        summary.messages_per_topic.values().sum::<u64>(),
        items.len() as u64
    );
    // The metadata: the config as TOML that parses back to the same config, the version.
    let meta = |name: &str| {
        read.iter()
            .find_map(|i| match i {
                Item::Metadata { name: n, entries } if n == name => Some(entries.clone()),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no metadata record {name}"))
    };
    let toml_text = &meta("config")["toml"];
    let again = Config::from_toml_str(toml_text, Path::new("meta.toml"), &[]).unwrap();
    assert_eq!(again.core.engine, config.core.engine);
    assert_eq!(
        meta("frictiond")["software_version"],
        env!("CARGO_PKG_VERSION")
    );
    assert_eq!(meta("engine_geometry")["bore_mm"], "86.0");
    assert!(meta("tdc_calibration").contains_key("offset_deg_per_cylinder"));
    assert!(read.iter().any(|i| matches!(i,
        Item::Attachment { name, data, .. } if name == "demo.toml" && data == include_bytes!("../../config/demo.toml"))));

    // The indexed view an independent tool uses: summary with chunk indexes and statistics.
    let bytes = std::fs::read(&summary.files[0].path).unwrap();
    let s = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    assert!(!s.chunk_indexes.is_empty());
    assert_eq!(s.stats.unwrap().message_count, items.len() as u64);

    let samples = pressure_samples(&items) as f64;
    let raw = raw_bytes(&items);
    println!(
        "100 demo cycles: {} messages, {:.1} M pressure samples; write {:.3} s = {:.1} M samples/s, \
         read {:.3} s = {:.1} M samples/s; file {} bytes vs {} bytes raw payload ({:.1} %)",
        items.len(),
        samples / 1e6,
        write_s,
        samples / write_s / 1e6,
        read_s,
        samples / read_s / 1e6,
        summary.bytes,
        raw,
        100.0 * summary.bytes as f64 / raw as f64
    );
}

#[test]
fn rotation_by_size_and_by_duration_loses_and_duplicates_nothing() {
    let config = demo_config();
    let items = simulate(&config, 60);
    let metadata = config.recording_metadata();
    let cases = [
        RecorderOptions {
            max_file_bytes: 150_000,
            chunk_size_bytes: 64 << 10,
            ..RecorderOptions::default()
        },
        RecorderOptions {
            max_file_duration_ns: 300_000_000,
            ..RecorderOptions::default()
        },
    ];
    for options in cases {
        let dir = tempfile::tempdir().unwrap();
        let summary = write_all(dir.path(), "rot", &options, &metadata, &items);
        assert!(summary.files.len() >= 3, "{options:?}: {summary:?}");
        for (k, f) in summary.files.iter().enumerate() {
            assert_eq!(
                f.path,
                dir.path().join(format!("rot-{:04}.mcap", k + 1)),
                "file names"
            );
            // Each file stands alone: it reads without errors and has its own metadata.
            let (read, errors) = Reader::read_all([&f.path]);
            assert!(errors.is_empty(), "{errors:?}");
            assert!(read
                .iter()
                .any(|i| matches!(i, Item::Metadata { name, .. } if name == "config")));
            assert_eq!(data_items(&read).len() as u64, f.messages);
        }
        let (read, errors) = Reader::read_all(files_of(&summary));
        assert!(errors.is_empty(), "{errors:?}");
        assert_items(&data_items(&read), &items, &format!("{options:?}"));
    }
}

/// A recording started between an encoder block and its angle-clocked samples (an operator's
/// "start recording" mid-stream) keeps to one file: the samples' time is unknown there, and a
/// borrowed time of 0 must not start the file's hour, or the next timed block would cut it.
#[test]
fn a_recording_started_between_an_encoder_block_and_its_samples_stays_one_file() {
    let config = demo_config();
    let dir = tempfile::tempdir().unwrap();
    let mut rec = Recorder::create(
        dir.path(),
        "mid",
        &RecorderOptions::default(),
        &config.recording_metadata(),
    )
    .unwrap();
    let samples = |first_edge| {
        Record::Samples(SampleBlock {
            seq: 0,
            clock: SampleClock::Angle { first_edge },
            channels: vec![0],
            samples_per_channel: 4,
            data: vec![1.0; 4],
        })
    };
    // Record time on the host clock: far more than an hour after 0.
    let t0 = 1_700_000_000_000_000_000i64;
    rec.write_raw(0, &samples(100)).unwrap();
    rec.write_raw(
        1,
        &Record::Encoder(EncoderBlock {
            first_edge: 104,
            t_ns: (0..4).map(|i| t0 + i * 50_000).collect(),
            marks: vec![0; 4],
        }),
    )
    .unwrap();
    rec.write_raw(2, &samples(104)).unwrap();
    let summary = rec.finish().unwrap();
    assert_eq!(summary.files.len(), 1, "{summary:?}");
    assert_eq!(summary.files[0].messages, 3);
}

/// Record time of each written item, as the recorder assigns it.
fn record_times(items: &[Written]) -> Vec<i64> {
    let mut last_encoder: Option<(u64, i64)> = None;
    let mut last = 0;
    items
        .iter()
        .map(|w| {
            let t = match w {
                Written::Raw(_, Record::Encoder(b)) => {
                    let t = b.t_ns.first().copied().unwrap_or(last);
                    last_encoder = Some((b.first_edge, t));
                    t
                }
                Written::Raw(_, Record::Samples(b)) => match b.clock {
                    SampleClock::Angle { first_edge } => {
                        let (e, t) = last_encoder.expect("an encoder block first");
                        assert_eq!(e, first_edge, "the simulator's blocks share their edges");
                        t
                    }
                    SampleClock::Time { t0_ns, .. } => t0_ns,
                },
                Written::Raw(_, Record::Scalar(s)) => s.t_ns,
                Written::Raw(_, Record::Can(f)) => f.t_ns,
                Written::Raw(_, Record::Event(e)) => e.t_ns,
                Written::Result(r) => r.t_end_ns,
                Written::Trace(t) => t.t_end_ns,
                Written::Point(p) => p.t_end_ns,
            };
            last = t;
            t
        })
        .collect()
}

#[test]
fn a_copy_taken_mid_write_holds_everything_older_than_one_second() {
    let config = demo_config();
    let items = simulate(&config, 120);
    let times = record_times(&items);
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("copy.mcap");
    let mut rec = Recorder::create(
        dir.path(),
        "live",
        &RecorderOptions::default(),
        &Metadata::default(),
    )
    .unwrap();
    let path = rec.current_path().unwrap().to_owned();
    let mut checked = 0;
    for (n, w) in items.iter().enumerate() {
        match w {
            Written::Raw(seq, r) => rec.write_raw(*seq, r).unwrap(),
            Written::Result(r) => rec.write_result(r).unwrap(),
            Written::Trace(t) => rec.write_trace(t).unwrap(),
            Written::Point(p) => rec.write_point(p).unwrap(),
        }
        if n % 23 != 0 {
            continue;
        }
        // What a kill -9 right now would leave: the file at its current length.
        std::fs::copy(&path, &copy).unwrap();
        let (read, errors) = Reader::read_all([&copy]);
        let got = data_items(&read);
        assert_items(&got, &items[..got.len()], "the copy holds a prefix");
        let must = times[..=n]
            .iter()
            .rposition(|&t| t <= times[n] - 1_000_000_000)
            .map_or(0, |i| i + 1);
        assert!(
            got.len() >= must,
            "after write {n} (t = {} ns) the copy has {} items, but the {must} items older than 1 s \
             must be there",
            times[n],
            got.len()
        );
        assert!(
            errors
                .iter()
                .all(|e| matches!(e, ReadError::Truncated { .. })),
            "{errors:?}"
        );
        if must > 0 {
            checked += 1;
        }
    }
    assert!(checked > 10, "too few copies with a second behind them");
    rec.finish().unwrap();
}

/// A finished single-file recording of `cycles` cycles with small chunks: its path, items and
/// the byte offsets of its chunks.
fn small_chunked_recording(dir: &Path, cycles: usize) -> (PathBuf, Vec<Written>, Vec<u64>) {
    let config = demo_config();
    let items = simulate(&config, cycles);
    let options = RecorderOptions {
        chunk_size_bytes: 32 << 10,
        ..RecorderOptions::default()
    };
    let summary = write_all(dir, "chunks", &options, &Metadata::default(), &items);
    assert_eq!(summary.files.len(), 1);
    let path = summary.files[0].path.clone();
    let bytes = std::fs::read(&path).unwrap();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut offsets: Vec<u64> = s
        .chunk_indexes
        .iter()
        .map(|c| c.chunk_start_offset)
        .collect();
    offsets.sort();
    assert!(offsets.len() > 5);
    (path, items, offsets)
}

#[test]
fn a_truncated_file_yields_its_complete_chunks_and_names_the_offset() {
    let dir = tempfile::tempdir().unwrap();
    let (path, items, chunks) = small_chunked_recording(dir.path(), 20);
    let bytes = std::fs::read(&path).unwrap();
    let cut_chunk = chunks[chunks.len() / 2];
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..cut_chunk as usize + 100]).unwrap();

    let (read, errors) = Reader::read_all([&cut]);
    assert_eq!(errors.len(), 1, "{errors:?}");
    match &errors[0] {
        ReadError::Truncated { path, offset } => {
            assert_eq!(path, &cut);
            assert_eq!(*offset, cut_chunk);
        }
        other => panic!("expected Truncated, got {other:?}"),
    }
    let got = data_items(&read);
    assert!(!got.is_empty());
    assert_items(&got, &items[..got.len()], "prefix");
    assert!(errors[0].to_string().contains(&cut_chunk.to_string()));

    // Cut at every few hundred bytes: never a panic, always a prefix and a truncation.
    for len in (0..bytes.len()).step_by(997) {
        std::fs::write(&cut, &bytes[..len]).unwrap();
        let (read, errors) = Reader::read_all([&cut]);
        let got = data_items(&read);
        assert_items(&got, &items[..got.len()], "prefix");
        assert!(!errors.is_empty(), "cut at {len}");
    }
}

#[test]
fn a_corrupt_chunk_is_reported_and_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let (path, items, chunks) = small_chunked_recording(dir.path(), 20);
    let mut bytes = std::fs::read(&path).unwrap();
    let bad = chunks[chunks.len() / 2];
    // A byte in the middle of the chunk's compressed records.
    let middle = (bad + (chunks[chunks.len() / 2 + 1] - bad) / 2) as usize;
    bytes[middle] ^= 0x5a;
    let broken = dir.path().join("broken.mcap");
    std::fs::write(&broken, &bytes).unwrap();

    let (read, errors) = Reader::read_all([&broken]);
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert!(
        matches!(&errors[0], ReadError::CorruptChunk { offset, .. } if *offset == bad),
        "{errors:?}"
    );
    // What is read is everything but one contiguous run: the corrupt chunk's messages.
    let got = data_items(&read);
    let a = got.iter().zip(&items).take_while(|(g, i)| g == i).count();
    let missing = items.len() - got.len();
    assert!(missing > 0);
    assert_items(&got[a..], &items[a + missing..], "after the corrupt chunk");
}

#[test]
fn recover_writes_an_indexed_file_of_the_recoverable_prefix() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _, chunks) = small_chunked_recording(dir.path(), 20);
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..chunks[chunks.len() - 2] as usize + 50]).unwrap();
    let (prefix, _) = Reader::read_all([&cut]);

    let fixed = dir.path().join("fixed.mcap");
    let report = recover(&cut, &fixed).unwrap();
    assert_eq!(report.read_errors.len(), 1);
    assert_eq!(report.messages, data_items(&prefix).len() as u64);

    let fixed_bytes = std::fs::read(&fixed).unwrap();
    let s = mcap::Summary::read(&fixed_bytes)
        .unwrap()
        .expect("a summary section");
    assert!(!s.chunk_indexes.is_empty());
    assert_eq!(s.stats.unwrap().message_count, report.messages);
    assert_eq!(s.channels.len(), frictiond::recording::codec::TOPICS.len());
    let (read, errors) = Reader::read_all([&fixed]);
    assert!(errors.is_empty(), "{errors:?}");
    assert_items(&data_items(&read), &data_items(&prefix), "recovered");
    // The copied messages keep their MCAP fields.
    let original: Vec<_> = RawReader::new([&cut]).filter_map(Result::ok).collect();
    let copied: Vec<_> = RawReader::new([&fixed]).filter_map(Result::ok).collect();
    let strip = |v: Vec<frictiond::recording::reader::RawItem>| {
        v.into_iter()
            .filter_map(|i| match i {
                frictiond::recording::reader::RawItem::Message(mut m) => {
                    m.offset = 0;
                    Some(m)
                }
                _ => None,
            })
            .collect::<Vec<_>>()
    };
    assert!(
        strip(copied) == strip(original),
        "recovered raw messages differ"
    );
}

#[test]
fn an_independent_python_reader_decodes_every_topic() {
    let config = demo_config();
    let items = simulate(&config, 12);
    assert!(
        items.iter().any(|w| matches!(w, Written::Point(_))),
        "the mark gave no operating point"
    );
    let dir = tempfile::tempdir().unwrap();
    let summary = write_all(
        dir.path(),
        "py",
        &RecorderOptions::default(),
        &config.recording_metadata(),
        &items,
    );
    let file = &summary.files[0].path;
    let raw = items.iter().filter_map(|w| match w {
        Written::Raw(seq, r) => Some((*seq, r)),
        _ => None,
    });
    let last_fmep = items.iter().rev().find_map(|w| match w {
        Written::Result(r) => Some(r.fmep_bar),
        _ => None,
    });
    let expected = python_expectations(
        "2",
        raw,
        serde_json::to_value(&summary.messages_per_topic).unwrap(),
        last_fmep.expect("a result"),
    );
    println!("{}", read_with_python(dir.path(), file, &expected));
}

/// What tests/read_mcap.py checks a file against: the message count per topic (as the
/// recording summary gives it), the first encoder block, sample block, CAN frame and scalar
/// of `raw` (the file's raw records in write order, with their sequence numbers), and the
/// last cycle's fmep_bar.
pub(crate) fn python_expectations<'a>(
    raw_format: &str,
    raw: impl Iterator<Item = (u64, &'a Record)> + Clone,
    messages_per_topic: serde_json::Value,
    last_cycle_fmep_bar: Option<f64>,
) -> serde_json::Value {
    let first = |want: fn(&Record) -> bool| raw.clone().find(|(_, r)| want(r));
    let (seq, Record::Encoder(enc)) = first(|r| matches!(r, Record::Encoder(_))).unwrap() else {
        unreachable!()
    };
    let first_encoder = serde_json::json!({
        "seq": seq, "first_edge": enc.first_edge, "t_ns": enc.t_ns, "marks": enc.marks,
    });
    let (seq, Record::Samples(b)) = first(|r| matches!(r, Record::Samples(_))).unwrap() else {
        unreachable!()
    };
    let mut first_samples = serde_json::json!({
        "seq": seq, "block_seq": b.seq, "channels": b.channels,
        "samples_per_channel": b.samples_per_channel, "count": b.data.len(),
        "first": b.data[0], "last": b.data[b.data.len() - 1],
    });
    if let SampleClock::Angle { first_edge } = b.clock {
        first_samples["first_edge"] = first_edge.into();
    }
    let first_can = first(|r| matches!(r, Record::Can(_))).map(|(seq, r)| {
        let Record::Can(f) = r else { unreachable!() };
        serde_json::json!({
            "seq": seq, "interface": f.interface, "id": f.id, "flags": f.flags,
            "data": f.data, "t_ns": f.t_ns, "hw_t_ns": f.hw_t_ns,
        })
    });
    let first_scalar = first(|r| matches!(r, Record::Scalar(_))).map(|(seq, r)| {
        let Record::Scalar(s) = r else { unreachable!() };
        serde_json::json!({"seq": seq, "t_ns": s.t_ns, "channel": s.channel, "value": s.value})
    });
    serde_json::json!({
        "raw_format": raw_format,
        "messages_per_topic": messages_per_topic,
        "first_encoder": first_encoder,
        "first_samples": first_samples,
        "first_can": first_can,
        "first_scalar": first_scalar,
        "last_cycle_fmep_bar": last_cycle_fmep_bar,
    })
}

/// Runs tests/read_mcap.py on `file` against `expected` (written into `dir`); its stdout.
pub(crate) fn read_with_python(dir: &Path, file: &Path, expected: &serde_json::Value) -> String {
    let expected_path = dir.join("EXPECTED.json");
    std::fs::write(&expected_path, expected.to_string()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_mcap.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(file)
        .arg(&expected_path)
        .output()
        .unwrap_or_else(|e| {
            panic!("python3 could not be run ({e}): install Python 3 and `pip install mcap mcap-protobuf-support`")
        });
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "tests/read_mcap.py failed (status {:?}; if a package is missing: `pip install mcap mcap-protobuf-support`)\n\
         stdout:\n{stdout}\nstderr:\n{stderr}",
        out.status.code()
    );
    stdout.into_owned()
}
