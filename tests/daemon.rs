//! `frictiond run` and `frictiond sim` as two processes over iceoryx2 shared memory: the
//! daemon takes the rig's blocks, records them, finishes cleanly on SIGTERM, and its recording
//! replays to the very same bytes of results.

mod common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_frictiond")
}

/// Waits until the child's stderr has a line containing `needle`; returns the lines so far
/// and a thread that collects the rest.
fn wait_for_line(
    child: &mut Child,
    needle: &str,
) -> (Vec<String>, std::thread::JoinHandle<Vec<String>>) {
    let stderr = child.stderr.take().unwrap();
    let mut reader = BufReader::new(stderr);
    let mut seen = Vec::new();
    loop {
        let mut line = String::new();
        let n = reader.read_line(&mut line).unwrap();
        assert!(
            n > 0,
            "the daemon ended before {needle:?}:\n{}",
            seen.join("")
        );
        seen.push(line.clone());
        if line.contains(needle) {
            break;
        }
    }
    let rest = std::thread::spawn(move || reader.lines().map_while(Result::ok).collect());
    (seen, rest)
}

fn sigterm(child: &Child) {
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

fn sets(root: &Path, service: &str) -> Vec<String> {
    vec![
        "--set".into(),
        format!("live.shm_root={:?}", root.display().to_string()),
        "--set".into(),
        format!("live.shm_service={service:?}"),
    ]
}

/// The CPUs in a `Cpus_allowed_list` line ("0-1", "3", "0,2-3").
fn cpu_list(text: &str) -> Vec<usize> {
    let mut cpus = Vec::new();
    for part in text.trim().split(',') {
        let (a, b) = part.split_once('-').unwrap_or((part, part));
        cpus.extend(a.parse::<usize>().unwrap()..=b.parse::<usize>().unwrap());
    }
    cpus
}

/// The daemon's logger runs on the lowest CPU of the process's set and nothing else, and the
/// core and shared-memory threads on the others (see `frictiond::cpus`); with one CPU nothing
/// is pinned.
fn threads_are_placed(pid: u32) {
    let allowed: Vec<usize> = frictiond::cpus::CpuSet::of_this_thread()
        .unwrap()
        .cpus()
        .collect();
    // "sources up" may come before the shared-memory thread has started: read the threads
    // again until it and the logger are there (at most 10 s).
    let threads = || {
        let mut seen = Vec::new();
        for task in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
            let task = task.unwrap().path();
            let name = std::fs::read_to_string(task.join("comm")).unwrap();
            let status = std::fs::read_to_string(task.join("status")).unwrap();
            let list = status
                .lines()
                .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
                .unwrap();
            seen.push((name.trim().to_string(), cpu_list(list)));
        }
        seen
    };
    let start = std::time::Instant::now();
    let seen = loop {
        let seen = threads();
        let has = |n: &str| seen.iter().any(|(name, _)| name == n);
        if (has("frictiond-shm") && has("frictiond-logge"))
            || start.elapsed() > std::time::Duration::from_secs(10)
        {
            break seen;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let of = |name: &str| {
        seen.iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("no thread {name:?} in {seen:?}"))
            .1
            .clone()
    };
    let (logger, others) = match allowed.split_first() {
        Some((first, rest)) if !rest.is_empty() => (vec![*first], rest.to_vec()),
        _ => (allowed.clone(), allowed.clone()),
    };
    assert_eq!(of("frictiond-logge"), logger, "{seen:?}");
    assert_eq!(of("frictiond-shm"), others, "{seen:?}");
    assert_eq!(of("frictiond"), others, "{seen:?}");
}

#[test]
fn run_takes_sim_blocks_finishes_on_sigterm_and_replays_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("iceoryx2");
    std::fs::create_dir_all(&root).unwrap();
    let service = format!("frictiond/test-{}", std::process::id());
    let live = dir.path().join("live.jsonl");
    let summary = dir.path().join("summary.json");
    let truth = dir.path().join("truth.jsonl");
    let recordings = dir.path().join("rec");

    let mut run = Command::new(bin())
        .args(["run", "--config", "config/demo.toml"])
        .args(sets(&root, &service))
        .args(["--record-dir", recordings.to_str().unwrap()])
        .args(["--results", live.to_str().unwrap()])
        .args(["--summary", summary.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (_, rest) = wait_for_line(&mut run, "sources up");
    // A failed check must not leave the daemon running.
    if let Err(e) = std::panic::catch_unwind(|| threads_are_placed(run.id())) {
        let _ = run.kill();
        let _ = run.wait();
        std::panic::resume_unwind(e);
    }

    let sim = Command::new(bin())
        .args(["sim", "--config", "config/demo.toml"])
        .args(sets(&root, &service))
        .args(["--duration-s", "3", "--truth", truth.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    // Let the last blocks arrive, then stop the daemon as systemd does.
    std::thread::sleep(Duration::from_millis(300));
    let stop = Instant::now();
    sigterm(&run);
    let status = run.wait().unwrap();
    let stopped_in = stop.elapsed();
    let log = rest.join().unwrap().join("\n");
    assert!(status.success(), "{log}");
    eprintln!("frictiond run stopped {stopped_in:?} after SIGTERM");

    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(s["dropped"], 0, "{s}");
    assert_eq!(s["shm"]["seq_gaps"], 0, "{s}");
    assert_eq!(s["shm"]["bad_blocks"], 0, "{s}");
    assert_eq!(s["logger"]["overflow"], 0, "{s}");
    let truth_cycles = std::fs::read_to_string(&truth).unwrap().lines().count();
    let live_text = std::fs::read(&live).unwrap();
    let live_cycles = live_text.iter().filter(|&&b| b == b'\n').count();
    // The core emits a cycle once the next one has begun (filter look-ahead), and the first
    // cycle starts at the first window start after the first block.
    assert!(
        live_cycles + 3 >= truth_cycles && live_cycles <= truth_cycles,
        "{live_cycles} live cycles for {truth_cycles} simulated"
    );
    println!(
        "latency p50 {} us, p99 {} us over {} cycles",
        s["latency"]["p50_us"], s["latency"]["p99_us"], s["latency"]["count"]
    );

    let file = recordings.join("frictiond-0001.mcap");
    assert!(
        common::replay_results(&file) == live_text,
        "the replay of the daemon's recording differs from its live results"
    );
}
