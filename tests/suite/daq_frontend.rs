//! The DAQ front-end examples into `frictiond run`: `examples/daq_frontend.py` (on PyPI's
//! `iceoryx2`, which tests/all.sh installs) and `examples/daq_frontend.rs` (on the library's
//! publisher) each publish the shared measured trace as encoder and sample blocks over a real
//! iceoryx2 service, and the daemon's results equal those of `frictiond analyze` on the same
//! file byte for byte. Without python3 and its `iceoryx2` package the test fails and says so.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use super::common;

fn trace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/yanmar-l100v-fired-1800rpm-18nm.txt")
}

fn config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/yanmar-l100v.toml")
}

/// The encoder of the trace file, as `analyze` adapts the config to it.
const ENCODER: [&str; 6] = [
    "encoder.ppr=1800",
    "encoder.edges_per_pulse=1",
    "encoder.index_deg=180",
    "encoder.cam_deg=540",
    "encoder.phase=\"cam\"",
    "cycle.start_deg=-180",
];

/// `frictiond run` on `service` under `root`, up and subscribed, with its HTTP status.
fn start_run(
    root: &Path,
    service: &str,
    results: &Path,
) -> (Child, SocketAddr, std::thread::JoinHandle<Vec<String>>) {
    let mut cmd = Command::new(common::bin());
    cmd.arg("run").arg("--config").arg(config());
    for set in ENCODER {
        cmd.args(["--set", set]);
    }
    cmd.args([
        "--set",
        &format!("live.shm_root={:?}", root.display().to_string()),
    ])
    .args(["--set", &format!("live.shm_service={service:?}")])
    .args(["--set", "http.listen=\"127.0.0.1:0\""])
    .args(["--no-record", "--results"])
    .arg(results);
    common::spawn_with_http(cmd, Some("sources up"), Duration::from_secs(20))
}

/// Feeds `run` from `front_end` and returns the daemon's results and its log.
fn feed(dir: &Path, name: &str, front_end: &mut Command) -> (Vec<u8>, String) {
    let root = dir.join(format!("iceoryx2-{name}"));
    std::fs::create_dir_all(&root).unwrap();
    let service = format!("frictiond/test/daq-{name}/{}", std::process::id());
    let results = dir.join(format!("{name}.jsonl"));
    let (run, addr, log) = start_run(&root, &service, &results);
    // A failing check below must not leave the daemon running.
    let mut run = KillOnDrop(run);
    let out = front_end
        .args([
            "--csv",
            trace().to_str().unwrap(),
            "--speed-rpm",
            "1799.9",
            "--torque-nm",
            "18",
        ])
        .args([
            "--service",
            &service,
            "--root",
            root.to_str().unwrap(),
            "--rate",
            "0",
        ])
        .output()
        .unwrap_or_else(|e| panic!("the {name} front end does not start ({e})"));
    assert!(
        out.status.success(),
        "the {name} front end failed (python3 needs `pip install iceoryx2==0.10.0`):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Every block has reached the daemon before it stops as under systemd (the last cycle is
    // completed at the stop).
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let (code, body) = common::http_get(addr, "/api/v1/status");
        let status: serde_json::Value = serde_json::from_str(&body).unwrap_or_default();
        if code == 200 && status["run"]["shm"]["blocks"].as_u64() == Some(240) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "{name}: the daemon did not get the 240 blocks: {body}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let status = Command::new("kill")
        .args(["-TERM", &run.0.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    assert!(run.0.wait().unwrap().success());
    let log = log.join().unwrap().join("\n");
    (std::fs::read(&results).unwrap(), log)
}

/// A child process that is killed when the test lets go of it.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn python_and_rust_front_ends_give_what_analyze_gives() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let analyzed = d.join("analyze.jsonl");
    let out = common::frictiond(&[
        "analyze",
        "--config",
        config().to_str().unwrap(),
        "--csv",
        trace().to_str().unwrap(),
        "--results",
        analyzed.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want = std::fs::read(&analyzed).unwrap();
    assert_eq!(want.iter().filter(|&&c| c == b'\n').count(), 60);

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/daq_frontend.py");
    for (name, mut cmd) in [
        ("python", {
            let mut c = Command::new("python3");
            c.arg(&script);
            c
        }),
        ("rust", Command::new(common::example("daq_frontend"))),
    ] {
        let (got, log) = feed(d, name, &mut cmd);
        assert!(
            log.contains("240 blocks, 0 bad, 0 version mismatches, 0 gaps"),
            "{name}: {log}"
        );
        assert!(
            got == want,
            "{name}: the daemon's results differ from analyze's:\n{log}"
        );
    }
}
