//! Helpers shared by the integration tests: running the `frictiond` binary, and a core over
//! records. Each test file that uses them says `mod common;`; not every file uses every
//! helper.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

/// An example's binary: the examples are built next to the test binaries (`cargo test`
/// builds them).
pub fn example(name: &str) -> std::path::PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .join("examples")
        .join(name);
    assert!(
        path.exists(),
        "{} is not built: cargo test builds the examples",
        path.display()
    );
    path
}

/// A shipped config (its text and its file name under `config/`) with the shipped DBC and
/// `sets` as `--set` would give them.
pub fn shipped_config(toml: &str, name: &str, sets: &[&str]) -> frictiond::config::Config {
    let dbc = [frictiond::config::DbcSource {
        name: "frictiond.dbc".into(),
        origin: "config/frictiond.dbc".into(),
        text: include_str!("../../config/frictiond.dbc").into(),
    }];
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    frictiond::config::Config::from_toml_str_with_dbc(toml, Path::new(name), &sets, &dbc).unwrap()
}

/// Every result of a core built from `config` fed `records`, the last cycles flushed.
pub fn core_results(
    config: &frictiond::config::Config,
    records: &[frictiond::record::Record],
) -> Vec<frictiond::result::CycleResult> {
    let mut core = frictiond::core::Core::new(&config.core).unwrap();
    let mut out = Vec::new();
    for r in records {
        core.push(r, &mut out);
    }
    core.finish(&mut out);
    out
}

/// The binary under test.
pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_frictiond")
}

/// Runs the binary under test with `args` in the package folder (where the shipped configs
/// are) and returns its output.
pub fn frictiond(args: &[&str]) -> std::process::Output {
    Command::new(bin())
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the frictiond binary runs")
}

/// Runs `python3` with `args` and returns its stdout; panics with its stderr when it fails,
/// naming the packages it `needs` (tests/all.sh installs them).
pub fn python3(args: &[&std::ffi::OsStr], needs: &str) -> Vec<u8> {
    let out = Command::new("python3")
        .args(args)
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run python3 ({e}): the test needs python3 with {needs}")
        });
    assert!(
        out.status.success(),
        "python3 {args:?} failed (it needs {needs}; tests/all.sh installs them): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// Spawns `cmd` (a `frictiond` command with its HTTP server on `127.0.0.1:0`) with stderr
/// piped and collected on a thread, and waits up to `timeout` for the `http: listening on`
/// line, and, when given, for a later or the same line containing `ready`. Returns the child,
/// the address it listens on and the thread that ends with every stderr line. Kills the child
/// and panics with its stderr when it does not come up.
pub fn spawn_with_http(
    mut cmd: Command,
    ready: Option<&str>,
    timeout: Duration,
) -> (Child, SocketAddr, JoinHandle<Vec<String>>) {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    let ready = ready.map(str::to_string);
    let lines = std::thread::spawn(move || {
        let mut all = Vec::new();
        let mut url = None;
        let mut is_ready = ready.is_none();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(u) = line.strip_prefix("http: listening on ") {
                url = Some(u.to_string());
            }
            if ready.as_deref().is_some_and(|r| line.contains(r)) {
                is_ready = true;
            }
            if is_ready {
                if let Some(u) = url.take() {
                    let _ = tx.send(u);
                }
            }
            all.push(line);
        }
        all
    });
    let url = match rx.recv_timeout(timeout) {
        Ok(url) => url,
        Err(_) => {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "{cmd:?} did not come up:\n{}",
                lines.join().unwrap().join("\n")
            );
        }
    };
    let addr = url
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .parse()
        .unwrap_or_else(|e| panic!("{url}: not an address: {e}"));
    (child, addr, lines)
}

/// `frictiond replay FILE --results -`: the replayed results as bytes (panics on failure).
pub fn replay_results(file: &Path) -> Vec<u8> {
    let out = Command::new(bin())
        .args(["replay", file.to_str().unwrap(), "--results", "-"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "replay {}: {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// A GET over HTTP/1.0 (the whole body, no chunks): the status code and the body.
pub fn http_get(addr: SocketAddr, path: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut response = String::new();
    s.read_to_string(&mut response).unwrap();
    let (head, body) = response.split_once("\r\n\r\n").unwrap();
    let code = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (code, body.to_string())
}
