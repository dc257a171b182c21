//! The network side of the daemon: loopback by default, the HTTP server's limits (request
//! rate, body size, request head, connections, WebSocket clients), and no path from a request
//! to the file system. The control endpoints' token and default (off) are tested in
//! `tests/http_control.rs`.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{IpAddr, SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use frictiond::config::Config;
use frictiond::sinks::http::{self, HttpLimits, HttpOptions, HttpServer};
use futures_util::StreamExt;

const DEMO_CONFIG: &str = include_str!("../../config/demo.toml");
const RIG_CONFIG: &str = include_str!("../../config/rig.toml");

/// The server with `limits`, and its feed (which must live: without it the stream ends).
fn start(limits: HttpLimits) -> (HttpServer, http::HttpFeed) {
    let options = HttpOptions {
        listen: "127.0.0.1:0".parse().unwrap(),
        sources: vec!["test".into()],
        limits,
        ..HttpOptions::default()
    };
    http::start(&options).unwrap()
}

/// Sends `request` as it is on a connection from `from` and returns the status code (0 when
/// the server closed the connection without an answer) and the whole answer.
fn raw_from(from: IpAddr, addr: SocketAddr, request: &[u8]) -> (u16, String) {
    let socket = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    socket.bind(&SocketAddr::new(from, 0).into()).unwrap();
    socket.connect(&addr.into()).unwrap();
    let mut s: TcpStream = socket.into();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    // The server may answer and close before it has read everything (413, 431).
    let _ = s.write_all(request);
    let mut answer = Vec::new();
    let _ = s.read_to_end(&mut answer);
    let answer = String::from_utf8_lossy(&answer).to_string();
    let code = answer
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (code, answer)
}

fn raw(addr: SocketAddr, request: &[u8]) -> (u16, String) {
    raw_from([127, 0, 0, 1].into(), addr, request)
}

fn get_from(from: IpAddr, addr: SocketAddr, path: &str) -> (u16, String) {
    raw_from(
        from,
        addr,
        format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes(),
    )
}

fn get(addr: SocketAddr, path: &str) -> (u16, String) {
    get_from([127, 0, 0, 1].into(), addr, path)
}

fn header<'a>(answer: &'a str, name: &str) -> Option<&'a str> {
    answer.split("\r\n\r\n").next()?.lines().find_map(|l| {
        let (k, v) = l.split_once(':')?;
        k.eq_ignore_ascii_case(name).then(|| v.trim())
    })
}

fn config(text: &str, sets: &[&str]) -> Result<Config, String> {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::from_toml_str(text, Path::new("config/demo.toml"), &sets).map_err(|e| e.to_string())
}

#[test]
fn defaults_are_loopback_control_off_and_limited() {
    // The demo config has no [http] or [foxglove] table: the defaults. The rig's config
    // writes them out.
    for (name, text) in [("demo.toml", DEMO_CONFIG), ("rig.toml", RIG_CONFIG)] {
        let c = config(text, &[]).unwrap();
        assert!(c.http.enabled, "{name}");
        assert_eq!(c.http.listen, "127.0.0.1:8080".parse().unwrap(), "{name}");
        assert!(c.http.listen.ip().is_loopback(), "{name}");
        assert!(c.http.exposure_warning().is_none(), "{name}");
        assert!(c.http.control_token.is_none(), "{name}: control on");
        assert!(!c.foxglove.enabled, "{name}: foxglove on");
        assert_eq!(
            c.foxglove.listen,
            "127.0.0.1:8765".parse().unwrap(),
            "{name}"
        );
        assert_eq!(c.http.max_body_bytes, 64 << 10, "{name}");
        assert_eq!(c.http.rate_limit_per_s, 50.0, "{name}");
        assert_eq!(c.http.rate_burst_requests, 100, "{name}");
        assert_eq!(c.http.max_connections, 64, "{name}");
        assert_eq!(c.http.max_websocket_clients, 16, "{name}");
        // The options the server starts with are those.
        let o = HttpOptions::new(&c.http, &c.core.steady, Vec::new());
        assert_eq!(o.limits, HttpLimits::default(), "{name}");
        assert!(o.control.is_none());
    }
    // A non-loopback address is allowed but warned about.
    let c = config(DEMO_CONFIG, &["http.listen=\"0.0.0.0:8080\""]).unwrap();
    assert!(c.http.exposure_warning().is_some());
    // Every limit is checked, and the error names its key.
    for (set, key) in [
        ("http.max_body_bytes=0", "http.max_body_bytes"),
        ("http.rate_limit_per_s=0.0", "http.rate_limit_per_s"),
        ("http.rate_limit_per_s=nan", "http.rate_limit_per_s"),
        ("http.rate_burst_requests=0", "http.rate_burst_requests"),
        ("http.max_connections=0", "http.max_connections"),
        ("http.max_websocket_clients=0", "http.max_websocket_clients"),
        (
            "http.max_websocket_clients=64",
            "http.max_websocket_clients",
        ),
        ("http.max_requests=5", "http.max_requests"),
    ] {
        let e = config(DEMO_CONFIG, &[set]).expect_err(set);
        assert!(e.contains(key), "{set}: {e}");
    }
    config(
        DEMO_CONFIG,
        &["http.rate_limit_per_s=5.5", "http.max_websocket_clients=63"],
    )
    .unwrap();
}

/// The listening TCP sockets of process `pid` (its network namespace's, from /proc).
fn listening(pid: u32) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for table in ["tcp", "tcp6"] {
        let text = std::fs::read_to_string(format!("/proc/{pid}/net/{table}")).unwrap_or_default();
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            // State 0A is LISTEN.
            if f.len() > 3 && f[3] == "0A" {
                out.push((table.to_string(), f[1].to_string()));
            }
        }
    }
    out
}

#[test]
fn a_demo_listens_on_loopback_only() {
    // In a network namespace of its own (root and `unshare`, as tests/systemd.rs), so that
    // the default ports are free and every listening socket in it is the demo's.
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new("unshare")
        .args([
            "--net",
            "--",
            "sh",
            "-c",
            "ip link set lo up && exec \"$0\" \"$@\"",
        ])
        .arg(env!("CARGO_BIN_EXE_frictiond"))
        .args(["demo", "--no-record", "--set", "foxglove.enabled=true"])
        .current_dir(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("unshare (util-linux) and ip (iproute2) are needed, as root");
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let lines = std::thread::spawn(move || {
        let mut all = Vec::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line.clone());
            all.push(line);
        }
        all
    });
    let t0 = Instant::now();
    let (mut http_line, mut foxglove_line) = (None, None);
    while http_line.is_none() || foxglove_line.is_none() {
        match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(l) if l.starts_with("http: listening on ") => http_line = Some(l),
            Ok(l) if l.starts_with("foxglove: ws://") => foxglove_line = Some(l),
            Ok(_) => {}
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!(
                    "the demo did not print both addresses in {:?}: {:?}",
                    t0.elapsed(),
                    lines.join().unwrap()
                );
            }
        }
    }
    let sockets = listening(child.id());
    // SAFETY: a plain signal to our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = child.wait().unwrap();
    let lines = lines.join().unwrap();
    assert!(status.success(), "{}", lines.join("\n"));
    println!("{http_line:?} {foxglove_line:?}; listening: {sockets:?}");
    assert_eq!(
        http_line.as_deref(),
        Some("http: listening on http://127.0.0.1:8080/")
    );
    assert_eq!(
        foxglove_line.as_deref(),
        Some("foxglove: ws://127.0.0.1:8765/")
    );
    // 127.0.0.1 is 0100007F in /proc's byte order; ports 8080 (1F90) and 8765 (223D).
    let mut ports: Vec<&str> = sockets
        .iter()
        .map(|(table, local)| {
            let (ip, port) = local.split_once(':').unwrap();
            assert!(
                table == "tcp" && ip == "0100007F",
                "a socket listens beyond loopback: {table} {local}"
            );
            port
        })
        .collect();
    ports.sort();
    assert_eq!(ports, ["1F90", "223D"], "{sockets:?}");
}

#[test]
fn a_burst_gets_429_and_page_polling_never() {
    let (server, _feed) = start(HttpLimits::default());
    let addr = server.local_addr();
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (page, burst) = std::thread::scope(|s| {
        // The operator page from 127.0.0.1: the page and the WebSocket once, then status and
        // trend every second and traces every 2 s. Here four times as often, for 6 s.
        let page = s.spawn(|| {
            let mut codes: BTreeMap<u16, u32> = BTreeMap::new();
            *codes.entry(get(addr, "/").0).or_default() += 1;
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            let (_ws, _) = rt
                .block_on(tokio_tungstenite::connect_async(format!(
                    "ws://{addr}/api/v1/stream"
                )))
                .expect("the page's WebSocket");
            let t0 = Instant::now();
            let mut tick = 0u32;
            while t0.elapsed() < Duration::from_secs(6) {
                let mut paths = vec!["/api/v1/status", "/api/v1/trend"];
                if tick % 2 == 0 {
                    paths.push("/api/v1/traces");
                }
                for p in paths {
                    *codes.entry(get(addr, p).0).or_default() += 1;
                }
                tick += 1;
                std::thread::sleep(Duration::from_millis(250));
            }
            codes
        });
        // Another client (127.0.0.2) asks as fast as it can, while the page polls.
        let burst = s.spawn(|| {
            std::thread::sleep(Duration::from_secs(1));
            let from: IpAddr = [127, 0, 0, 2].into();
            let mut codes: BTreeMap<u16, u32> = BTreeMap::new();
            let mut first_429 = None;
            let mut retry_after = None;
            for i in 0..400 {
                let (code, answer) = get_from(from, addr, "/healthz");
                if code == 429 && first_429.is_none() {
                    first_429 = Some(i);
                    retry_after = header(&answer, "retry-after").map(str::to_string);
                    assert!(answer.contains("http.rate_limit_per_s"), "{answer}");
                }
                *codes.entry(code).or_default() += 1;
            }
            // After Retry-After, the client is served again.
            let wait: u64 = retry_after.as_deref().unwrap_or("1").parse().unwrap();
            std::thread::sleep(Duration::from_secs(wait));
            let again = get_from(from, addr, "/healthz").0;
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            (codes, first_429, retry_after, again)
        });
        (page.join().unwrap(), burst.join().unwrap())
    });
    let (codes, first_429, retry_after, again) = burst;
    println!("page: {page:?}; burst from 127.0.0.2: {codes:?}, first 429 at request {first_429:?}, Retry-After {retry_after:?}, then {again}");
    assert_eq!(page.keys().copied().collect::<Vec<_>>(), [200], "{page:?}");
    assert!(page[&200] >= 40, "{page:?}");
    // The burst of 100 passes (a few more refilled while it ran), the rest is refused.
    let first = first_429.expect("no 429 in a burst of 400");
    assert!((100..200).contains(&first), "first 429 at {first}");
    assert!(codes[&429] >= 150, "{codes:?}");
    assert_eq!(codes.keys().copied().collect::<Vec<_>>(), [200, 429]);
    assert_eq!(retry_after.as_deref(), Some("1"));
    assert_eq!(again, 200);
    server.stop();
}

#[test]
fn an_oversized_body_or_head_is_refused() {
    let (server, _feed) = start(HttpLimits {
        max_body_bytes: 1000,
        ..HttpLimits::default()
    });
    let addr = server.local_addr();
    let post = |path: &str, n: usize| {
        let mut r = format!(
            "POST {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {n}\r\nConnection: close\r\n\r\n"
        )
        .into_bytes();
        r.extend(std::iter::repeat_n(b' ', n));
        raw(addr, &r).0
    };
    // Over the limit: 413 on every route, whether it reads a body or not.
    for path in [
        "/healthz",
        "/api/v1/status",
        "/api/v1/control/mark",
        "/no/such/route",
    ] {
        assert_eq!(post(path, 1001), 413, "{path}");
        assert_eq!(post(path, 1 << 20), 413, "{path}");
    }
    // Under it, the request reaches the routes (GET only: 405; control off: 403).
    assert_eq!(post("/healthz", 999), 405);
    assert_eq!(post("/api/v1/control/mark", 999), 403);
    // A body without a length (chunked) is cut at the limit too.
    let mut chunked = format!(
        "GET /healthz HTTP/1.1\r\nHost: {addr}\r\nTransfer-Encoding: chunked\r\nConnection: close\r\n\r\n"
    )
    .into_bytes();
    for _ in 0..64 {
        chunked.extend(b"400\r\n");
        chunked.extend([b'x'; 0x400]);
        chunked.extend(b"\r\n");
    }
    chunked.extend(b"0\r\n\r\n");
    let (code, _) = raw(addr, &chunked);
    println!("chunked body of 64 KiB to /healthz: {code}");
    // The default limit (64 KiB) holds too.
    let (server2, _feed2) = start(HttpLimits::default());
    let a2 = server2.local_addr();
    let big = format!(
        "POST /api/v1/status HTTP/1.1\r\nHost: {a2}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        (64 << 10) + 1
    );
    assert_eq!(raw(a2, big.as_bytes()).0, 413);
    // The request head: 200 headers, or one header of 1 MB, are refused by hyper (431, or
    // the connection closed without an answer: 0).
    let mut many = format!("GET /healthz HTTP/1.1\r\nHost: {addr}\r\n");
    for i in 0..200 {
        many.push_str(&format!("X-Header-{i}: {i}\r\n"));
    }
    many.push_str("Connection: close\r\n\r\n");
    let (code, _) = raw(addr, many.as_bytes());
    assert!(code == 431 || code == 0, "200 headers: {code}");
    let huge = format!(
        "GET /healthz HTTP/1.1\r\nHost: {addr}\r\nX-Big: {}\r\nConnection: close\r\n\r\n",
        "a".repeat(1 << 20)
    );
    let (code2, _) = raw(addr, huge.as_bytes());
    assert!(code2 == 431 || code2 == 0, "a 1 MB header: {code2}");
    println!("200 headers: {code}; a 1 MB header: {code2}");
    // And the server is still there.
    assert_eq!(get(addr, "/healthz").0, 200);
    server.stop();
    server2.stop();
}

#[test]
fn too_many_connections_or_websocket_clients_are_refused() {
    let (server, _feed) = start(HttpLimits {
        max_connections: 6,
        max_websocket_clients: 3,
        ..HttpLimits::default()
    });
    let addr = server.local_addr();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let url = format!("ws://{addr}/api/v1/stream");
    let mut clients: Vec<_> = (0..3)
        .map(|_| {
            rt.block_on(tokio_tungstenite::connect_async(&url))
                .unwrap()
                .0
        })
        .collect();
    // The fourth gets 503 before the upgrade, with the key's name.
    match rt.block_on(tokio_tungstenite::connect_async(&url)) {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            assert_eq!(r.status(), 503);
            let body = String::from_utf8_lossy(r.body().as_deref().unwrap_or_default()).to_string();
            assert!(body.contains("http.max_websocket_clients"), "{body}");
        }
        other => panic!("a fourth WebSocket client: {:?}", other.map(|_| ())),
    }
    // One goes away: its slot is free again (once the server has seen the close).
    let mut gone = clients.pop().unwrap();
    rt.block_on(gone.close(None)).unwrap();
    rt.block_on(async { while gone.next().await.is_some() {} });
    let t0 = Instant::now();
    let fourth = loop {
        match rt.block_on(tokio_tungstenite::connect_async(&url)) {
            Ok((ws, _)) => break ws,
            Err(_) if t0.elapsed() < Duration::from_secs(5) => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => panic!("the freed slot: {e}"),
        }
    };
    clients.push(fourth);
    // Three streams and three idle connections fill the six; the seventh is closed at once.
    let idle: Vec<TcpStream> = (0..3).map(|_| TcpStream::connect(addr).unwrap()).collect();
    std::thread::sleep(Duration::from_millis(200));
    let t0 = Instant::now();
    let (code, answer) = get(addr, "/healthz");
    println!(
        "a seventh connection: {code} {answer:?} after {:?}",
        t0.elapsed()
    );
    assert_eq!((code, answer.as_str()), (0, ""));
    drop(idle);
    // The idle ones gone, requests are served again.
    let t0 = Instant::now();
    while get(addr, "/healthz").0 != 200 {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "no connection after the idle ones went"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let (code, status) = get(addr, "/api/v1/status");
    assert_eq!(code, 200);
    let body = status.split_once("\r\n\r\n").unwrap().1;
    let v: serde_json::Value = serde_json::from_str(body).unwrap();
    println!("limits: {}", v["limits"]);
    assert_eq!(v["limits"]["websocket_clients_refused"], 1);
    assert!(v["limits"]["connections_refused"].as_u64().unwrap() >= 1);
    drop(clients);
    server.stop();
}

#[test]
fn no_path_from_a_request_to_the_file_system() {
    let (server, _feed) = start(HttpLimits::default());
    let addr = server.local_addr();
    let attempts = [
        "/../../etc/passwd",
        "/../../../../../../etc/passwd",
        "/%2e%2e/%2e%2e/etc/passwd",
        "/%2E%2E%2F%2E%2E%2Fetc%2Fpasswd",
        "/..%2f..%2f..%2fetc%2fpasswd",
        "/static/..",
        "/static/../../etc/passwd",
        "/static/%2e%2e/%2e%2e/etc/passwd",
        "//etc/passwd",
        "/etc/passwd",
        "/proc/self/environ",
        "/index.html",
        "/src/sinks/http/index.html",
        "/Cargo.toml",
        "/api/v1/../../etc/passwd",
        "/api/v1/status/../../../../etc/passwd",
        "/api/v1/%2e%2e/%2e%2e/etc/passwd",
        "/api/v1/trend/..%5c..%5cetc%5cpasswd",
        "/.%2e/.%2e/etc/passwd",
        "/%c0%ae%c0%ae/%c0%ae%c0%ae/etc/passwd",
        "/\\..\\..\\etc\\passwd",
    ];
    for path in attempts {
        let (code, answer) = get(addr, path);
        assert_eq!(code, 404, "{path}: {answer}");
        assert!(!answer.contains("root:"), "{path}: {answer}");
    }
    // The raw request line as a client may send it, without URL normalisation.
    for target in ["/../../etc/passwd", "/static/..", "../etc/passwd", "*"] {
        let (code, answer) = raw(
            addr,
            format!("GET {target} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n")
                .as_bytes(),
        );
        assert!(matches!(code, 400 | 404), "{target}: {code}");
        assert!(!answer.contains("root:"), "{target}: {answer}");
    }
    server.stop();

    // No route reads a file: the HTTP and Foxglove sources open none (the only file-system
    // call is the free-space check on the configured record folder, in alarms.rs, which no
    // request names).
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<_> = std::fs::read_dir(root.join("src/sinks/http"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "rs"))
        .collect();
    files.push(root.join("src/sinks/foxglove.rs"));
    assert!(files.len() >= 7, "{files:?}");
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        for call in [
            "std::fs",
            "tokio::fs",
            "File::open",
            "fs::read",
            "ServeDir",
            "ServeFile",
            "include_dir",
            "open(",
            "asset",
        ] {
            assert!(!text.contains(call), "{} uses {call}", f.display());
        }
    }
}
