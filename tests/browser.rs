//! The operator page in a real browser: headless Chromium (Debian's `chromium`, driven over
//! the DevTools protocol) loads the page of `frictiond demo`, waits until FMEP updates, checks
//! that every number on the page equals `/api/v1/latest` and the run's results, that the three
//! charts have drawn, and saves a screenshot to `target/browser/operator-page.png`.
//!
//! Chromium is required: `tests/all.sh` installs it. Without it this test fails and says so.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine;
use frictiond::result::CycleResult;
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::{self, Message};

const CHROMIUM: &str = "/usr/bin/chromium";

/// One page test at a time: each runs a demo and a browser, which together fill this
/// machine's two cores.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A GET with `Connection: close`: the status code and the body (by `Content-Length` when
/// the server gives one, as Chromium's DevTools server does, else up to the close).
fn get(addr: SocketAddr, path: &str) -> (u16, String) {
    let mut s = BufReader::new(TcpStream::connect(addr).unwrap());
    write!(
        s.get_mut(),
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut status = String::new();
    s.read_line(&mut status).unwrap();
    let code = status.split_whitespace().nth(1).unwrap().parse().unwrap();
    let mut length = None;
    loop {
        let mut line = String::new();
        s.read_line(&mut line).unwrap();
        if line.trim().is_empty() {
            break;
        }
        if let Some((k, v)) = line.split_once(':') {
            if k.eq_ignore_ascii_case("content-length") {
                length = v.trim().parse::<usize>().ok();
            }
        }
    }
    let mut body = Vec::new();
    match length {
        Some(n) => {
            body.resize(n, 0);
            s.read_exact(&mut body).unwrap();
        }
        None => {
            s.read_to_end(&mut body).unwrap();
        }
    }
    (code, String::from_utf8(body).unwrap())
}

/// A child process that is killed when the test ends, however it ends.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Reads a child's stderr on a thread; the first line starting with `prefix` (without it)
/// comes back on the channel, every line into the joined vector.
fn watch_stderr(
    child: &mut Child,
    prefix: &'static str,
) -> (
    std::sync::mpsc::Receiver<String>,
    std::thread::JoinHandle<Vec<String>>,
) {
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let lines = std::thread::spawn(move || {
        let mut all = Vec::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(rest) = line.find(prefix).map(|i| &line[i + prefix.len()..]) {
                let _ = tx.send(rest.to_string());
            }
            all.push(line);
        }
        all
    });
    (rx, lines)
}

/// One DevTools session with a page.
struct Page {
    ws: tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>,
    next_id: u64,
}

impl Page {
    fn call(&mut self, method: &str, params: Value) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        let text = json!({ "id": id, "method": method, "params": params }).to_string();
        self.ws.send(Message::Text(text.into())).unwrap();
        loop {
            let m = self.ws.read().unwrap();
            let Message::Text(t) = m else { continue };
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["id"].as_u64() == Some(id) {
                assert!(v.get("error").is_none(), "{method}: {v}");
                return v["result"].clone();
            }
        }
    }

    /// Evaluates `expression` in the page (awaiting a promise) and returns its JSON value.
    fn eval(&mut self, expression: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({ "expression": expression, "awaitPromise": true, "returnByValue": true }),
        );
        assert!(r.get("exceptionDetails").is_none(), "{expression}: {r}");
        r["result"]["value"].clone()
    }
}

/// What the page shows now: the cycle, each number with its field and decimals, and how
/// much of each chart is drawn.
const SNAPSHOT: &str = r#"(() => {
  // Right after the navigation the old document (or none) may still be there.
  if (!document.body || !document.getElementById("state")) return { cycle: "", fields: [], charts: {} };
  const fields = [...document.querySelectorAll("[data-field]")]
    .filter((e) => e.dataset.field)
    .map((e) => ({ field: e.dataset.field, text: e.textContent, decimals: Number(e.dataset.decimals) }));
  // The series are drawn in the page's palette, the axes and labels in greys: a column of the
  // canvas holds a series where one of its pixels is within 24 of a palette colour.
  const palette = COLORS.map((h) => [1, 3, 5].map((i) => parseInt(h.slice(i, i + 2), 16)));
  const charts = {};
  for (const c of document.querySelectorAll("canvas")) {
    const ctx = c.getContext("2d");
    const d = ctx.getImageData(0, 0, c.width, c.height).data;
    let inked = 0;
    const columns = new Set();
    for (let i = 0; i < d.length; i += 4) {
      if (d[i + 3] === 0) continue;
      inked++;
      if (palette.some((p) => Math.abs(p[0] - d[i]) + Math.abs(p[1] - d[i + 1]) + Math.abs(p[2] - d[i + 2]) <= 24))
        columns.add((i / 4) % c.width);
    }
    charts[c.id] = { drawn: Number(c.dataset.drawn), inked, pixels: c.width * c.height,
                     series_columns: columns.size, width: c.width };
  }
  const alarms = [...document.querySelectorAll(".alarm")].map((a) => a.textContent);
  return { cycle: document.body.dataset.cycle, fields, charts, alarms,
           state: document.getElementById("state").textContent,
           steady: document.getElementById("steady").textContent,
           steady_why: document.getElementById("steady_why").textContent,
           cycle_valid: document.getElementById("cycle_valid").textContent };
})()"#;

/// Simulated time (s) at which the demo's oil thermocouple opens: after the checks of valid
/// cycles.
const OPEN_FROM_S: f64 = 40.0;

fn lookup(r: &Value, path: &str) -> Option<f64> {
    path.split('.')
        .try_fold(r, |v, k| v.get(k))
        .and_then(Value::as_f64)
}

/// Checks that every number of a snapshot is the value of `result` at that field, as shown
/// with its decimals; returns how many numbers were compared.
fn check_numbers(snapshot: &Value, result: &Value) -> usize {
    let mut n = 0;
    for f in snapshot["fields"].as_array().unwrap() {
        let field = f["field"].as_str().unwrap();
        let text = f["text"].as_str().unwrap();
        let decimals = f["decimals"].as_u64().unwrap() as usize;
        match lookup(result, field) {
            Some(v) => {
                let shown: f64 = text
                    .parse()
                    .unwrap_or_else(|_| panic!("{field}: {text:?} is not a number"));
                let step = 10f64.powi(-(decimals as i32));
                assert!(
                    (shown - v).abs() <= 0.5 * step + 1e-9 * v.abs(),
                    "cycle {}: {field} shows {text}, the result has {v} ({decimals} decimals)",
                    result["cycle"]
                );
                n += 1;
            }
            None => assert_eq!(
                text, "—",
                "{field} has no value but the page shows {text:?}"
            ),
        }
    }
    n
}

fn target_dir() -> PathBuf {
    // The test binary is target/<profile>/deps/browser-HASH.
    let exe = std::env::current_exe().unwrap();
    exe.ancestors().nth(3).unwrap().to_owned()
}

/// Starts `frictiond demo` with its page on a free port, writing its results to `results`:
/// the process, the page's address and URL, and its stderr lines once it ends.
fn start_demo(
    results: &Path,
    extra: &[&str],
) -> (
    Killed,
    SocketAddr,
    String,
    std::thread::JoinHandle<Vec<String>>,
) {
    // The run is ended by SIGINT; its duration only has to outlast the checks, also on a
    // loaded machine where they took more than a minute.
    let mut demo = Killed(
        Command::new(env!("CARGO_BIN_EXE_frictiond"))
            .args(["demo", "--duration-s", "600", "--no-record", "--results"])
            .arg(results)
            .args(["--set", "http.listen=127.0.0.1:0"])
            .args(extra)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let (url_rx, lines) = watch_stderr(&mut demo.0, "http: listening on ");
    let url = url_rx
        .recv_timeout(Duration::from_secs(60))
        .expect("demo prints the page's address");
    let addr: SocketAddr = url
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .parse()
        .unwrap();
    (demo, addr, url, lines)
}

/// Headless Chromium at 1920 x 1080 on `url`, with its profile in `dir`: the DevTools session
/// of its page, the process and its stderr lines once it ends.
fn open_page(dir: &Path, url: &str) -> (Page, Killed, std::thread::JoinHandle<Vec<String>>) {
    let profile = dir.join("chromium-profile");
    let mut chromium = Killed(
        Command::new(CHROMIUM)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--hide-scrollbars",
                "--window-size=1920,1080",
                "--remote-debugging-port=0",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg("about:blank")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let (devtools_rx, chromium_lines) = watch_stderr(&mut chromium.0, "DevTools listening on ");
    let browser_ws = devtools_rx
        .recv_timeout(Duration::from_secs(60))
        .expect("chromium prints its DevTools address");
    let devtools: SocketAddr = browser_ws
        .trim_start_matches("ws://")
        .split('/')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let (_, list) = get(devtools, "/json/list");
    let targets: Vec<Value> = serde_json::from_str(&list).unwrap();
    let page_ws = targets
        .iter()
        .find(|t| t["type"] == "page")
        .and_then(|t| t["webSocketDebuggerUrl"].as_str())
        .expect("a page target")
        .to_string();
    let (ws, _) = tungstenite::connect(page_ws.as_str()).unwrap();
    let mut page = Page { ws, next_id: 0 };
    page.call(
        "Emulation.setDeviceMetricsOverride",
        json!({ "width": 1920, "height": 1080, "deviceScaleFactor": 1, "mobile": false }),
    );
    page.call("Performance.enable", json!({}));
    page.call("Page.navigate", json!({ "url": url }));
    (page, chromium, chromium_lines)
}

/// The start of a page test: Chromium is there, no other page test runs, a folder of its own.
fn one_page_test() -> (std::sync::MutexGuard<'static, ()>, tempfile::TempDir) {
    assert!(
        Path::new(CHROMIUM).exists(),
        "{CHROMIUM} is missing: install Debian's chromium (`apt-get install chromium`; tests/all.sh does it)"
    );
    let one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    (one, tempfile::tempdir().unwrap())
}

/// Ends a page test's browser, then its demo with SIGINT, so that the demo's results file is
/// complete; the demo must have exited cleanly.
fn stop(
    mut demo: Killed,
    demo_lines: std::thread::JoinHandle<Vec<String>>,
    chromium: Killed,
    chromium_lines: std::thread::JoinHandle<Vec<String>>,
) {
    drop(chromium);
    let _ = chromium_lines.join();
    unsafe { libc::kill(demo.0.id() as i32, libc::SIGINT) };
    let status = demo.0.wait().unwrap();
    let lines = demo_lines.join().unwrap();
    assert!(status.success(), "{}", lines.join("\n"));
}

/// Reads the page (with `js`), `/api/v1/latest` and the page again, keeping every cycle the
/// endpoint showed in `seen`. Under load the page may trail the endpoint by a cycle or more, so
/// this gives the page's first snapshot, and the endpoint's result of the same cycle when both
/// reads of the page show one cycle that the endpoint has shown, now or before.
fn page_with_latest(
    page: &mut Page,
    addr: SocketAddr,
    js: &str,
    seen: &mut BTreeMap<String, Value>,
) -> (Value, Option<Value>) {
    let before = page.eval(js);
    let (code, body) = get(addr, "/api/v1/latest");
    assert_eq!(code, 200);
    let latest: Value = serde_json::from_str(&body).unwrap();
    seen.insert(latest["cycle"].as_u64().unwrap().to_string(), latest);
    let after = page.eval(js);
    let same = match before["cycle"].as_str() {
        Some(cycle) if after["cycle"] == cycle => seen.get(cycle).cloned(),
        _ => None,
    };
    (before, same)
}

/// Saves what the page shows as `target/browser/<name>`.
fn screenshot(page: &mut Page, name: &str) {
    let shot = page.call("Page.captureScreenshot", json!({ "format": "png" }));
    let png = base64::engine::general_purpose::STANDARD
        .decode(shot["data"].as_str().unwrap())
        .unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let out = target_dir().join("browser");
    std::fs::create_dir_all(&out).unwrap();
    let path = out.join(name);
    std::fs::write(&path, &png).unwrap();
    eprintln!("screenshot: {} ({} bytes)", path.display(), png.len());
}

#[test]
fn operator_page_in_headless_chromium_shows_the_live_numbers_and_both_charts() {
    let (_one, dir) = one_page_test();
    let results = dir.path().join("results.jsonl");
    // The oil thermocouple opens late in the run, for the INVALID check below.
    let open = format!(
        "sim.open_thermocouples=[{{channel = \"oil_supply\", from_s = {OPEN_FROM_S}, to_s = 1000.0}}]"
    );
    let (demo, addr, url, demo_lines) = start_demo(&results, &["--set", &open]);
    let (mut page, chromium, chromium_lines) = open_page(dir.path(), &url);

    // Wait until FMEP has updated: two different cycles shown, the second with statistics,
    // and every chart drawn.
    let start = Instant::now();
    let mut first_cycle = None;
    let snapshot = loop {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the page did not update within 60 s"
        );
        std::thread::sleep(Duration::from_millis(100));
        let s = page.eval(SNAPSHOT);
        let cycle = s["cycle"].as_str().unwrap_or("").to_string();
        if cycle.is_empty() {
            continue;
        }
        let first = first_cycle.get_or_insert(cycle.clone());
        let has_stats = s["fields"]
            .as_array()
            .unwrap()
            .iter()
            .any(|f| f["field"] == "stats.fmep_mean_bar" && f["text"] != "—");
        let charts_drawn = ["trend", "ptheta", "logpv"]
            .iter()
            .all(|c| s["charts"][c]["drawn"].as_u64().unwrap_or(0) > 0);
        if *first != cycle && has_stats && charts_drawn {
            break s;
        }
    };
    for c in ["trend", "ptheta", "logpv"] {
        let chart = &snapshot["charts"][c];
        let inked = chart["inked"].as_u64().unwrap();
        let pixels = chart["pixels"].as_u64().unwrap();
        let series = chart["series_columns"].as_u64().unwrap();
        let width = chart["width"].as_u64().unwrap();
        eprintln!(
            "chart {c}: {} series, {:.1} % of its pixels inked, a series in {series} of {width} columns",
            chart["drawn"],
            100.0 * inked as f64 / pixels as f64
        );
        assert!(
            inked * 100 > pixels,
            "chart {c}: only {inked} of {pixels} pixels drawn"
        );
        // The axes, grid and labels alone would pass the share of inked pixels; the series in
        // the palette's colours must span most of the plot.
        assert!(
            series * 2 > width,
            "chart {c}: a series in only {series} of {width} columns (axes without data?)"
        );
    }
    assert_eq!(snapshot["state"], "LIVE");

    // The page against /api/v1/latest: read the page, the endpoint, and the page again. Under
    // load the page may trail the endpoint by a cycle or more, so every cycle the endpoint
    // showed is kept; when both reads of the page are one cycle that the endpoint has shown,
    // the page's numbers must be that cycle's.
    let mut latest_by_cycle: BTreeMap<String, Value> = BTreeMap::new();
    let mut matched_cycles = std::collections::BTreeSet::new();
    let mut snapshots = Vec::new();
    for _ in 0..300 {
        let (shown, latest) = page_with_latest(&mut page, addr, SNAPSHOT, &mut latest_by_cycle);
        if let Some(latest) = latest {
            let n = check_numbers(&shown, &latest);
            assert!(n >= 12, "only {n} numbers compared");
            matched_cycles.insert(latest["cycle"].as_u64().unwrap());
        }
        snapshots.push(shown);
        if matched_cycles.len() >= 3 {
            break;
        }
        std::thread::sleep(Duration::from_millis(37));
    }
    assert!(
        matched_cycles.len() >= 3,
        "the page showed only {} of the {} cycles /api/v1/latest showed",
        matched_cycles.len(),
        latest_by_cycle.len()
    );
    let matched = matched_cycles.len();

    // The page's own CPU use at the stream's 10 updates a second, over 10 s.
    let metrics = |page: &mut Page| -> BTreeMap<String, f64> {
        page.call("Performance.getMetrics", json!({}))["metrics"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| {
                (
                    m["name"].as_str().unwrap().to_string(),
                    m["value"].as_f64().unwrap(),
                )
            })
            .collect()
    };
    let m0 = metrics(&mut page);
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(10));
    let m1 = metrics(&mut page);
    let wall = t0.elapsed().as_secs_f64();
    let busy = |k: &str| (m1[k] - m0[k]) / wall * 100.0;
    eprintln!(
        "page CPU over {wall:.1} s: tasks {:.2} % of one core (script {:.2} %, layout {:.2} %, style {:.2} %), JS heap {:.1} MB",
        busy("TaskDuration"),
        busy("ScriptDuration"),
        busy("LayoutDuration"),
        busy("RecalcStyleDuration"),
        m1["JSHeapUsedSize"] / 1e6
    );

    // Once the oil thermocouple is open, the page must call the cycle INVALID with its flags
    // and the window NOT STEADY because of it: read the page, the endpoint and the page again.
    let start = Instant::now();
    let invalid = loop {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no invalid cycle reached the page within 60 s"
        );
        if let (shown, Some(latest)) =
            page_with_latest(&mut page, addr, SNAPSHOT, &mut latest_by_cycle)
        {
            if latest["valid"] == false {
                break (shown, latest);
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let (shown, latest) = invalid;
    let text = shown["cycle_valid"].as_str().unwrap();
    let flags: Vec<&str> = latest["flags"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    assert!(!flags.is_empty());
    assert!(text.starts_with("· INVALID: "), "{text}");
    for f in &flags {
        assert!(text.contains(f), "{text} lacks {f}");
    }
    // The steadiness comes with the page's slower poll: it follows within a few seconds, and
    // the thermocouple stays open, so it must then stay NOT STEADY.
    let start = Instant::now();
    let steadiness = loop {
        let s = page.eval(SNAPSHOT);
        if s["steady"] == "NOT STEADY" || start.elapsed() > Duration::from_secs(10) {
            break s;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert_eq!(steadiness["steady"], "NOT STEADY");
    let why = steadiness["steady_why"].as_str().unwrap();
    assert!(why.contains("invalid cycles in the window"), "{why}");
    eprintln!(
        "invalid cycle {}: the page shows \"{text}\", \"NOT STEADY: {why}\"",
        latest["cycle"]
    );

    screenshot(&mut page, "operator-page.png");

    // Every page snapshot against the run's results of the same cycle.
    stop(demo, demo_lines, chromium, chromium_lines);
    let by_cycle: BTreeMap<u64, Value> = std::fs::read_to_string(&results)
        .unwrap()
        .lines()
        .map(|l| {
            let r: CycleResult = serde_json::from_str(l).unwrap();
            (r.cycle, serde_json::to_value(&r).unwrap())
        })
        .collect();
    let mut compared = 0;
    for s in &snapshots {
        let cycle: u64 = s["cycle"].as_str().unwrap().parse().unwrap();
        compared += check_numbers(s, &by_cycle[&cycle]);
    }
    eprintln!(
        "{} page snapshots, {compared} numbers equal to the results of their cycle; {matched} equal to /api/v1/latest",
        snapshots.len()
    );
}

/// What the page shows of a fired engine: the burn tiles, the invalid label and how much of
/// the heat-release chart is drawn.
const FIRED: &str = r#"(() => {
  if (!document.body || !document.getElementById("mfb50")) return { cycle: "" };
  const c = document.getElementById("hrr");
  const shown = (id) => getComputedStyle(document.getElementById(id).closest(".tile")).display !== "none";
  return { cycle: document.body.dataset.cycle, fired: document.body.classList.contains("fired"),
           mfb50: document.getElementById("mfb50").textContent,
           dpmax: document.getElementById("dpmax").textContent,
           tiles_shown: shown("mfb50") && shown("dpmax"),
           hrr_drawn: Number(c.dataset.drawn), hrr_width: c.width,
           cycle_valid: document.getElementById("cycle_valid").textContent };
})()"#;

/// The mean MFB50 over the cylinders that burnt and the highest pressure rise of a result.
fn burn_tiles(r: &Value) -> (Option<f64>, Option<f64>) {
    let cyl = r["cylinders"].as_array().unwrap();
    let mfb: Vec<f64> = cyl.iter().filter_map(|c| c["mfb50_deg"].as_f64()).collect();
    let dp = cyl
        .iter()
        .filter_map(|c| c["dpdtheta_max_bar_per_deg"].as_f64())
        .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))));
    let mean = (!mfb.is_empty()).then(|| mfb.iter().sum::<f64>() / mfb.len() as f64);
    (mean, dp)
}

#[test]
fn the_fired_demo_shows_mfb50_live_and_its_misfires_as_invalid() {
    let (_one, dir) = one_page_test();
    let results = dir.path().join("results.jsonl");
    // One cylinder cycle in ten misfires, so that the check below meets one soon.
    let (demo, addr, url, demo_lines) = start_demo(
        &results,
        &[
            "--config",
            "config/demo-fired.toml",
            "--set",
            "sim.fired.misfire_rate=0.1",
        ],
    );
    let (mut page, chromium, chromium_lines) = open_page(dir.path(), &url);

    // The page against /api/v1/latest, read between two reads of the page of one cycle: the
    // tiles show the result's burn, and a misfired cycle is INVALID naming its cylinder.
    let start = Instant::now();
    let (mut burnt, mut misfired, mut drawn) = (0, 0, 0);
    let mut seen = BTreeMap::new();
    while burnt < 3 || misfired < 1 || drawn == 0 {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "within 120 s: {burnt} burning cycles and {misfired} misfired ones checked, heat-release chart drawn {drawn} times"
        );
        std::thread::sleep(Duration::from_millis(40));
        let (before, Some(latest)) = page_with_latest(&mut page, addr, FIRED, &mut seen) else {
            continue;
        };
        let cycle = latest["cycle"].as_u64().unwrap();
        assert_eq!(before["fired"], true, "{before}");
        assert_eq!(before["tiles_shown"], true, "{before}");
        if before["hrr_drawn"].as_u64().unwrap_or(0) > 0 {
            drawn += 1;
        }
        let (mfb50, dp) = burn_tiles(&latest);
        let shown = |k: &str| before[k].as_str().unwrap().parse::<f64>().ok();
        match mfb50 {
            Some(m) => assert!(
                (shown("mfb50").unwrap() - m).abs() <= 0.05 + 1e-9,
                "cycle {cycle}: MFB50 shows {}, the result's mean is {m}",
                before["mfb50"]
            ),
            None => assert_eq!(before["mfb50"], "—"),
        }
        if let Some(d) = dp {
            assert!(
                (shown("dpmax").unwrap() - d).abs() <= 0.005 + 1e-9,
                "{before}"
            );
        }
        let misfires: Vec<u64> = latest["cylinders"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| {
                c["flags"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|f| f == "misfire")
            })
            .map(|c| c["cylinder"].as_u64().unwrap())
            .collect();
        let text = before["cycle_valid"].as_str().unwrap();
        if misfires.is_empty() {
            burnt += 1;
            continue;
        }
        assert_eq!(latest["valid"], false);
        let names: Vec<String> = misfires.iter().map(|k| k.to_string()).collect();
        let expected = format!("misfire (cylinder {})", names.join(", "));
        assert!(
            text.starts_with("· INVALID: ") && text.contains(&expected),
            "cycle {cycle}: the page shows {text:?}, expected {expected:?}"
        );
        eprintln!("misfired cycle {cycle}: the page shows {text:?}");
        misfired += 1;
    }
    eprintln!("{burnt} burning cycles with MFB50 and the peak pressure rise equal to the results, {misfired} misfired shown invalid");

    // `/metrics` of the same run: each cylinder's MFB50 and the COV of IMEPn of the latest
    // cycle, read between two reads of `/api/v1/latest` of one cycle.
    let mut scraped = 0;
    for _ in 0..200 {
        let (_, a) = get(addr, "/api/v1/latest");
        let (_, text) = get(addr, "/metrics");
        let (_, b) = get(addr, "/api/v1/latest");
        if a != b {
            continue;
        }
        let latest: Value = serde_json::from_str(&a).unwrap();
        let scrape =
            prometheus_parse::Scrape::parse(text.lines().map(|l| Ok(l.to_string()))).unwrap();
        let gauge = |name: &str, cylinder: Option<&str>| {
            scrape
                .samples
                .iter()
                .find(|s| s.metric == name && s.labels.get("cylinder") == cylinder)
                .and_then(|s| match s.value {
                    prometheus_parse::Value::Gauge(v) => Some(v),
                    _ => None,
                })
        };
        for c in latest["cylinders"].as_array().unwrap() {
            let k = c["cylinder"].to_string();
            assert_eq!(
                gauge("frictiond_latest_mfb50_deg", Some(&k)),
                c["mfb50_deg"].as_f64(),
                "cylinder {k}"
            );
        }
        assert_eq!(
            gauge("frictiond_imep_net_cov_percent", None),
            latest["imep_net_cov_pct"].as_f64()
        );
        scraped += 1;
        if scraped == 3 {
            break;
        }
    }
    assert_eq!(
        scraped, 3,
        "/metrics and /api/v1/latest never showed one cycle"
    );

    screenshot(&mut page, "operator-page-fired.png");

    stop(demo, demo_lines, chromium, chromium_lines);
    // A misfired cycle is kept out of the FMEP statistics: the windows count only valid ones.
    let results: Vec<CycleResult> = std::fs::read_to_string(&results)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let misfired_results = results
        .iter()
        .filter(|r| r.flags.contains(&frictiond::result::Flag::Misfire))
        .count();
    assert!(misfired_results > 0);
    for w in results.windows(2) {
        let grew = match (&w[0].stats, &w[1].stats) {
            (Some(a), Some(b)) => b.cycles > a.cycles,
            (None, Some(_)) => true,
            _ => false,
        };
        assert!(
            w[1].valid || !grew,
            "cycle {} is invalid but entered the statistics",
            w[1].cycle
        );
    }
}
