//! The SocketCAN transport on a real kernel: this test boots a Debian kernel under qemu
//! (`tests/vcan/guest.sh`), runs this same binary with `--guest` inside it on vcan0 and
//! vcanfd0, and asserts on what the guest reported.
//!
//! This is a `harness = false` test: run by `cargo test` (no arguments) it is the host half;
//! with `--guest` it is the guest half, which refuses to run outside the guest
//! (`FRICTIOND_GUEST=1`, set by the harness) instead of skipping. One boot runs every check.
//! Waits are bounded by a patience that fails loudly; nothing asserts on wall-clock time.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use serde_json::{json, Value};

/// How far a kernel stamp on the daemon's host clock may lie outside the readings around it
/// (ns). The source shifts the kernel's `CLOCK_REALTIME` stamps by the wall clock's steps
/// against the step-free host clock, in whole milliseconds (`host_time_of_realtime_ns`), and in
/// the TCG guest the wall clock moves against the monotonic clock by milliseconds during a run
/// (a stamp 2.5 ms after its reading was seen), so a reading and a stamp can fall on either
/// side of a step of the shift.
const STAMP_SLACK_NS: i64 = 20_000_000;

/// The name under which this target reports its one test.
const TEST_NAME: &str = "vcan_transport_in_qemu_guest";

/// Frames `cansend` puts on the bus for the receive check: the cansend notation, the
/// interface, and the expected id, flags and data.
const CANSEND_CASES: &[(&str, &str, u32, u8, &str)] = &[
    ("vcan0", "123#DEADBEEF", 0x123, 0, "DEADBEEF"),
    ("vcan0", "12345678#0102", 0x1234_5678, FLAG_EXT, "0102"),
    ("vcan0", "456#R", 0x456, FLAG_RTR, ""),
    ("vcan0", "000#", 0x000, 0, ""),
    (
        "vcan0",
        "20000040#0000000000000000",
        0x40,
        FLAG_ERR,
        "0000000000000000",
    ),
    (
        "vcanfd0",
        "7FF##1112233445566778899AABBCC",
        0x7FF,
        FLAG_FD | FLAG_BRS,
        "112233445566778899AABBCC",
    ),
    (
        "vcanfd0",
        "1ABCDEF0##3",
        0x1ABC_DEF0,
        FLAG_EXT | FLAG_FD | FLAG_BRS | FLAG_ESI,
        "",
    ),
    ("vcanfd0", "321#0011", 0x321, 0, "0011"),
];

// The record's flag bits (crate::record::can_flag), spelled out for the constant table.
const FLAG_EXT: u8 = 1;
const FLAG_RTR: u8 = 2;
const FLAG_ERR: u8 = 4;
const FLAG_FD: u8 = 8;
const FLAG_BRS: u8 = 16;
const FLAG_ESI: u8 = 32;

/// Frames this process sends with `CanTx` for candump to see: interface, id, flags, data.
const TX_CASES: &[(&str, u32, u8, &str)] = &[
    ("vcan0", 0x100, 0, "0102030405060708"),
    ("vcan0", 0x1FFF_FFFF, FLAG_EXT, "AA"),
    ("vcan0", 0x200, FLAG_RTR, ""),
    ("vcan0", 0x0C4, FLAG_ERR, "0010000000000000"),
    ("vcanfd0", 0x300, FLAG_FD, "00112233445566778899AABBCCDDEEFF"),
    (
        "vcanfd0",
        0x0ABC_DEF0,
        FLAG_EXT | FLAG_FD | FLAG_BRS | FLAG_ESI,
        "5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A5A",
    ),
    ("vcanfd0", 0x301, 0, "01"),
];

/// Frames through CanTx → CanRx in the throughput check.
const THROUGHPUT_FRAMES: u64 = 20_000;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--guest") {
        if std::env::var("FRICTIOND_GUEST").as_deref() != Ok("1") {
            eprintln!(
                "error: `--guest` runs only inside the qemu guest of tests/vcan/guest.sh \
                 (FRICTIOND_GUEST=1 is not set); `cargo test --test vcan` runs it there"
            );
            return ExitCode::FAILURE;
        }
        return guest::run();
    }
    if args.iter().any(|a| a == "--list") {
        println!("{TEST_NAME}: test");
        return ExitCode::SUCCESS;
    }
    // Like libtest: a name filter that does not match this test runs nothing and says so.
    let filters: Vec<&String> = args.iter().filter(|a| !a.starts_with('-')).collect();
    if !filters.is_empty() && !filters.iter().any(|f| TEST_NAME.contains(f.as_str())) {
        println!("\nrunning 0 tests\n\ntest result: ok. 0 passed; 0 failed; 0 ignored; 0 measured; 1 filtered out\n");
        return ExitCode::SUCCESS;
    }
    println!("\nrunning 1 test");
    match host::run() {
        Ok(()) => {
            println!("test {TEST_NAME} ... ok\n\ntest result: ok. 1 passed; 0 failed; 0 ignored; 0 measured; 0 filtered out\n");
            ExitCode::SUCCESS
        }
        Err(message) => {
            eprintln!("\n---- {TEST_NAME} ----\n{message}\n");
            println!("test {TEST_NAME} ... FAILED\n\ntest result: FAILED. 0 passed; 1 failed; 0 ignored; 0 measured; 0 filtered out\n");
            ExitCode::FAILURE
        }
    }
}

fn hex(data: &[u8]) -> String {
    data.iter().map(|b| format!("{b:02X}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

/// The host half: boot the guest, then check its report.
mod host {
    use super::*;
    use std::process::Command;

    pub fn run() -> Result<(), String> {
        let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let exe = std::env::current_exe().map_err(|e| format!("current_exe: {e}"))?;
        // The test binary sits in TARGET/release/deps/.
        let target = exe
            .parent()
            .and_then(Path::parent)
            .and_then(Path::parent)
            .ok_or_else(|| format!("{} is not in TARGET/PROFILE/deps", exe.display()))?
            .to_path_buf();
        let out = target.join("vcan-guest").join("runs").join("transport");
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
        let status = Command::new("bash")
            .arg(repo.join("tests/vcan/guest.sh"))
            .arg(repo.join("tests/vcan/transport.sh"))
            .env("CARGO_TARGET_DIR", &target)
            .env("VCAN_GUEST_OUT", &out)
            .env("FRICTIOND_TEST_BIN", &exe)
            .status()
            .map_err(|e| format!("cannot run tests/vcan/guest.sh: {e}"))?;
        if !status.success() {
            return Err(format!(
                "tests/vcan/guest.sh failed ({status}); see its messages above and {}",
                out.display()
            ));
        }
        let report_path = out.join("transport.json");
        let text = std::fs::read_to_string(&report_path)
            .map_err(|e| format!("the guest wrote no report {}: {e}", report_path.display()))?;
        let report: Value = serde_json::from_str(&text)
            .map_err(|e| format!("{}: not JSON: {e}", report_path.display()))?;
        let boot_s = boot_seconds(&out);
        let result = std::panic::catch_unwind(|| check(&report));
        println!(
            "vcan: boot {} s; CanTx→CanRx {} frames at {:.0} frames/s ({} s) under TCG",
            boot_s.map_or("?".to_string(), |s| format!("{s:.1}")),
            report["throughput"]["received"],
            report["throughput"]["frames_per_s"]
                .as_f64()
                .unwrap_or(f64::NAN),
            report["throughput"]["seconds"],
        );
        result.map_err(|_| {
            format!(
                "the guest's report {} fails the checks above",
                report_path.display()
            )
        })
    }

    /// Seconds from qemu's start to the guest's first write on the output share.
    fn boot_seconds(out: &Path) -> Option<f64> {
        let started = std::fs::metadata(out.join("qemu-started"))
            .ok()?
            .modified()
            .ok()?;
        let booted = std::fs::metadata(out.join("booted"))
            .ok()?
            .modified()
            .ok()?;
        Some(booted.duration_since(started).ok()?.as_secs_f64())
    }

    fn frame_tuple(v: &Value) -> (String, u64, u64, String) {
        (
            v["interface"].as_str().unwrap_or("?").to_string(),
            v["id"].as_u64().unwrap(),
            v["flags"].as_u64().unwrap(),
            v["data"].as_str().unwrap().to_string(),
        )
    }

    fn check(r: &Value) {
        assert_eq!(
            r["kernel_can_available"],
            json!(true),
            "AF_CAN in the guest"
        );
        assert_eq!(r["vcan0_exists"], json!(true));
        assert_eq!(r["absent_interface_exists"], json!(false));

        // cansend → CanRx: every frame, with a kernel stamp inside the cansend call.
        let got = r["cansend_rx"].as_array().expect("cansend_rx");
        assert_eq!(got.len(), CANSEND_CASES.len());
        for (g, (iface, line, id, flags, data)) in got.iter().zip(CANSEND_CASES) {
            assert_eq!(
                frame_tuple(g),
                (
                    iface.to_string(),
                    u64::from(*id),
                    u64::from(*flags),
                    data.to_string()
                ),
                "cansend {iface} {line}"
            );
            let (t, before, after) = (
                g["t_ns"].as_i64().unwrap(),
                g["before_ns"].as_i64().unwrap(),
                g["after_ns"].as_i64().unwrap(),
            );
            assert!(
                before - STAMP_SLACK_NS <= t && t <= after + STAMP_SLACK_NS,
                "cansend {line}: kernel stamp {t} outside [{before}, {after}]"
            );
            assert_eq!(g["hw_t_ns"], Value::Null, "vcan has no hardware clock");
        }

        // CanTx → candump: what candump logged is what was sent.
        let dumped = r["candump"].as_array().expect("candump");
        let want: Vec<_> = TX_CASES
            .iter()
            .map(|(i, id, f, d)| (i.to_string(), u64::from(*id), u64::from(*f), d.to_string()))
            .collect();
        let got: Vec<_> = dumped.iter().map(frame_tuple).collect();
        assert_eq!(got, want, "candump -L of the frames CanTx sent");
        assert!(
            r["tx_fd_on_classic_mtu"]
                .as_str()
                .unwrap()
                .contains("MTU 72"),
            "{}",
            r["tx_fd_on_classic_mtu"]
        );

        // Error frames through run_can_source.
        let e = &r["error_frames"];
        assert_eq!(e["error_frames"], json!(3), "{e}");
        assert_eq!(e["bus_off"], json!(1), "{e}");
        assert_eq!(e["error_passive"], json!(1), "{e}");
        assert_eq!(e["error_warning"], json!(1), "{e}");

        // Link down and up, interface removed and back.
        for case in ["down_up", "removed"] {
            let l = &r["link"][case];
            let kinds: Vec<&str> = l["events"]
                .as_array()
                .unwrap()
                .iter()
                .map(|e| e["kind"].as_str().unwrap())
                .collect();
            assert_eq!(kinds, ["can_link_down", "can_link_up"], "{case}: {l}");
            assert_eq!(l["frame_after_up"], json!(true), "{case}: {l}");
            assert_eq!(
                (l["link_down"].as_u64(), l["link_up"].as_u64()),
                (Some(1), Some(1)),
                "{case}: {l}"
            );
        }
        let down = &r["link"]["down_up"];
        assert!(
            down["events"][0]["text"]
                .as_str()
                .unwrap()
                .contains("ENETDOWN"),
            "{down}"
        );
        assert!(
            down["tx_while_down"].as_str().unwrap().contains("vcan0"),
            "{down}"
        );
        assert_eq!(down["tx_after_up"], json!("ok"), "{down}");
        // The source backed off while the link was down (it only tries to open an interface
        // that is up), reopened once it came up, and lost none of the frames sent after that.
        assert!(down["reopen_attempts"].as_u64().unwrap() >= 1, "{down}");
        let up_text = down["events"][1]["text"].as_str().unwrap();
        let down_s: f64 = up_text
            .split("up again after ")
            .nth(1)
            .and_then(|t| t.split(' ').next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("{up_text}"));
        assert!(down_s >= 1.0, "{up_text}");
        assert_eq!(down["received_after_up"], down["sent_after_up"], "{down}");
        println!(
            "vcan0 down for {down_s:.1} s: the source reopened {} ms after `ip link set vcan0 up` ({} reopen attempt(s)); {} frames after it, none lost",
            down["up_after_ms"], down["reopen_attempts"], down["sent_after_up"].as_array().unwrap().len()
        );
        assert_eq!(
            down["queued_before_down"],
            json!(["7FC#00", "7FC#01", "7FC#02", "7FC#03"]),
            "frames queued when the link went down: {down}"
        );
        // Deleting an interface takes it down first: the socket sees ENETDOWN, then ENODEV;
        // the source says whether the interface is gone by the time it reports.
        let removed = &r["link"]["removed"];
        let text = removed["events"][0]["text"].as_str().unwrap();
        assert!(
            text.starts_with("vcangone0: ")
                && (text.contains("ENETDOWN") || text.contains("ENODEV")),
            "{removed}"
        );

        // 20,000 frames with zero loss, in order, and stamps that are real times.
        let t = &r["throughput"];
        assert_eq!(t["received"], json!(THROUGHPUT_FRAMES), "{t}");
        assert_eq!(t["in_order"], json!(true), "{t}");
        assert_eq!(t["rx_overflow"], json!(0), "{t}");
        assert!(
            t["min_latency_ns"].as_i64().unwrap() >= -STAMP_SLACK_NS,
            "a kernel stamp after its reading: {t}"
        );

        // A receiver too slow for its queue: the kernel's drop count accounts for every frame.
        let o = &r["overflow"];
        let (sent, received, dropped) = (
            o["sent"].as_u64().unwrap(),
            o["received"].as_u64().unwrap(),
            o["rx_overflow"].as_u64().unwrap(),
        );
        assert!(dropped > 0, "{o}");
        assert_eq!(received + dropped, sent, "{o}");
    }
}

/// The guest half: the checks on vcan0 and vcanfd0.
mod guest {
    use super::*;
    use std::process::{Command, Stdio};
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::sync::Arc;
    use std::time::{Duration, Instant};

    use frictiond::record::{CanFrame, Record};
    use frictiond::sources::can::{
        host_time_of_realtime_ns, interface_exists, kernel_can_available, run_can_source, CanPort,
        CanRx, CanSourceCounters, RxOptions,
    };
    use tokio::sync::mpsc;

    /// The wall clock now, put on the daemon's host clock the way the source puts the kernel's
    /// receive stamps on it (`CLOCK_REALTIME` shifted by its steps, whole milliseconds), so
    /// that a reading and a stamp compare without the REALTIME-MONOTONIC drift of the host
    /// clock (about 10 us in the TCG guest).
    fn wall_now_ns() -> i64 {
        let real = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as i64;
        host_time_of_realtime_ns(real)
    }

    /// How long a check waits for something that should come; a guard, not a measurement.
    const PATIENCE: Duration = Duration::from_secs(30);

    pub fn run() -> ExitCode {
        let out = PathBuf::from(std::env::var("GUEST_OUT").expect("GUEST_OUT"));
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("tokio runtime");
        let started = Instant::now();
        let report = rt.block_on(checks());
        let path = out.join("transport.json");
        std::fs::write(&path, serde_json::to_string_pretty(&report).unwrap())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        println!(
            "guest: all checks ran in {:.1} s; report {}",
            started.elapsed().as_secs_f64(),
            path.display()
        );
        ExitCode::SUCCESS
    }

    fn frame_json(f: &CanFrame) -> Value {
        json!({"interface": f.interface, "id": f.id, "flags": f.flags, "data": hex(&f.data),
               "t_ns": f.t_ns, "hw_t_ns": f.hw_t_ns})
    }

    fn frame(id: u32, flags: u8, data: &[u8]) -> CanFrame {
        CanFrame {
            interface: String::new(),
            id,
            flags,
            data: data.to_vec(),
            t_ns: 0,
            hw_t_ns: None,
        }
    }

    /// Runs a command to completion; panics with its output when it fails.
    async fn sh(args: &[&str]) {
        let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        let shown = args.join(" ");
        let output =
            tokio::task::spawn_blocking(move || Command::new(&args[0]).args(&args[1..]).output())
                .await
                .unwrap()
                .unwrap_or_else(|e| panic!("{shown}: {e}"));
        assert!(
            output.status.success(),
            "{shown}: {}{}",
            String::from_utf8_lossy(&output.stdout),
            String::from_utf8_lossy(&output.stderr)
        );
    }

    async fn recv(rx: &mut CanRx) -> CanFrame {
        tokio::time::timeout(PATIENCE, rx.recv())
            .await
            .expect("no frame arrived")
            .expect("receive failed")
    }

    async fn next<T>(rx: &mut mpsc::UnboundedReceiver<T>, what: &str) -> T {
        tokio::time::timeout(PATIENCE, rx.recv())
            .await
            .unwrap_or_else(|_| panic!("waited in vain for {what}"))
            .expect("channel closed")
    }

    async fn checks() -> Value {
        let mut report = json!({
            "kernel_can_available": kernel_can_available(),
            "vcan0_exists": interface_exists("vcan0"),
            "absent_interface_exists": interface_exists("vcan-absent"),
        });
        report["cansend_rx"] = cansend_rx().await;
        println!("guest: cansend → CanRx done");
        let (dumped, fd_on_classic) = candump_tx().await;
        report["candump"] = dumped;
        report["tx_fd_on_classic_mtu"] = json!(fd_on_classic);
        println!("guest: CanTx → candump done");
        let (errors, down_up) = source_errors_and_link().await;
        report["error_frames"] = errors;
        report["link"] = json!({"down_up": down_up, "removed": link_removed().await});
        println!("guest: error frames and link loss done");
        report["throughput"] = throughput().await;
        println!("guest: throughput done: {}", report["throughput"]);
        report["overflow"] = overflow().await;
        println!("guest: overflow done: {}", report["overflow"]);
        report
    }

    async fn cansend_rx() -> Value {
        let mut rx0 = CanPort::kernel("vcan0")
            .open_rx()
            .await
            .expect("open vcan0");
        let mut rxfd = CanPort::kernel("vcanfd0")
            .open_rx()
            .await
            .expect("open vcanfd0");
        let mut got = Vec::new();
        for (iface, line, ..) in CANSEND_CASES {
            let before = wall_now_ns();
            sh(&["cansend", iface, line]).await;
            let after = wall_now_ns();
            let rx = if *iface == "vcan0" {
                &mut rx0
            } else {
                &mut rxfd
            };
            let f = recv(rx).await;
            let mut v = frame_json(&f);
            v["before_ns"] = json!(before);
            v["after_ns"] = json!(after);
            got.push(v);
        }
        json!(got)
    }

    /// Starts `candump -L IFACE,0:0,#1FFFFFFF` (all frames, all error classes; `-e` does not
    /// go with `-L`) and returns its lines.
    fn candump(iface: &str) -> (std::process::Child, mpsc::UnboundedReceiver<String>) {
        let mut child = Command::new("candump")
            .args(["-L", &format!("{iface},0:0,#1FFFFFFF")])
            .stdout(Stdio::piped())
            .spawn()
            .expect("candump");
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::unbounded_channel();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
            {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        (child, rx)
    }

    async fn candump_tx() -> (Value, String) {
        let mut all = Vec::new();
        for iface in ["vcan0", "vcanfd0"] {
            let (mut child, mut lines) = candump(iface);
            let port = CanPort::kernel(iface);
            let mut tx = port.open_tx().await.expect("open_tx");
            // Probe until candump is bound and prints, so no test frame goes out before.
            let probe = frame(0x7FE, 0, &[0xAA]);
            'probe: loop {
                tx.send(&probe).await.unwrap();
                let deadline = tokio::time::sleep(Duration::from_millis(100));
                tokio::pin!(deadline);
                loop {
                    tokio::select! {
                        _ = &mut deadline => break,
                        line = next(&mut lines, "candump's probe line") => if line.contains("7FE#AA") { break 'probe },
                    }
                }
            }
            for (i, id, flags, data) in TX_CASES.iter().filter(|c| c.0 == iface) {
                assert_eq!(*i, iface);
                tx.send(&frame(*id, *flags, &unhex(data)))
                    .await
                    .unwrap_or_else(|e| panic!("send {id:X}: {e}"));
            }
            tx.send(&frame(0x7FD, 0, &[0xEE])).await.unwrap();
            let mut text = String::new();
            loop {
                let line = next(&mut lines, "candump's lines").await;
                if line.contains("7FD#EE") {
                    break;
                }
                if !line.contains("7FE#AA") {
                    text.push_str(&line);
                    text.push('\n');
                }
            }
            let _ = child.kill();
            let _ = child.wait();
            let frames = frictiond::sources::candump::parse(&text, Path::new("candump"))
                .unwrap_or_else(|e| panic!("candump output {text:?}: {e}"));
            all.extend(frames.iter().map(frame_json));
        }
        // An FD frame on an interface with the classic MTU is refused with a clear message.
        sh(&["ip", "link", "add", "dev", "vcan16", "type", "vcan"]).await;
        sh(&["ip", "link", "set", "vcan16", "mtu", "16", "up"]).await;
        let mut tx = CanPort::kernel("vcan16").open_tx().await.unwrap();
        let refused = tx
            .send(&frame(0x1, FLAG_FD, &[0; 12]))
            .await
            .expect_err("FD frame on MTU 16");
        sh(&["ip", "link", "del", "vcan16"]).await;
        (json!(all), refused.to_string())
    }

    /// A source loop on `iface` with its records on a channel.
    struct Source {
        counters: Arc<CanSourceCounters>,
        /// While set, the source's sink blocks (after setting `blocked`), so frames queue up
        /// in its socket.
        gate: Arc<AtomicBool>,
        blocked: Arc<AtomicBool>,
        records: mpsc::UnboundedReceiver<Record>,
        stop: tokio::sync::oneshot::Sender<()>,
        task: tokio::task::JoinHandle<Result<(), frictiond::sources::can::CanError>>,
    }

    impl Source {
        fn start(iface: &str) -> Self {
            let counters = Arc::new(CanSourceCounters::default());
            let (tx, records) = mpsc::unbounded_channel();
            let (stop, stop_rx) = tokio::sync::oneshot::channel::<()>();
            let gate = Arc::new(AtomicBool::new(false));
            let blocked = Arc::new(AtomicBool::new(false));
            let (g, b) = (gate.clone(), blocked.clone());
            let task = tokio::spawn(run_can_source(
                CanPort::kernel(iface),
                counters.clone(),
                move |r| {
                    while g.load(Ordering::Acquire) {
                        b.store(true, Ordering::Release);
                        std::thread::sleep(Duration::from_millis(1));
                    }
                    let _ = tx.send(r);
                },
                async move {
                    let _ = stop_rx.await;
                },
            ));
            Source {
                counters,
                gate,
                blocked,
                records,
                stop,
                task,
            }
        }

        /// Sends probes with cansend until the source passes one on.
        async fn wait_open(&mut self, iface: &str) {
            loop {
                sh(&["cansend", iface, "7FE#AA"]).await;
                if let Ok(r) =
                    tokio::time::timeout(Duration::from_millis(100), self.records.recv()).await
                {
                    match r.expect("source ended") {
                        Record::Can(f) if f.id == 0x7FE => return,
                        Record::Can(_) => {}
                        Record::Event(e) => panic!("unexpected event {e:?}"),
                        other => panic!("unexpected {other:?}"),
                    }
                }
            }
        }

        /// Receives until a data frame with `id`, returning the events and frames before it.
        async fn until_frame(&mut self, id: u32) -> (Vec<Value>, Vec<CanFrame>) {
            let (mut events, mut frames) = (Vec::new(), Vec::new());
            loop {
                match next(&mut self.records, "records from the source").await {
                    Record::Can(f) if f.id == id && f.flags == 0 => return (events, frames),
                    Record::Can(f) => frames.push(f),
                    Record::Event(e) => events.push(json!({"kind": e.kind, "text": e.text})),
                    other => panic!("unexpected {other:?}"),
                }
            }
        }

        /// Receives until an event, returning it and the frames before it.
        async fn until_event(&mut self) -> (Value, Vec<CanFrame>) {
            let mut frames = Vec::new();
            loop {
                match next(&mut self.records, "a link event").await {
                    Record::Event(e) => return (json!({"kind": e.kind, "text": e.text}), frames),
                    Record::Can(f) => frames.push(f),
                    other => panic!("unexpected record while waiting for an event: {other:?}"),
                }
            }
        }

        async fn next_event(&mut self) -> Value {
            loop {
                match next(&mut self.records, "a link event").await {
                    Record::Event(e) => return json!({"kind": e.kind, "text": e.text}),
                    Record::Can(f) if f.id == 0x7FE => {}
                    other => panic!("unexpected record while waiting for an event: {other:?}"),
                }
            }
        }

        async fn stop(self) -> Arc<CanSourceCounters> {
            self.stop.send(()).unwrap();
            tokio::time::timeout(PATIENCE, self.task)
                .await
                .expect("source did not stop")
                .unwrap()
                .expect("source failed");
            self.counters
        }
    }

    async fn source_errors_and_link() -> (Value, Value) {
        let mut source = Source::start("vcan0");
        source.wait_open("vcan0").await;
        // Bus-off; controller error-passive (rx); controller warning (tx) with counters.
        sh(&["cansend", "vcan0", "20000040#0000000000000000"]).await;
        sh(&["cansend", "vcan0", "20000004#0010000000000000"]).await;
        sh(&["cansend", "vcan0", "20000204#0008000000006000"]).await;
        sh(&["cansend", "vcan0", "7FD#01"]).await;
        let (events, frames) = source.until_frame(0x7FD).await;
        assert!(events.is_empty(), "{events:?}");
        assert_eq!(frames.len(), 3, "{frames:?}");
        let c = source.counters.snapshot();
        let errors = json!({"error_frames": c.error_frames, "bus_off": c.bus_off,
            "error_passive": c.error_passive, "error_warning": c.error_warning});

        // The interface goes down with frames still queued in the source's socket (its sink
        // is held), and comes back.
        let mut tx = CanPort::kernel("vcan0").open_tx().await.unwrap();
        source.gate.store(true, Ordering::Release);
        sh(&["cansend", "vcan0", "7FC#00"]).await;
        while !source.blocked.load(Ordering::Acquire) {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        for i in 1..=3u8 {
            tx.send(&frame(0x7FC, 0, &[i])).await.unwrap();
        }
        sh(&["ip", "link", "set", "vcan0", "down"]).await;
        source.gate.store(false, Ordering::Release);
        let (down, queued) = source.until_event().await;
        let queued_before_down: Vec<String> = queued
            .iter()
            .map(|f| format!("{:03X}#{}", f.id, hex(&f.data)))
            .collect();
        let tx_while_down = tx
            .send(&frame(0x1, 0, &[]))
            .await
            .expect_err("send while down")
            .to_string();
        // Down for a second: the source backs off (100, 200, 400, 800 ms) and tries to open
        // only once the interface is up.
        tokio::time::sleep(Duration::from_secs(1)).await;
        let up_at = Instant::now();
        sh(&["ip", "link", "set", "vcan0", "up"]).await;
        let up = source.next_event().await;
        let up_after_ms = up_at.elapsed().as_millis() as u64;
        // Every frame sent once the source is back arrives, in order.
        let mut sent_after_up = Vec::new();
        for i in 0..50u8 {
            tx.send(&frame(0x323, 0, &[i])).await.unwrap();
            sent_after_up.push(i);
        }
        sh(&["cansend", "vcan0", "321#CAFE"]).await;
        let (more, after_up) = source.until_frame(0x321).await;
        let received_after_up: Vec<u8> = after_up
            .iter()
            .filter(|f| f.id == 0x323)
            .map(|f| f.data[0])
            .collect();
        assert!(more.is_empty(), "{more:?}");
        let tx_after_up = match tx.send(&frame(0x322, 0, &[])).await {
            Ok(()) => "ok".to_string(),
            Err(e) => e.to_string(),
        };
        let counters = source.stop().await.snapshot();
        let link = json!({"events": [down, up], "frame_after_up": true, "tx_while_down": tx_while_down,
            "queued_before_down": queued_before_down,
            "tx_after_up": tx_after_up, "link_down": counters.link_down, "link_up": counters.link_up,
            "reopen_attempts": counters.reopen_attempts, "up_after_ms": up_after_ms,
            "sent_after_up": sent_after_up, "received_after_up": received_after_up});
        (errors, link)
    }

    async fn link_removed() -> Value {
        sh(&["ip", "link", "add", "dev", "vcangone0", "type", "vcan"]).await;
        sh(&["ip", "link", "set", "vcangone0", "up"]).await;
        let mut source = Source::start("vcangone0");
        source.wait_open("vcangone0").await;
        sh(&["ip", "link", "del", "vcangone0"]).await;
        let down = source.next_event().await;
        sh(&["ip", "link", "add", "dev", "vcangone0", "type", "vcan"]).await;
        sh(&["ip", "link", "set", "vcangone0", "up"]).await;
        let up = source.next_event().await;
        sh(&["cansend", "vcangone0", "321#CAFE"]).await;
        source.until_frame(0x321).await;
        let counters = source.stop().await.snapshot();
        sh(&["ip", "link", "del", "vcangone0"]).await;
        json!({"events": [down, up], "frame_after_up": true,
            "link_down": counters.link_down, "link_up": counters.link_up})
    }

    async fn throughput() -> Value {
        /// Frames in flight at most: the sender waits for the receiver like a consumer-paced
        /// producer, so the check measures the path and not the queue's size.
        const WINDOW: u64 = 1000;
        let port = CanPort::kernel("vcan0");
        let mut rx = port.open_rx().await.unwrap();
        let mut tx = port.open_tx().await.unwrap();
        let received = Arc::new(AtomicU64::new(0));
        let notify = Arc::new(tokio::sync::Notify::new());
        let started = Instant::now();
        let sender = {
            let (received, notify) = (received.clone(), notify.clone());
            tokio::spawn(async move {
                for i in 0..THROUGHPUT_FRAMES {
                    while i - received.load(Ordering::Acquire) >= WINDOW {
                        notify.notified().await;
                    }
                    tx.send(&frame(0x500, FLAG_EXT, &i.to_le_bytes()))
                        .await
                        .unwrap();
                }
            })
        };
        let (mut in_order, mut min_latency, mut max_latency) = (true, i64::MAX, i64::MIN);
        for i in 0..THROUGHPUT_FRAMES {
            let f = recv(&mut rx).await;
            let now = wall_now_ns();
            min_latency = min_latency.min(now - f.t_ns);
            max_latency = max_latency.max(now - f.t_ns);
            in_order &= f.id == 0x500 && f.data == i.to_le_bytes();
            received.store(i + 1, Ordering::Release);
            notify.notify_one();
        }
        let seconds = started.elapsed().as_secs_f64();
        sender.await.unwrap();
        json!({"received": THROUGHPUT_FRAMES, "in_order": in_order, "rx_overflow": rx.rx_overflow(),
            "seconds": (seconds * 1000.0).round() / 1000.0, "frames_per_s": (THROUGHPUT_FRAMES as f64 / seconds).round(),
            "min_latency_ns": min_latency, "max_latency_ns": max_latency})
    }

    async fn overflow() -> Value {
        const SENT: u64 = 300;
        let port = CanPort::kernel("vcan0");
        // The smallest buffer the kernel grants: a handful of frames.
        let mut rx = port
            .open_rx_with(&RxOptions {
                recv_buffer_bytes: 1,
            })
            .await
            .unwrap();
        let mut tx = port.open_tx().await.unwrap();
        for i in 0..SENT {
            tx.send(&frame(0x600, 0, &i.to_le_bytes())).await.unwrap();
        }
        // Drain what was queued; the queue is empty once nothing comes for a while.
        let mut received = 0;
        while let Ok(f) = tokio::time::timeout(Duration::from_millis(300), rx.recv()).await {
            assert_eq!(f.unwrap().id, 0x600);
            received += 1;
        }
        // A frame into the empty queue carries the socket's total drop count.
        tx.send(&frame(0x601, 0, &[])).await.unwrap();
        assert_eq!(recv(&mut rx).await.id, 0x601);
        json!({"sent": SENT, "received": received, "rx_overflow": rx.rx_overflow()})
    }
}
