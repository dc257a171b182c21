//! Recording and replay throughput: `cargo bench --bench record`.
//!
//! The simulator first produces `FRICTIOND_BENCH_CYCLES` cycles (default 2000, 2 minutes of the
//! demo rig) in memory. Then: (1) the recorder alone writes them into a zstd MCAP file; (2) the
//! live path runs them through the sequencer, the logger thread and the core together; (3) the
//! file is replayed through the core (decompression and decoding included). Numbers are
//! pressure samples per second. Last, side by side with its floor: `frictiond replay` of a 60 s
//! `demo --fast` recording (CAN frames and traces included) as a process, and `zstd -dc` of the
//! same chunk bytes (the recording's compressed chunks, written out as one zstd stream), best
//! of 5 each, and their ratio.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use frictiond::config::Config;
use frictiond::core::Core;
use frictiond::recording::reader::{Item, Reader};
use frictiond::recording::writer::{Recorder, RecorderOptions};
use frictiond::sequencer::Sequencer;
use frictiond::sim::Simulator;
use frictiond::sinks::mcap_logger::Logger;

const DEMO: &str = include_str!("../config/demo.toml");

fn main() {
    let cycles: u64 = std::env::var("FRICTIOND_BENCH_CYCLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000);
    let config = Config::from_toml_str(DEMO, Path::new("demo.toml"), &[]).expect("config");
    let mut sim = Simulator::new(&config.core, &config.sim).expect("simulator");
    let mut records = Vec::new();
    for _ in 0..cycles {
        sim.next_cycle(&mut records);
    }
    let samples = cycles as f64 * 4.0 * 1440.0;
    let dir = std::env::temp_dir().join(format!("frictiond-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    // The raw payloads, also written to a plain file for a `zstd -dc` comparison.
    let mut raw = Vec::new();
    for r in &records {
        raw.extend_from_slice(&frictiond::recording::codec::encode(0, r).1);
    }
    let raw_bytes = raw.len();
    std::fs::write(dir.join("raw-payload.bin"), &raw).expect("raw payload");
    drop(raw);
    println!(
        "{cycles} cycles, {} records, {:.1} M pressure samples, {:.1} MB raw payload",
        records.len(),
        samples / 1e6,
        raw_bytes as f64 / 1e6
    );

    for level in [1u32, 3] {
        let options = RecorderOptions {
            zstd_level: level,
            ..Default::default()
        };
        let t = Instant::now();
        let mut rec = Recorder::create(
            &dir,
            &format!("write{level}"),
            &options,
            &config.recording_metadata(),
        )
        .expect("recorder");
        for (seq, r) in records.iter().enumerate() {
            rec.write_raw(seq as u64, r).expect("write");
        }
        let s = rec.finish().expect("finish");
        let dt = t.elapsed().as_secs_f64();
        println!(
            "  recorder alone, zstd {level}: {:>6.1} M samples/s, {:.1} MB ({:.0} % of raw)",
            samples / dt / 1e6,
            s.bytes as f64 / 1e6,
            100.0 * s.bytes as f64 / raw_bytes as f64
        );
    }

    // The live path: sequencer, logger thread and core, as `run` and `demo` drive them, paced
    // at a given sample rate (a live rig never blocks on the logger; an overflow is a drop).
    for rate_m in [20.0f64, 30.0] {
        let rec = Recorder::create(
            &dir,
            &format!("live{rate_m}"),
            &RecorderOptions::default(),
            &config.recording_metadata(),
        )
        .expect("recorder");
        let logger = Logger::spawn(rec, 4096, None);
        let mut core = Core::new(&config.core).expect("core");
        let mut seq = Sequencer::new();
        let mut out = Vec::new();
        let cpu0 = cpu_seconds();
        let t = Instant::now();
        let mut pressure = 0.0;
        for r in &records {
            if let frictiond::record::Record::Samples(b) = r {
                pressure += (4 * b.samples_per_channel) as f64;
                let due = pressure / (rate_m * 1e6);
                let now = t.elapsed().as_secs_f64();
                if due > now {
                    std::thread::sleep(std::time::Duration::from_secs_f64(due - now));
                }
            }
            let s = seq.assign(r.clone());
            logger.raw(s.clone());
            core.push(&s.record, &mut out);
            for res in out.drain(..) {
                logger.result(&res);
            }
        }
        let report = logger.finish();
        let dt = t.elapsed().as_secs_f64();
        let cpu = cpu_seconds() - cpu0;
        println!(
            "  live path paced at {rate_m} M samples/s (sequencer + logger thread + core): {:>5.1} M samples/s sustained, {} dropped (queue full), CPU {:.0} % of one core, {:.1} MB",
            samples / dt / 1e6,
            report.status.overflow,
            100.0 * cpu / dt,
            report.summary.as_ref().map_or(0, |s| s.bytes) as f64 / 1e6
        );
    }
    println!(
        "  peak RSS {:.0} MB (records held in memory: {:.0} MB)",
        peak_rss_mb(),
        raw_bytes as f64 / 1e6
    );
    let file = dir.join("write1-0001.mcap");

    // Replay of that file through the core.
    let mut best = f64::INFINITY;
    let mut n = 0;
    for _ in 0..3 {
        let t = Instant::now();
        let mut core = Core::new(&config.core).expect("core");
        let mut out = Vec::new();
        for item in Reader::open(&file) {
            if let Ok(Item::Raw { record, .. }) = item {
                core.push(&record, &mut out);
            }
        }
        core.finish(&mut out);
        n = out.len();
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!(
        "  replay (read, zstd, decode, core): {:>6.1} M samples/s ({n} cycles, {:.2} s)",
        samples / best / 1e6,
        best
    );
    println!(
        "  for the floor: zstd -1 {0}/raw-payload.bin && time zstd -dc {0}/raw-payload.bin.zst > /dev/null",
        dir.display()
    );
    replay_against_zstd(&dir);
}

/// `frictiond replay` of a 60 s demo recording against `zstd -dc` of its chunks.
fn replay_against_zstd(dir: &Path) {
    let bin = env!("CARGO_BIN_EXE_frictiond");
    let rec = dir.join("demo60");
    let status = Command::new(bin)
        .args([
            "demo",
            "--fast",
            "--duration-s",
            "60",
            "--results",
            "/dev/null",
        ])
        .args(["--set", "http.enabled=false", "--record-dir"])
        .arg(&rec)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("frictiond demo");
    assert!(status.success(), "frictiond demo --fast failed");
    let file = std::fs::read_dir(&rec)
        .expect("recording folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("a recording");
    let bytes = std::fs::read(&file).expect("recording");
    let mut chunks = Vec::new();
    let mut compressed = std::collections::BTreeSet::new();
    for record in mcap::read::LinearReader::new(&bytes).expect("mcap") {
        if let mcap::records::Record::Chunk { header, data } = record.expect("record") {
            compressed.insert(header.compression.clone());
            chunks.extend_from_slice(&data);
        }
    }
    assert_eq!(compressed.into_iter().collect::<Vec<_>>(), ["zstd"]);
    let zst = dir.join("chunks.zst");
    std::fs::write(&zst, &chunks).expect("chunks");
    let best_of_5 = |cmd: &mut Command| {
        (0..5)
            .map(|_| {
                let t = Instant::now();
                let status = cmd.status().expect("command");
                assert!(status.success(), "{cmd:?} failed");
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let replay = best_of_5(
        Command::new(bin)
            .arg("replay")
            .arg(&file)
            .args(["--results", "/dev/null"])
            .stderr(Stdio::null()),
    );
    let floor = best_of_5(
        Command::new("zstd")
            .arg("-dc")
            .arg(&zst)
            .stdout(Stdio::null()),
    );
    println!(
        "  replay of a 60 s demo --fast recording ({:.1} MB, CAN frames and traces): {:.3} s; zstd -dc of its {:.1} MB of chunks: {:.3} s; ratio {:.2}x",
        bytes.len() as f64 / 1e6,
        replay,
        chunks.len() as f64 / 1e6,
        floor,
        replay / floor
    );
}

/// User plus system CPU time of this process (s), from /proc.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, a)| a);
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // Fields 14 and 15 of stat (utime, stime) are 11 and 12 after the command name.
    (ticks(11) + ticks(12)) / 100.0
}

/// Peak resident set size (MB), from /proc.
fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}
