//! The control endpoints of a running `frictiond demo`: refused without the token (401, and
//! nothing changes), off by default (403), and with the token: a mark becomes an operator
//! event in the recording, stop closes the file, start opens a new one. Also the page's
//! read-only endpoints (trend, traces, status with alarms) on the same run.

use crate::common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Child, Command};
use std::time::Duration;

use frictiond::record::Record;
use frictiond::recording::reader::{Item, Reader};
use serde_json::Value;

const TOKEN: &str = "0123456789abcdef-test-token";

/// One HTTP/1.1 request with `Connection: close`: the status code and the body.
fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: &str,
) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    let auth = token
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{auth}Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut response = Vec::new();
    s.read_to_end(&mut response).unwrap();
    let response = String::from_utf8_lossy(&response).to_string();
    let (head, body) = response.split_once("\r\n\r\n").unwrap();
    let code = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    // The JSON bodies here are small: axum sends them with a Content-Length, not in chunks.
    (code, body.to_string())
}

fn json(body: &str) -> Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{body}: {e}"))
}

/// Starts the demo with `sets`; returns it, its address and its stderr lines (on a thread).
fn demo(args: &[&str]) -> (Child, SocketAddr, std::thread::JoinHandle<Vec<String>>) {
    let mut cmd = Command::new(common::bin());
    cmd.arg("demo")
        .args(args)
        .args(["--set", "http.listen=127.0.0.1:0"]);
    common::spawn_with_http(cmd, None, Duration::from_secs(60))
}

fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    for _ in 0..3000 {
        if done() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    panic!("gave up waiting: {what}");
}

fn stop(mut child: Child, lines: std::thread::JoinHandle<Vec<String>>) -> Vec<String> {
    // SAFETY: a plain signal to our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = child.wait().unwrap();
    let lines = lines.join().unwrap();
    assert!(status.success(), "{}", lines.join("\n"));
    lines
}

fn mcap_files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    files
}

#[test]
fn control_needs_the_token_and_marks_stops_and_starts_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let token_file = dir.path().join("control.token");
    std::fs::write(&token_file, format!("{TOKEN}\n")).unwrap();
    let rec = dir.path().join("rec");
    let (child, addr, lines) = demo(&[
        "--record-dir",
        rec.to_str().unwrap(),
        "--set",
        "http.control.enabled=true",
        "--set",
        &format!("http.control.token_file=\"{}\"", token_file.display()),
        // Short operating points, so that the mark's point is there within a second.
        "--set",
        "points.cycles=10",
    ]);
    wait_for("a first cycle", || {
        request(addr, "GET", "/api/v1/latest", None, "").0 == 200
    });

    // Without the token, with a wrong one, or with another scheme: 401, and nothing happens.
    for (token, path) in [
        (None, "/api/v1/control/mark"),
        (Some("wrong-token-wrong-token"), "/api/v1/control/mark"),
        (Some(&TOKEN[1..]), "/api/v1/control/recording/stop"),
        (None, "/api/v1/control/recording/stop"),
        (None, "/api/v1/control/recording/start"),
    ] {
        let (code, body) = request(addr, "POST", path, token, r#"{"text":"must not appear"}"#);
        assert_eq!(code, 401, "{path} with {token:?}: {body}");
        assert!(json(&body)["error"].as_str().unwrap().contains("Bearer"));
    }
    // A read-only endpoint needs no token; a GET on a control endpoint is not allowed.
    assert_eq!(request(addr, "GET", "/api/v1/status", None, "").0, 200);
    assert_eq!(
        request(addr, "GET", "/api/v1/control/mark", Some(TOKEN), "").0,
        405
    );
    // Too large a body is refused before it is read; too long a text is refused.
    let big = format!(r#"{{"text":"{}"}}"#, "x".repeat(8000));
    assert_eq!(
        request(addr, "POST", "/api/v1/control/mark", Some(TOKEN), &big).0,
        413
    );
    let long = format!(r#"{{"text":"{}"}}"#, "x".repeat(201));
    assert_eq!(
        request(addr, "POST", "/api/v1/control/mark", Some(TOKEN), &long).0,
        400
    );
    assert_eq!(
        request(
            addr,
            "POST",
            "/api/v1/control/mark",
            Some(TOKEN),
            r#"{"txt":"typo"}"#
        )
        .0,
        400
    );

    let (code, body) = request(
        addr,
        "POST",
        "/api/v1/control/mark",
        Some(TOKEN),
        r#"{"text":"point 7: 2000 rpm, oil 90 C"}"#,
    );
    assert_eq!(code, 200, "{body}");
    let marked = json(&body);
    assert_eq!(marked["done"], "marked");
    assert!(marked["t_ns"].as_i64().unwrap() > 0);
    // The mark went through the core: its operating point is on /api/v1/points.
    wait_for("the marked operating point", || {
        json(&request(addr, "GET", "/api/v1/points", None, "").1)
            .as_array()
            .unwrap()
            .iter()
            .any(|p| {
                p["trigger"] == "mark"
                    && p["label"] == "point 7: 2000 rpm, oil 90 C"
                    && p["cycles"] == 10
            })
    });

    // Stop: the alarm says so and the file is closed; start: a new file.
    wait_for("the logger names its file", || {
        json(&request(addr, "GET", "/api/v1/status", None, "").1)["run"]["logger"]["file"]
            .is_string()
    });
    let (code, body) = request(
        addr,
        "POST",
        "/api/v1/control/recording/stop",
        Some(TOKEN),
        "",
    );
    assert_eq!(code, 200, "{body}");
    assert_eq!(json(&body)["done"], "recording_stopped");
    let (_, body) = request(
        addr,
        "POST",
        "/api/v1/control/recording/stop",
        Some(TOKEN),
        "",
    );
    assert_eq!(json(&body)["done"], "unchanged");
    wait_for("the alarm 'recording stopped'", || {
        let s = json(&request(addr, "GET", "/api/v1/status", None, "").1);
        s["alarms"]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a["code"] == "recording_stopped")
    });
    std::thread::sleep(Duration::from_millis(300));
    let (code, body) = request(
        addr,
        "POST",
        "/api/v1/control/recording/start",
        Some(TOKEN),
        "",
    );
    assert_eq!(code, 200, "{body}");
    assert_eq!(json(&body)["done"], "recording_started");
    wait_for("the new file is being written", || {
        let s = json(&request(addr, "GET", "/api/v1/status", None, "").1);
        s["run"]["logger"]["file"].is_string() && s["control"] == true
    });

    // The page's other read-only endpoints on the same run.
    wait_for("a trace of every cylinder", || {
        json(&request(addr, "GET", "/api/v1/traces", None, "").1)["traces"]
            .as_array()
            .unwrap()
            .len()
            == 4
    });
    let traces = json(&request(addr, "GET", "/api/v1/traces", None, "").1);
    for t in traces["traces"].as_array().unwrap() {
        let p = t["pressure_bar"].as_array().unwrap();
        assert_eq!(p.len(), t["volume_cm3"].as_array().unwrap().len());
        assert!(p.len() >= 700, "{} samples", p.len());
    }
    wait_for("a trend of more than ten cycles", || {
        json(&request(addr, "GET", "/api/v1/trend", None, "").1)["points"]
            .as_array()
            .unwrap()
            .len()
            > 10
    });
    let trend = json(&request(addr, "GET", "/api/v1/trend", None, "").1);
    let points = trend["points"].as_array().unwrap();
    assert!(points.len() > 10);
    assert!(points
        .windows(2)
        .all(|w| w[1]["cycle"].as_u64() > w[0]["cycle"].as_u64()));
    assert!(trend["steady"]["cycles"].as_u64().unwrap() > 0);
    let status = json(&request(addr, "GET", "/api/v1/status", None, "").1);
    assert!(status["disk"]["free_bytes"].as_u64().unwrap() > 0);

    let lines = stop(child, lines);
    assert!(
        lines.iter().any(|l| l.contains("control endpoints on")),
        "{}",
        lines.join("\n")
    );
    // Two files: up to the stop, and from the start on. The one mark is in the first, with
    // its text; the refused requests left nothing.
    let files = mcap_files(&rec);
    assert_eq!(files.len(), 2, "{files:?}");
    let events: Vec<_> = files
        .iter()
        .flat_map(|f| Reader::open(f))
        .filter_map(|item| match item.unwrap() {
            // The daemon's own events (a DAQ publisher connecting) come whenever they happen.
            Item::Raw {
                record: Record::Event(e),
                ..
            } if e.kind == "mark" => Some(e),
            _ => None,
        })
        .collect();
    // Other events (a shared-memory publisher connecting, say) are no concern here.
    assert_eq!(events.len(), 1, "{events:?}");
    assert_eq!(events[0].kind, "mark");
    assert_eq!(events[0].text, "point 7: 2000 rpm, oil 90 C");
    assert_eq!(events[0].t_ns, marked["t_ns"].as_i64().unwrap());
}

#[test]
fn control_is_off_by_default_and_a_bad_token_file_is_a_config_error() {
    let (child, addr, lines) = demo(&["--no-record", "--duration-s", "30"]);
    let (code, body) = request(addr, "POST", "/api/v1/control/mark", Some(TOKEN), "{}");
    assert_eq!(code, 403, "{body}");
    assert!(body.contains("http.control.enabled = false"), "{body}");
    let status = json(&request(addr, "GET", "/api/v1/status", None, "").1);
    assert_eq!(status["control"], false);
    stop(child, lines);

    let dir = tempfile::tempdir().unwrap();
    let short = dir.path().join("short.token");
    std::fs::write(&short, "abc\n").unwrap();
    for (file, says) in [
        (short.display().to_string(), "the token has 3 characters"),
        ("/nonexistent/frictiond.token".to_string(), "cannot read it"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_frictiond"))
            .args(["demo", "--no-record", "--duration-s", "1"])
            .args(["--set", "http.control.enabled=true"])
            .args(["--set", &format!("http.control.token_file=\"{file}\"")])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains("http.control.token_file") && err.contains(says),
            "{err}"
        );
    }
}
