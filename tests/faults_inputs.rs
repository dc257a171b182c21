//! Input faults end to end, through the live path (`frictiond demo`, and `frictiond run` with
//! `frictiond sim` as two processes): encoder pulses lost or doubled, a thermocouple open
//! circuit, and the iceoryx2 publisher (the DAQ front end) killed and started again. Each shows
//! that the daemon keeps running, flags the affected cycles, reports the fault in its counters
//! and alarms, and computes the clean values again afterwards.
//!
//! The CAN interface going down and up needs a kernel with SocketCAN and is checked in the qemu
//! guest (`tests/vcan.rs`, `tests/vcan_daemon.rs`).

mod common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde_json::Value;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_frictiond")
}

/// A GET with `Connection: close`: the body when the status is 200.
fn get(addr: SocketAddr, path: &str) -> Option<String> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut response = Vec::new();
    s.read_to_end(&mut response).ok()?;
    let response = String::from_utf8_lossy(&response).to_string();
    let (head, body) = response.split_once("\r\n\r\n")?;
    (head.split_whitespace().nth(1)? == "200").then(|| body.to_string())
}

/// A live process whose stderr is collected on a thread, with the HTTP address it printed.
struct Live {
    child: Child,
    addr: SocketAddr,
    lines: JoinHandle<Vec<String>>,
}

/// Starts `frictiond ARGS` with the HTTP server on a free loopback port; waits for its address
/// and, when given, for a stderr line containing `ready`.
fn start(args: &[String], ready: Option<&str>) -> Live {
    let mut cmd = Command::new(bin());
    cmd.args(args)
        .args(["--set", "http.listen=\"127.0.0.1:0\""]);
    let (child, addr, lines) = common::spawn_with_http(cmd, ready, Duration::from_secs(120));
    Live { child, addr, lines }
}

impl Live {
    /// Polls `/api/v1/status` every 100 ms until the process ends (or `until` passes); returns
    /// every status read.
    fn poll_status(&mut self, until: Option<Instant>) -> Vec<Value> {
        let mut seen = Vec::new();
        loop {
            if self.child.try_wait().unwrap().is_some() || until.is_some_and(|t| Instant::now() > t)
            {
                return seen;
            }
            if let Some(body) = get(self.addr, "/api/v1/status") {
                if let Ok(v) = serde_json::from_str::<Value>(&body) {
                    seen.push(v);
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Waits for the process to end by itself; asserts success; returns its stderr lines.
    fn finish(mut self) -> Vec<String> {
        let status = self.child.wait().unwrap();
        let lines = self.lines.join().unwrap();
        assert!(status.success(), "{status}:\n{}", lines.join("\n"));
        lines
    }

    /// SIGTERM, as systemd stops the daemon; asserts a clean exit.
    fn terminate(self) -> Vec<String> {
        // SAFETY: a plain signal to our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        self.finish()
    }
}

fn read_results(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn flags(r: &Value) -> Vec<&str> {
    r["flags"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect()
}

fn alarm_codes(status: &Value) -> Vec<String> {
    status["alarms"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|x| x["code"].as_str().unwrap().to_string())
                .collect()
        })
        .unwrap_or_default()
}

fn s(args: &[&str]) -> Vec<String> {
    args.iter().map(|a| a.to_string()).collect()
}

/// The per-cycle values that come from the sample blocks (everything but the record times, the
/// rolling statistics, which leave invalid cycles out, and the temperatures, which come over
/// CAN at their own pace).
fn block_values(r: &Value) -> Value {
    let mut r = r.clone();
    let o = r.as_object_mut().unwrap();
    // The slow channels' coverage, like their values, follows the CAN frames' live timing.
    for key in ["t_end_ns", "stats", "temperatures_c", "slow"] {
        o.remove(key);
    }
    r
}

/// The largest difference between two JSON values of the same shape (numbers compared, every
/// other value must be equal); `None` when the shapes or non-numbers differ.
fn max_diff(a: &Value, b: &Value) -> Option<f64> {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => Some((x.as_f64()? - y.as_f64()?).abs()),
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .try_fold(0.0f64, |m, (x, y)| Some(m.max(max_diff(x, y)?))),
        (Value::Object(x), Value::Object(y)) if x.len() == y.len() => x
            .iter()
            .try_fold(0.0f64, |m, (k, v)| Some(m.max(max_diff(v, y.get(k)?)?))),
        _ => (a == b).then_some(0.0),
    }
}

fn temp_dir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

/// A demo run of `seconds` with `sets`, polled over HTTP; its results and statuses.
fn demo_run(
    dir: &Path,
    name: &str,
    seconds: f64,
    sets: &[&str],
) -> JoinHandle<(Vec<Value>, Vec<Value>, Vec<String>)> {
    let results = dir.join(format!("{name}.jsonl"));
    let mut args = s(&["demo", "--no-record", "--duration-s"]);
    args.push(seconds.to_string());
    args.push("--results".into());
    args.push(results.display().to_string());
    for set in sets {
        args.push("--set".into());
        args.push(set.to_string());
    }
    std::thread::spawn(move || {
        let mut live = start(&args, None);
        let statuses = live.poll_status(None);
        let lines = live.finish();
        (read_results(&results), statuses, lines)
    })
}

/// Torque per encoder edge in the sample blocks (not over CAN), so that every value the
/// comparison below looks at comes from the blocks and none depends on when a CAN frame
/// arrived.
const TORQUE_IN_BLOCKS: &str = "sim.torque_over_can=false";

#[test]
fn lost_and_doubled_encoder_pulses_flag_their_cycles_and_the_daemon_resynchronises() {
    let dir = temp_dir();
    let t0 = Instant::now();
    // Same seed; one edge lost in simulated cycle 10, one spurious edge in cycle 20; and a
    // third run that loses edges at random (about one revolution in 14).
    let clean = demo_run(dir.path(), "clean", 4.0, &[TORQUE_IN_BLOCKS]);
    let faulty = demo_run(
        dir.path(),
        "faulty",
        4.0,
        &[
            TORQUE_IN_BLOCKS,
            "sim.missing_edges=[[10, 100]]",
            "sim.extra_edges=[[20, 1000]]",
        ],
    );
    let random = demo_run(
        dir.path(),
        "random",
        4.0,
        &[TORQUE_IN_BLOCKS, "sim.missing_edge_probability=0.0001"],
    );
    let (clean, _, _) = clean.join().unwrap();
    let (faulty, statuses, lines) = faulty.join().unwrap();
    let (random, _, random_lines) = random.join().unwrap();
    println!("three demos of 4 s in {:?}", t0.elapsed());

    // The clean run is clean.
    assert!(clean.len() >= 40, "{} clean cycles", clean.len());
    for r in &clean {
        assert!(r["valid"].as_bool().unwrap(), "clean run: {r}");
    }

    // The faulty run: the cycles whose windows hold the faulted revolutions are invalid, with
    // encoder_fault and their dependent numbers null.
    assert_eq!(faulty.len(), clean.len(), "the same cycles in both runs");
    let invalid: Vec<u64> = faulty
        .iter()
        .filter(|r| !r["valid"].as_bool().unwrap())
        .map(|r| r["cycle"].as_u64().unwrap())
        .collect();
    println!("invalid cycles of the faulty run: {invalid:?}");
    for r in faulty.iter().filter(|r| !r["valid"].as_bool().unwrap()) {
        assert_eq!(flags(r), ["encoder_fault"], "{r}");
    }
    for fault in [10u64, 20] {
        let near: Vec<u64> = invalid
            .iter()
            .copied()
            .filter(|&c| c + 1 >= fault && c <= fault)
            .collect();
        assert!(
            !near.is_empty(),
            "no flagged cycle for the fault in cycle {fault}"
        );
    }
    assert!(
        invalid.iter().all(|&c| c == 9 || c == 10 || c == 19 || c == 20),
        "a fault reached beyond its cycle and the one before (whose cylinders' windows reach into it): {invalid:?}"
    );

    // Every other cycle equals the clean run's: bit for bit, except the first one after each
    // fault, whose zero-phase filter margin reaches back into the faulted revolution.
    let mut bitwise = 0;
    let mut worst_after_fault = 0.0f64;
    for (a, b) in clean.iter().zip(&faulty) {
        let c = a["cycle"].as_u64().unwrap();
        assert_eq!(c, b["cycle"].as_u64().unwrap());
        if invalid.contains(&c) {
            continue;
        }
        let (x, y) = (block_values(a), block_values(b));
        if x == y {
            bitwise += 1;
            continue;
        }
        let d = max_diff(&x, &y).unwrap_or_else(|| panic!("cycle {c}: {x}\n{y}"));
        assert!(
            invalid.contains(&(c - 1)),
            "cycle {c} differs from the clean run by {d:e} and is not next to a fault"
        );
        assert!(d < 1e-8, "cycle {c} next to a fault differs by {d:e}");
        worst_after_fault = worst_after_fault.max(d);
    }
    println!(
        "{bitwise} of {} valid cycles equal the clean run bit for bit; the others (the first after a fault) within {worst_after_fault:e}",
        clean.len() - invalid.len()
    );

    // The counters and the operator's alarm.
    let last = statuses.last().expect("a status while the demo ran");
    let angle = &last["run"]["counters"]["angle"];
    assert_eq!(angle["faulty_revolutions"], 2, "{angle}");
    assert_eq!(
        last["run"]["counters"]["invalid_cycles"].as_u64().unwrap() as usize,
        invalid.len(),
        "{last}"
    );
    assert!(
        statuses
            .iter()
            .any(|s| alarm_codes(s).iter().any(|c| c == "encoder_fault")),
        "the encoder_fault alarm never showed"
    );
    let summary = lines.join("\n");
    assert!(
        summary.contains("2 revolutions with missing or extra edges"),
        "{summary}"
    );

    // Random losses: no panic, every invalid cycle says why, and the counters agree.
    // The summary at the end counts them all (a status read may miss the last cycles).
    let random_summary = random_lines.join("\n");
    let faulty_revs: u64 = random_summary
        .split(" revolutions with missing or extra edges")
        .next()
        .and_then(|head| head.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count of faulty revolutions:\n{random_summary}"));
    let random_invalid = random
        .iter()
        .filter(|r| !r["valid"].as_bool().unwrap())
        .inspect(|r| assert_eq!(flags(r), ["encoder_fault"], "{r}"))
        .count();
    println!(
        "random losses: {faulty_revs} faulty revolutions, {random_invalid} of {} cycles invalid",
        random.len()
    );
    assert!(faulty_revs >= 1, "no edge was lost at random");
    assert!(random_invalid >= 1 && random_invalid as u64 <= 2 * faulty_revs + 1);
    assert!(random.len() >= 40);
}

#[test]
fn an_open_thermocouple_is_flagged_not_averaged_and_its_values_return() {
    let dir = temp_dir();
    let t0 = Instant::now();
    let open = "sim.open_thermocouples=[{channel = \"oil_supply\", from_s = 1.5, to_s = 3.0}]";
    // Live: the demo's thermocouples reach the core as DBC-encoded CAN frames (the torque
    // comes in the blocks, so that a CAN frame delayed by a loaded machine cannot make a cycle
    // outside the open circuit invalid).
    let live = demo_run(dir.path(), "live", 5.0, &[open, TORQUE_IN_BLOCKS]);

    // In process (`demo --fast`), the same run without and with the open circuit, compared.
    let fast = |name: &str, sets: &[&str]| {
        let results = dir.path().join(format!("{name}.jsonl"));
        let mut cmd = Command::new(bin());
        cmd.args(["demo", "--fast", "--no-record", "--duration-s", "5"])
            .arg("--results")
            .arg(&results);
        for set in sets {
            cmd.args(["--set", set]);
        }
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        read_results(&results)
    };
    let clean = fast("fast-clean", &[]);
    let broken = fast("fast-open", &[open]);
    let (live, statuses, lines) = live.join().unwrap();
    println!("live demo and two fast demos in {:?}", t0.elapsed());

    for (what, results) in [("live", &live), ("in process", &broken)] {
        let flagged: Vec<&Value> = results
            .iter()
            .filter(|r| flags(r).contains(&"out_of_range"))
            .collect();
        let numbers: Vec<u64> = flagged
            .iter()
            .map(|r| r["cycle"].as_u64().unwrap())
            .collect();
        println!("{what}: cycles flagged out_of_range: {numbers:?}");
        // 1.5 s at 2000 rpm is 25 cycles; each edge of the window flags one more.
        assert!(
            (22..=28).contains(&flagged.len()),
            "{what}: {} flagged cycles",
            flagged.len()
        );
        assert!(
            numbers.windows(2).all(|w| w[1] == w[0] + 1),
            "{what}: flagged cycles not one stretch: {numbers:?}"
        );
        let mut dropouts = 0;
        for r in &flagged {
            assert!(!r["valid"].as_bool().unwrap(), "{what}: {r}");
            // FMEP, torque and IMEP are still computed.
            for key in ["imep_net_bar", "torque_nm", "bmep_bar", "fmep_bar"] {
                assert!(r[key].is_f64(), "{what}: {key} of a flagged cycle: {r}");
            }
            let f = flags(r);
            assert!(
                f.iter()
                    .all(|f| *f == "out_of_range" || *f == "sensor_dropout"),
                "{what}: {r}"
            );
            if f.contains(&"sensor_dropout") {
                dropouts += 1;
                // A cycle that only the open circuit covers has no oil temperature at all.
                assert!(
                    r["temperatures_c"].get("oil_supply").is_none(),
                    "{what}: {r}"
                );
            }
            // The other thermocouple goes on.
            let coolant = r["temperatures_c"]["coolant_out"].as_f64().unwrap();
            assert!((coolant - 90.0).abs() < 0.5, "{what}: {r}");
        }
        assert!(dropouts + 2 >= flagged.len(), "{what}: {dropouts} dropouts");
        // No cycle carries the burnout reading, or an average with it, as a temperature.
        for r in results.iter() {
            if let Some(t) = r["temperatures_c"]["oil_supply"].as_f64() {
                assert!(
                    (t - 90.0).abs() < 0.5,
                    "{what}: implausible oil_supply: {r}"
                );
            }
        }
        // After the circuit closes, the values return.
        let last_flagged = results
            .iter()
            .rposition(|r| flags(r).contains(&"out_of_range"))
            .unwrap();
        let after = &results[last_flagged + 1..];
        assert!(after.len() >= 20, "{what}: {} cycles after", after.len());
        for r in after {
            assert!(r["valid"].as_bool().unwrap(), "{what}: {r}");
            assert!(r["temperatures_c"]["oil_supply"].is_f64(), "{what}: {r}");
        }
    }

    // In process, every cycle before and after the open circuit is the clean run's, bit for
    // bit (the rolling statistics aside, which leave the invalid cycles out).
    assert_eq!(clean.len(), broken.len());
    let mut same = 0;
    for (a, b) in clean.iter().zip(&broken) {
        if flags(b).is_empty() {
            let (mut x, mut y) = (a.clone(), b.clone());
            x.as_object_mut().unwrap().remove("stats");
            y.as_object_mut().unwrap().remove("stats");
            assert_eq!(x, y, "a cycle outside the open circuit differs");
            same += 1;
        } else {
            // Only the temperature and the validity differ.
            for key in [
                "imep_net_bar",
                "torque_nm",
                "fmep_bar",
                "speed_rpm",
                "cylinders",
            ] {
                assert_eq!(a[key], b[key], "{key}: {a}\n{b}");
            }
        }
    }
    println!(
        "in process: {same} of {} cycles equal the clean run",
        clean.len()
    );

    // Live: the counters and the operator's alarm.
    let last = statuses.last().expect("a status while the demo ran");
    let out_of_range = last["run"]["counters"]["can"]["out_of_range"]
        .as_u64()
        .unwrap();
    println!("live: {out_of_range} CAN frames out of range (10 Hz for 1.5 s)");
    assert!((13..=17).contains(&out_of_range), "{last}");
    let alarmed = statuses
        .iter()
        .filter(|s| alarm_codes(s).iter().any(|c| c == "sensor_dropout"))
        .count();
    println!(
        "live: the sensor_dropout alarm in {alarmed} of {} status reads",
        statuses.len()
    );
    assert!(alarmed >= 3, "the sensor dropout alarm never showed");
    let text = statuses
        .iter()
        .flat_map(|s| s["alarms"].as_array().cloned().unwrap_or_default())
        .find(|a| a["code"] == "sensor_dropout")
        .unwrap();
    assert!(
        text["text"].as_str().unwrap().contains("temperature"),
        "{text}"
    );
    assert!(
        !alarm_codes(statuses.last().unwrap())
            .iter()
            .any(|c| c == "sensor_dropout"),
        "the alarm stayed after the circuit closed"
    );
    let summary = lines.join("\n");
    assert!(
        summary.contains("CAN frames with a value out of range"),
        "{summary}"
    );
}

fn shm_sets(root: &Path, service: &str) -> Vec<String> {
    s(&[
        "--set",
        &format!("live.shm_root={:?}", root.display().to_string()),
        "--set",
        &format!("live.shm_service={service:?}"),
        "--set",
        TORQUE_IN_BLOCKS,
    ])
}

fn sim(root: &Path, service: &str, duration_s: Option<f64>) -> Child {
    let mut cmd = Command::new(bin());
    cmd.args(["sim", "--config", "config/demo.toml"])
        .args(shm_sets(root, service))
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    if let Some(d) = duration_s {
        cmd.args(["--duration-s", &d.to_string()]);
    }
    cmd.spawn().unwrap()
}

fn only_mcap(dir: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    files[0].clone()
}

#[test]
fn a_killed_daq_publisher_is_reported_and_a_new_one_is_taken_up() {
    let dir = temp_dir();
    let root = dir.path().join("iceoryx2");
    std::fs::create_dir_all(&root).unwrap();
    let service = format!("frictiond/faults-{}", std::process::id());
    let results = dir.path().join("live.jsonl");
    let summary = dir.path().join("summary.json");
    let rec = dir.path().join("rec");
    let mut args = s(&["run", "--config", "config/demo.toml"]);
    args.extend(shm_sets(&root, &service));
    args.extend(s(&[
        "--record-dir",
        rec.to_str().unwrap(),
        "--results",
        results.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
    ]));
    let mut daemon = start(&args, Some("sources up"));

    // The first DAQ front end publishes for about 3 s and is killed.
    let mut first = sim(&root, &service, None);
    let before = daemon.poll_status(Some(Instant::now() + Duration::from_secs(3)));
    // SAFETY: a plain signal to our own child.
    unsafe { libc::kill(first.id() as i32, libc::SIGKILL) };
    let killed_at = Instant::now();
    first.wait().unwrap();
    assert!(
        before.iter().any(|s| s["latest_cycle"].is_u64()),
        "no cycle before the kill"
    );

    // The outage: the daemon goes on and says so.
    let outage = daemon.poll_status(Some(Instant::now() + Duration::from_secs(4)));
    let seen = |code: &str| {
        outage
            .iter()
            .position(|s| alarm_codes(s).iter().any(|c| c == code))
    };
    let daq_lost = seen("daq_lost").expect("no daq_lost alarm after the kill");
    let no_cycles = seen("no_cycles").expect("no no_cycles alarm in the outage");
    println!(
        "alarms after the kill: daq_lost in status read {daq_lost}, no_cycles in read {no_cycles} (reads every 100 ms, the kill {:?} before the last)",
        killed_at.elapsed()
    );
    let mid = outage.last().unwrap();
    assert!(
        mid["run"]["shm"]["publisher_losses"].as_u64().unwrap() >= 1,
        "{mid}"
    );

    // A new front end starts from scratch (its sequence numbers and edge indexes from 0).
    let mut second = sim(&root, &service, Some(3.0));
    let after = daemon.poll_status(Some(Instant::now() + Duration::from_secs(3)));
    let status = second.wait().unwrap();
    assert!(status.success(), "the second sim: {status}");
    std::thread::sleep(Duration::from_millis(400));
    // The two cycles around the outage come first, then the new publisher's own.
    let before_outage = mid["latest_cycle"].as_u64().unwrap();
    let back = after
        .iter()
        .position(|s| {
            s["latest_cycle"]
                .as_u64()
                .is_some_and(|c| c >= before_outage + 3)
        })
        .expect("no new cycle from the second publisher");
    println!(
        "a cycle of the second publisher's own in status read {back} after it started (100 ms apart)"
    );
    let lines = daemon.terminate();
    let log = lines.join("\n");

    let s: Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    println!("shared memory: {}", s["shm"]);
    assert!(s["shm"]["publisher_losses"].as_u64().unwrap() >= 1, "{s}");
    assert_eq!(s["counters"]["angle"]["edge_restarts"], 1, "{s}");
    assert_eq!(s["shm"]["bad_blocks"], 0, "{s}");
    assert_eq!(s["dropped"], 0, "{s}");

    let live_text = std::fs::read(&results).unwrap();
    let live = read_results(&results);
    let valid: Vec<&Value> = live.iter().filter(|r| r["valid"] == true).collect();
    // Split at the largest gap in record time: the outage.
    let times: Vec<i64> = live
        .iter()
        .map(|r| r["t_end_ns"].as_i64().unwrap())
        .collect();
    let (gap_at, gap_ns) = times
        .windows(2)
        .enumerate()
        .map(|(i, w)| (i + 1, w[1] - w[0]))
        .max_by_key(|g| g.1)
        .unwrap();
    let (first_part, second_part) = live.split_at(gap_at);
    let valid_in = |part: &[Value]| part.iter().filter(|r| r["valid"] == true).count();
    let invalid: Vec<(u64, Vec<&str>)> = live
        .iter()
        .filter(|r| r["valid"] != true)
        .map(|r| (r["cycle"].as_u64().unwrap(), flags(r)))
        .collect();
    println!(
        "{} cycles: {} before the outage ({} valid), {} after ({} valid), gap {:.2} s; invalid: {invalid:?}",
        live.len(),
        first_part.len(),
        valid_in(first_part),
        second_part.len(),
        valid_in(second_part),
        gap_ns as f64 * 1e-9
    );
    assert!(
        gap_ns > 2_000_000_000,
        "no outage in the results: {gap_ns} ns"
    );
    assert!(valid_in(first_part) >= 30, "{log}");
    assert!(valid_in(second_part) >= 35, "{log}");
    // Cycles go on counting across the outage.
    let cycles: Vec<u64> = live.iter().map(|r| r["cycle"].as_u64().unwrap()).collect();
    assert!(cycles.windows(2).all(|w| w[1] == w[0] + 1), "{cycles:?}");
    // A cycle that spans the outage is flagged; none is valid with the outage inside it.
    assert!(valid.len() + 4 >= live.len(), "{invalid:?}");

    // The recording holds both parts and replays to the same bytes.
    let file = only_mcap(&rec);
    assert!(
        common::replay_results(&file) == live_text,
        "the replay of the daemon's recording differs from its live results"
    );
}
