//! Recording and process faults of a live `frictiond demo`: kill -9 in the
//! middle of a recording, SIGTERM, the disk filling up (a small tmpfs; needs root), and a jump
//! of the wall clock (Debian's `faketime`). Each test prints what it measured; none asserts a
//! wall-clock limit.

mod common;

use common::{frictiond, http_get as get};

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use frictiond::recording::reader::{Item, Reader};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_frictiond")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A running `frictiond demo` with its HTTP server on a port the kernel picked. Killed when
/// dropped (a failing test leaves no daemon behind).
struct Demo {
    child: Child,
    addr: SocketAddr,
    stderr: Option<JoinHandle<Vec<String>>>,
}

impl Demo {
    fn start(args: &[&str], envs: &[(&str, &str)]) -> Demo {
        let mut cmd = Command::new(bin());
        cmd.arg("demo")
            .args(args)
            .args(["--set", "http.listen=127.0.0.1:0"])
            .envs(envs.iter().copied())
            .current_dir(env!("CARGO_MANIFEST_DIR"));
        let (child, addr, lines) = common::spawn_with_http(cmd, None, Duration::from_secs(60));
        Demo {
            child,
            addr,
            stderr: Some(lines),
        }
    }

    fn signal(&self, signal: &str) {
        let status = Command::new("kill")
            .args([signal, &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success(), "kill {signal} failed");
    }

    /// Waits for the exit; returns the exit code and the stderr lines.
    fn wait(mut self) -> (Option<i32>, String) {
        let status = self.child.wait().unwrap();
        let lines = self.stderr.take().unwrap().join().unwrap();
        (status.code(), lines.join("\n"))
    }

    fn status(&self) -> serde_json::Value {
        let (code, body) = get(self.addr, "/api/v1/status");
        assert_eq!(code, 200, "{body}");
        serde_json::from_str(&body).unwrap()
    }
}

impl Drop for Demo {
    fn drop(&mut self) {
        if self.stderr.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Waits until `done` holds, checking every 20 ms; panics with `what` after `limit`.
fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while start.elapsed() < limit {
        if done() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("gave up waiting {limit:?}: {what}");
}

fn alarm_codes(status: &serde_json::Value) -> Vec<String> {
    status["alarms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["code"].as_str().unwrap().to_string())
        .collect()
}

/// The result lines of a JSON Lines file (the last one only if complete).
fn result_lines(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let complete = text.rfind('\n').map_or("", |i| &text[..=i]);
    complete.lines().map(str::to_string).collect()
}

/// Cycle number → `t_end_ns` of result lines.
fn cycles_of(lines: &[String]) -> BTreeMap<u64, i64> {
    lines
        .iter()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (
                v["cycle"].as_u64().unwrap(),
                v["t_end_ns"].as_i64().unwrap(),
            )
        })
        .collect()
}

/// What a recording file holds as far as it can be read.
struct Readback {
    /// Cycle number → `t_end_ns` of the recorded results.
    cycles: BTreeMap<u64, i64>,
    /// The earliest and the latest record time of any raw record or result (ns).
    first_t_ns: i64,
    last_t_ns: i64,
    raw: u64,
    /// The sequence numbers of the raw records, in file order.
    seqs: Vec<u64>,
    errors: Vec<String>,
}

fn read_back(path: &Path) -> Readback {
    let (items, errors) = Reader::read_all([path]);
    let mut r = Readback {
        cycles: BTreeMap::new(),
        first_t_ns: i64::MAX,
        last_t_ns: i64::MIN,
        raw: 0,
        seqs: Vec::new(),
        errors: errors.iter().map(|e| e.to_string()).collect(),
    };
    for item in items {
        match item {
            Item::Raw { seq, record } => {
                r.raw += 1;
                r.seqs.push(seq);
                if let Some(t) = record.end_ns() {
                    r.last_t_ns = r.last_t_ns.max(t);
                }
                if let Some(t) = record.start_ns() {
                    r.first_t_ns = r.first_t_ns.min(t);
                }
            }
            Item::Result(c) => {
                r.last_t_ns = r.last_t_ns.max(c.t_end_ns);
                r.cycles.insert(c.cycle, c.t_end_ns);
            }
            _ => {}
        }
    }
    r
}

/// Whether an MCAP file ends with a summary section that indexes its chunks.
fn indexed(path: &Path) -> bool {
    let data = std::fs::read(path).unwrap();
    matches!(mcap::Summary::read(&data), Ok(Some(s)) if !s.chunk_indexes.is_empty())
}

fn mcap_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    files
}

/// `replay FILE --results -`: exit code and result lines.
fn replay(file: &Path) -> (Option<i32>, Vec<String>, String) {
    let out = frictiond(&["replay", file.to_str().unwrap(), "--results", "-"]);
    let lines = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_string)
        .collect();
    (out.status.code(), lines, stderr(&out))
}

/// `recover IN --out OUT`, which must succeed and give an indexed file that replays.
fn recover_and_replay(input: &Path, out: &Path) -> Vec<String> {
    let o = frictiond(&[
        "recover",
        input.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "recover: {}", stderr(&o));
    assert!(indexed(out), "the recovered file has no chunk index");
    let (code, lines, e) = replay(out);
    assert_eq!(code, Some(0), "replay of the recovered file: {e}");
    lines
}

const S: f64 = 1e9;

/// kill -9 in the middle of a recording: at most the last second of record time is lost, the
/// killed file is recoverable, and the next start writes a new file beside it.
#[test]
fn kill_9_loses_at_most_a_second_and_the_next_start_writes_a_new_file() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let rec_s = rec.to_str().unwrap().to_string();
    let live = dir.path().join("live.jsonl");
    let demo = Demo::start(
        &["--record-dir", &rec_s, "--results", live.to_str().unwrap()],
        &[],
    );
    // Record about four seconds (60 cycles at 2000 rpm), then kill right after the latest
    // result has been published: its end is the record time the daemon had reached.
    let mut latest: Option<serde_json::Value> = None;
    wait_for("60 cycles", Duration::from_secs(60), || {
        let (code, body) = get(demo.addr, "/api/v1/latest");
        if code == 200 {
            latest = Some(serde_json::from_str(&body).unwrap());
        }
        latest
            .as_ref()
            .is_some_and(|l| l["cycle"].as_u64().unwrap() >= 60)
    });
    demo.signal("-KILL");
    // Results published after the GET and before the kill came later still: only ever more.
    let latest = latest.unwrap();
    let (code, _) = demo.wait();
    assert_eq!(code, None, "the demo should have died of SIGKILL");
    let kill_t_ns = latest["t_end_ns"].as_i64().unwrap();
    let kill_cycle = latest["cycle"].as_u64().unwrap();

    let files = mcap_files(&rec);
    assert_eq!(files.len(), 1, "{files:?}");
    let killed = &files[0];
    let back = read_back(killed);
    assert!(
        back.errors.len() <= 1,
        "a killed file reads to its last complete chunk and at most one error (the cut): {:?}",
        back.errors
    );
    let lost_s = (kill_t_ns - back.last_t_ns) as f64 / S;
    let last_cycle = back.cycles.keys().last().copied().unwrap_or(0);
    println!(
        "kill -9 at cycle {kill_cycle} (record time {:.3} s): the file holds {} raw records and \
         cycles up to {last_cycle}, record time up to {:.3} s: {:.3} s of record time lost, {} \
         cycle(s); read errors: {:?}",
        kill_t_ns as f64 / S,
        back.raw,
        back.last_t_ns as f64 / S,
        lost_s,
        kill_cycle - last_cycle,
        back.errors
    );
    assert!(
        lost_s <= 1.0,
        "{lost_s:.3} s of record time lost (at most 1 s)"
    );
    // What reached the file is what the live run computed.
    let live_cycles = cycles_of(&result_lines(&live));
    for (c, t) in &back.cycles {
        if let Some(lt) = live_cycles.get(c) {
            assert_eq!(lt, t, "cycle {c}");
        }
    }

    // recover gives an indexed file that replays; its results are the live ones (the last
    // two excepted: at the end of a file the core finishes its cycles without look-ahead).
    let fixed = dir.path().join("fixed.mcap");
    let before = std::fs::read(killed).unwrap();
    let replayed = recover_and_replay(killed, &fixed);
    let live_lines = result_lines(&live);
    let n = replayed.len().saturating_sub(2).min(live_lines.len());
    assert!(n >= 30, "{} cycles replayed", replayed.len());
    assert_eq!(
        replayed[..n],
        live_lines[..n],
        "the recovered file replays to other results"
    );
    println!(
        "recover: {} cycles replayed from the recovered file",
        replayed.len()
    );

    // The next start in the same folder writes a new file and leaves the old one alone.
    let again = Demo::start(&["--record-dir", &rec_s, "--duration-s", "2"], &[]);
    let (code, e) = again.wait();
    assert_eq!(code, Some(0), "{e}");
    let files = mcap_files(&rec);
    assert_eq!(files.len(), 2, "{files:?}");
    assert_eq!(&files[0], killed);
    assert!(indexed(&files[1]), "the new file is finished and indexed");
    assert!(
        std::fs::read(killed).unwrap() == before,
        "the second start changed the killed file"
    );
}

/// SIGTERM: a clean finish with exit 0, a finished and indexed file that replays to the very
/// results of the live run, every one of them recorded.
#[test]
fn sigterm_finishes_the_recording_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let live = dir.path().join("live.jsonl");
    let demo = Demo::start(
        &[
            "--record-dir",
            rec.to_str().unwrap(),
            "--results",
            live.to_str().unwrap(),
        ],
        &[],
    );
    wait_for("40 cycles", Duration::from_secs(60), || {
        demo.status()["latest_cycle"]
            .as_u64()
            .is_some_and(|c| c >= 40)
    });
    let t0 = Instant::now();
    demo.signal("-TERM");
    let (code, e) = demo.wait();
    let stopped_in = t0.elapsed();
    assert_eq!(code, Some(0), "{e}");
    println!("demo exited {stopped_in:?} after SIGTERM (the issue asks for < 1 s)");

    let files = mcap_files(&rec);
    assert_eq!(files.len(), 1, "{files:?}");
    assert!(indexed(&files[0]), "the file is finished and indexed");
    let back = read_back(&files[0]);
    assert!(back.errors.is_empty(), "{:?}", back.errors);
    let live_lines = result_lines(&live);
    let live_cycles = cycles_of(&live_lines);
    assert!(live_cycles.len() >= 40, "{} cycles", live_cycles.len());
    assert_eq!(
        back.cycles, live_cycles,
        "the recording has other results than the results file"
    );
    let (code, replayed, e) = replay(&files[0]);
    assert_eq!(code, Some(0), "{e}");
    assert!(
        replayed == live_lines,
        "the replay differs from the live results"
    );
    println!(
        "SIGTERM: {} cycles live, all recorded, replayed byte for byte",
        live_lines.len()
    );
}

/// A tmpfs mounted for the test, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Tmpfs {
        std::fs::create_dir_all(at).unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .output()
            .expect("mount runs");
        assert!(
            out.status.success(),
            "mount -t tmpfs failed (the test needs root): {}",
            stderr(&out)
        );
        Tmpfs(at.to_owned())
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

fn free_bytes(path: &Path) -> u64 {
    frictiond::sinks::http::alarms::disk_space(path)
        .unwrap()
        .free_bytes
}

/// The disk filling up: the results go on, the page raises the alarm, the recording resumes
/// once space returns, and a short outage loses nothing: the cut file and the next one replay
/// together to the live results.
#[test]
fn a_full_disk_pauses_the_recording_and_it_resumes_when_space_returns() {
    let dir = tempfile::tempdir().unwrap();
    let disk = Tmpfs::mount(&dir.path().join("disk"), "24m");
    let rec = disk.0.join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let live = dir.path().join("live.jsonl");
    // The filler leaves 2 MB: about three seconds of the demo's recording.
    let filler = disk.0.join("filler");
    let fill = free_bytes(&disk.0) - (2 << 20);
    std::fs::write(&filler, vec![0u8; fill as usize]).unwrap();
    println!(
        "tmpfs of 24 MB, {:.1} MB free after the filler",
        free_bytes(&disk.0) as f64 / 1e6
    );

    let demo = Demo::start(
        &[
            "--record-dir",
            rec.to_str().unwrap(),
            "--results",
            live.to_str().unwrap(),
        ],
        &[],
    );
    let started = Instant::now();
    let mut status = serde_json::Value::Null;
    wait_for(
        "the recording_failed alarm",
        Duration::from_secs(60),
        || {
            status = demo.status();
            alarm_codes(&status).contains(&"recording_failed".to_string())
        },
    );
    let failed_after = started.elapsed();
    let logger = &status["run"]["logger"];
    println!(
        "disk full {failed_after:?} after the start: {} (write failures {}, messages requeued {})",
        logger["error"], logger["write_failures"], logger["requeued_messages"]
    );
    assert!(logger["error"].as_str().unwrap().contains("No space left"));
    assert!(logger["write_failures"].as_u64().unwrap() >= 1);
    let (_, metrics) = get(demo.addr, "/metrics");
    assert!(metrics.contains("frictiond_logger_failing 1"), "{metrics}");

    // While the disk stays full, the live results go on.
    let lines_full = result_lines(&live).len();
    let cycles_full = status["run"]["cycles"].as_u64().unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let status = demo.status();
    assert!(alarm_codes(&status).contains(&"recording_failed".to_string()));
    let lines_later = result_lines(&live).len();
    let cycles_later = status["run"]["cycles"].as_u64().unwrap();
    let held = status["run"]["logger"]["backlog_items"].as_u64().unwrap();
    println!(
        "3 s with a full disk: results file {lines_full} -> {lines_later} lines, cycles \
         {cycles_full} -> {cycles_later}, {held} items held for the disk"
    );
    assert!(lines_later > lines_full && cycles_later > cycles_full);
    assert!(held > 0);

    // Space returns: the recording resumes in a new file and the alarm clears.
    std::fs::remove_file(&filler).unwrap();
    let freed = Instant::now();
    let mut status = serde_json::Value::Null;
    wait_for("the recording to resume", Duration::from_secs(20), || {
        status = demo.status();
        !alarm_codes(&status).contains(&"recording_failed".to_string())
    });
    let resumed_in = freed.elapsed();
    let logger = &status["run"]["logger"];
    println!(
        "recording resumed {resumed_in:?} after the filler was deleted, into {}; alarms now {:?}",
        logger["file"],
        alarm_codes(&status)
    );
    assert_eq!(logger["resumed"], 1, "{logger}");
    assert!(logger["error"].is_null(), "{logger}");
    assert!(logger["last_error"]
        .as_str()
        .unwrap()
        .contains("No space left"));
    std::thread::sleep(Duration::from_secs(2));
    demo.signal("-TERM");
    let (code, e) = demo.wait();
    assert_eq!(code, Some(0), "{e}");
    let summary_line = e
        .lines()
        .find(|l| l.contains("recording:"))
        .unwrap_or_default()
        .to_string();
    println!("{summary_line}");
    assert!(
        summary_line.contains(" 0 not logged"),
        "the backlog spans a 3 s outage: {e}"
    );

    // Every file reads back: the cut one up to its last complete chunk (and `recover` gives
    // an indexed copy that replays), the new one whole.
    let files = mcap_files(&rec);
    let names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["demo-0001.mcap", "demo-0002.mcap"], "{names:?}");
    let cut = read_back(&files[0]);
    assert!(cut.errors.len() <= 1, "{:?}", cut.errors);
    println!("the cut file reads with {:?}", cut.errors);
    assert!(!cut.cycles.is_empty(), "the cut file holds results");
    let recovered = recover_and_replay(&files[0], &dir.path().join("recovered.mcap"));
    assert!(!recovered.is_empty());
    assert!(
        indexed(&files[1]),
        "the resumed file is finished and indexed"
    );
    let resumed = read_back(&files[1]);
    assert!(resumed.errors.is_empty(), "{:?}", resumed.errors);

    // Nothing lost and nothing recorded twice: the raw records of the two files are the
    // whole sequence, in order, and the results are every live one; so the two files
    // replay to the live results byte for byte.
    let seqs: Vec<u64> = cut.seqs.iter().chain(&resumed.seqs).copied().collect();
    assert!(
        seqs.iter().enumerate().all(|(i, &s)| s == i as u64),
        "the raw records of the two files are not the sequence 0..{} (cut file {}, resumed {})",
        seqs.len(),
        cut.seqs.len(),
        resumed.seqs.len()
    );
    let live_lines = result_lines(&live);
    let live_cycles = cycles_of(&live_lines);
    assert!(cut.cycles.keys().all(|c| !resumed.cycles.contains_key(c)));
    let mut recorded = cut.cycles.clone();
    recorded.extend(resumed.cycles.clone());
    println!(
        "{} live cycles: {} in the cut file, {} in the resumed file; {} raw records, {} in the \
         cut file",
        live_cycles.len(),
        cut.cycles.len(),
        resumed.cycles.len(),
        seqs.len(),
        cut.seqs.len()
    );
    assert_eq!(recorded, live_cycles, "recorded and live cycles differ");
    let both = frictiond(&[
        "replay",
        dir.path().join("recovered.mcap").to_str().unwrap(),
        files[1].to_str().unwrap(),
        "--results",
        "-",
    ]);
    assert!(both.status.success(), "{}", stderr(&both));
    let replayed: Vec<String> = String::from_utf8_lossy(&both.stdout)
        .lines()
        .map(str::to_string)
        .collect();
    assert!(
        replayed == live_lines,
        "the two files replay to other results than the live ones"
    );
    drop(disk);
}

/// The libfaketime preload of Debian's `faketime` package.
const FAKETIME_LIB: &str = "/usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1";

fn values(lines: &[String]) -> Vec<serde_json::Value> {
    lines
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The median of `key` over the cycles `from..to`.
fn median(vs: &[serde_json::Value], key: &str, from: u64, to: u64) -> f64 {
    let mut x: Vec<f64> = vs
        .iter()
        .filter(|v| (from..to).contains(&v["cycle"].as_u64().unwrap()))
        .filter_map(|v| v[key].as_f64())
        .collect();
    assert!(x.len() >= 10, "{} values of {key} in {from}..{to}", x.len());
    x.sort_by(f64::total_cmp);
    x[x.len() / 2]
}

/// A jump of the wall clock, +1 h and back, in the middle of a run (libfaketime moves
/// `CLOCK_REALTIME` of the daemon only): the recording's record times do not jump, it replays
/// to the live results, and the results are those of a run without a jump. Two runs of the
/// demo differ cycle by cycle in the flange torque (the CAN frames' timing against the blocks
/// decides which torque sample a cycle gets), so the torque-derived numbers are compared by
/// their median over the cycles after each jump; IMEPn, pmax and speed come from the blocks
/// alone and must be equal cycle by cycle.
#[test]
fn a_wall_clock_jump_leaves_the_results_unchanged() {
    assert!(
        Path::new(FAKETIME_LIB).exists(),
        "{FAKETIME_LIB} is missing: apt-get install faketime"
    );
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("faketime");
    std::fs::write(&spec, "+0\n").unwrap();
    // Returns the result lines, the recording's files, stderr and the cycles of the jumps.
    let run = |name: &str, jump: bool| -> (Vec<String>, Vec<PathBuf>, String, Vec<u64>) {
        let rec = dir.path().join(format!("rec-{name}"));
        let live = dir.path().join(format!("{name}.jsonl"));
        let spec_s = spec.to_str().unwrap();
        let envs: Vec<(&str, &str)> = if jump {
            vec![
                ("LD_PRELOAD", FAKETIME_LIB),
                ("FAKETIME_TIMESTAMP_FILE", spec_s),
                ("FAKETIME_NO_CACHE", "1"),
                ("FAKETIME_DONT_FAKE_MONOTONIC", "1"),
            ]
        } else {
            vec![]
        };
        let demo = Demo::start(
            &[
                "--record-dir",
                rec.to_str().unwrap(),
                "--results",
                live.to_str().unwrap(),
                "--duration-s",
                "6",
            ],
            &envs,
        );
        let mut jumps = Vec::new();
        if jump {
            // The spec is replaced by a rename, so libfaketime never reads a half-written one.
            let set = |offset: &str| {
                let tmp = dir.path().join("faketime.new");
                std::fs::write(&tmp, format!("{offset}\n")).unwrap();
                std::fs::rename(&tmp, &spec).unwrap();
            };
            for (cycle, offset) in [(30, "+3600"), (63, "+0")] {
                let mut latest = 0;
                wait_for("the cycle of the jump", Duration::from_secs(60), || {
                    latest = demo.status()["latest_cycle"].as_u64().unwrap_or(0);
                    latest >= cycle
                });
                set(offset);
                jumps.push(latest);
            }
        }
        let (code, e) = demo.wait();
        assert_eq!(code, Some(0), "{e}");
        (result_lines(&live), mcap_files(&rec), e, jumps)
    };
    let (plain, _, _, _) = run("plain", false);
    let (jumped, files, e, jumps) = run("jumped", true);
    println!(
        "{} cycles without a jump, {} with +1 h after cycle {} and -1 h after cycle {}",
        plain.len(),
        jumped.len(),
        jumps[0],
        jumps[1]
    );
    // One file (no rotation by a record time an hour on), whose record times span the run.
    assert_eq!(files.len(), 1, "{files:?}\n{e}");
    let back = read_back(&files[0]);
    let span_s = (back.last_t_ns - back.first_t_ns) as f64 / S;
    println!("the recording spans {span_s:.3} s of record time");
    assert!(span_s < 60.0, "record times span {span_s} s");
    let (code, replayed, re) = replay(&files[0]);
    assert_eq!(code, Some(0), "{re}");
    assert!(
        replayed == jumped,
        "the recording of the jumped run replays to other results"
    );
    let (a, b) = (values(&plain), values(&jumped));
    let n = a.len().min(b.len());
    assert!(n >= 90, "{n} cycles");
    for i in 0..n {
        assert_eq!(a[i]["cycle"], b[i]["cycle"]);
        for key in ["imep_net_bar", "pmax_bar", "speed_rpm"] {
            assert_eq!(a[i][key], b[i][key], "{key} of cycle {i}");
        }
    }
    let end = n as u64;
    for (from, to) in [(5, jumps[0]), (jumps[0] + 3, jumps[1]), (jumps[1] + 3, end)] {
        for key in ["bmep_bar", "fmep_bar"] {
            let (ma, mb) = (median(&a, key, from, to), median(&b, key, from, to));
            println!(
                "median {key} of cycles {from}..{to}: {ma:.4} without, {mb:.4} with the jumps"
            );
            assert!(
                (ma - mb).abs() < 0.05,
                "{key} over cycles {from}..{to}: {ma} without the jump, {mb} with it"
            );
        }
    }
}
