//! The live path end to end (`daemon::run`): `cargo bench --bench live [-- NAME...]`.
//!
//! Every run starts the daemon on this thread (the core thread, as `frictiond run` does) with
//! its iceoryx2 thread, its CAN runtime and its MCAP logger (zstd), and feeds it from another
//! thread of this process once the sources are up. The machine's cores are shared by all of
//! them: the publisher, the daemon's shared-memory thread, the core thread and the logger
//! thread. CPU time is that of the whole process (publisher included) and per thread, over
//! the time the feed runs; peak RSS is `VmHWM`, reset before each run.
//!
//! The runs (all by default, or those named on the command line):
//! - `realtime`: the demo rig (`run_rig`, 0.5 deg, 2000 rpm) at real time for 20 s: the
//!   latency at the normal rate.
//! - `ingest`: a 0.1 deg, 6000 rpm rig (the demo config's sampled channels: four cylinder
//!   pressures, the intake manifold pressure, the flange torque, the camshaft torque) republished from a few hundred
//!   pre-simulated cycles, with continued edge numbers, timestamps and block sequence numbers,
//!   paced to 10 M samples per second (the samples of all six channels) for 60 s. Record time
//!   then runs about 4.6 times faster than the wall clock; it stays consistent.
//! - `push`: the same at twice the target rate for 20 s, to show where the path gives way.
//! - `can`: 20,000 CAN frames per second (built with the shipped DBC) through the in-process
//!   bus for 10 s, while the demo rig's blocks flow at real time.
//! - `websocket`: the demo rig at real time for 30 s, every result handed to the HTTP server
//!   (`sinks::http::start` on 127.0.0.1:0) and 10 WebSocket clients on `/api/v1/stream` in
//!   this process (their own runtime): from the arrival of the record that completes a cycle
//!   to its result on each client, p50 / p99 / max over all clients' updates.
//! - `mqtt`: the demo rig at real time for 30 s, every result through the daemon's fan-out to
//!   its MQTT sink (`mqtt.cycle_interval_ms = 0`, `mqtt.qos = 1`: every cycle, acknowledged
//!   like a point) and a private mosquitto broker on loopback (Debian's `mosquitto`), to a
//!   subscriber in this process: from the arrival of the record that completes a cycle, and
//!   from the hand-over of its result to the fan-out, to its delivery to the subscriber. The
//!   floor, in the same run and on the same broker and subscriber: each result also published
//!   by a bare rumqttc client (its own runtime thread, as the sink has), from serialising it
//!   to its delivery; who goes first alternates from cycle to cycle.
//! - `load` (only when named): the heaviest rig of the shipped configs (0.5 deg, 6000 rpm, six
//!   channels sampled at every edge: 432,000 samples and 50 cycles a second; on CAN 1 kHz of
//!   flange torque and 10 Hz of temperatures) at ten times its rate for 600 s: 4.32 M
//!   samples/s over iceoryx2 and 10,100 frames/s over the in-process CAN bus, recording on;
//!   RSS, open files and threads every 2 minutes of record time.
//! - `soak` (only when named): the same feed for one hour of record time (360 s at ten times
//!   real time), with the HTTP server, one WebSocket client on the stream and one client that
//!   polls the API as the operator page does; RSS, open files and threads every 2 minutes of
//!   record time, their growth per hour.
//!
//! `FRICTIOND_BENCH_SECONDS=N` sets the length of the ingest run and caps the others (a quick
//! check); `FRICTIOND_BENCH_RATE_M` sets the ingest target (M samples/s, default 10);
//! `FRICTIOND_BENCH_PUSH` the factor of the push run (default 2); `FRICTIOND_BENCH_FIFO=N` runs
//! the core thread SCHED_FIFO at priority N (as `live.realtime_priority`);
//! `FRICTIOND_BENCH_NO_RECORD=1` runs without the logger; `FRICTIOND_BENCH_FACTOR` sets the
//! factor of `load` and `soak` over the heaviest rig (default 10). Record time in `load` and
//! `soak` runs `FACTOR` times faster than the wall clock; the CAN frames carry the wall clock
//! (the in-process bus stamps them as the kernel would), so they feed no cycle: the flange
//! torque of those runs is sampled at every edge and its frames are decoded but not mapped.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use frictiond::can_codec::dbc::{Dbc, SignalMap};
use frictiond::config::dbc_paths;
use frictiond::config::Config;
use frictiond::core::spec::ChannelKind;
use frictiond::daemon::fanout::{MqttOut, SinkFanout};
use frictiond::daemon::record_to::RecordTo;
use frictiond::daemon::rig::{run_rig, RigOptions};
use frictiond::daemon::{self, Inputs, Observer, RunOptions, RunSummary, ShmInput, Shutdown};
use frictiond::record::{CanFrame, Record, SampleClock};
use frictiond::result::CycleResult;
use frictiond::sim::Simulator;
use frictiond::sinks::http::{HttpFeed, HttpOptions};
use frictiond::sources::can::{CanPort, InProcessBus};
use frictiond::sources::shm::{ShmPublisher, HEADER_LEN};
use futures_util::StreamExt;

const DEMO: &str = include_str!("../config/demo.toml");

#[path = "../tests/mqtt/broker.rs"]
mod broker;

/// The CAN mapping of the `can` run: every decoded signal of the shipped DBC, with channels
/// for those the demo config has none for (as `tests/suite/dbc.rs` maps them).
const CAN: &str = r#"
[[channels]]
name = "oil_gallery"
kind = "temperature"
unit = "c"

[[channels]]
name = "oil_sump"
kind = "temperature"
unit = "c"

[[channels]]
name = "bearing1"
kind = "temperature"
unit = "c"

[[channels]]
name = "bearing2"
kind = "temperature"
unit = "c"

[[channels]]
name = "dyno_speed"
kind = "speed"
unit = "rpm"

[[channels]]
name = "ambient"
kind = "temperature"
unit = "c"

"#;

/// The mapping of every decoded signal of the shipped DBC (replaces the demo's `can.signals`).
const CAN_SIGNALS: &str = r#"can.signals=[{ message = "FLANGE_TORQUE", signal = "Torque", channel = "torque" }, { message = "TEMPERATURES", signal = "OilSupply", channel = "oil_supply" }, { message = "TEMPERATURES", signal = "CoolantOut", channel = "coolant_out" }, { message = "ENGINE_SPEED", signal = "Speed", channel = "dyno_speed" }, { message = "TEMP_MUX", signal = "OilGallery", channel = "oil_gallery" }, { message = "TEMP_MUX", signal = "OilSump", channel = "oil_sump" }, { message = "TEMP_MUX", signal = "MainBearing1", channel = "bearing1" }, { message = "TEMP_MUX", signal = "MainBearing2", channel = "bearing2" }, { message = "AMBIENT", signal = "AmbientTemperature", channel = "ambient" },]"#;

/// The config file the demo text stands for (the DBC path is relative to it).
fn config_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/demo.toml")
}

fn config(text: &str, sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let dbc = [frictiond::config::DbcSource {
        name: "frictiond.dbc".into(),
        origin: config_path().with_file_name("frictiond.dbc"),
        text: std::fs::read_to_string(config_path().with_file_name("frictiond.dbc"))
            .expect("config/frictiond.dbc"),
    }];
    Config::from_toml_str_with_dbc(text, &config_path(), &sets, &dbc).expect("bench config")
}

fn env_f64(name: &str) -> Option<f64> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

/// The temporary folder of the bench (iceoryx2 root, recordings), removed at the end.
struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// CPU time (s) of every thread of this process, by thread id, with the thread's name.
fn thread_cpu() -> HashMap<u32, (String, f64)> {
    let mut out = HashMap::new();
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return out;
    };
    let pid = std::process::id();
    for entry in dir.flatten() {
        let Some(tid) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<u32>().ok())
        else {
            continue;
        };
        let stat = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else {
            continue;
        };
        let name = if tid == pid {
            "core (main)".to_string()
        } else {
            stat[open + 1..close].to_string()
        };
        let f: Vec<&str> = stat[close + 1..].split_whitespace().collect();
        let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
        // Fields 14 and 15 of stat (utime, stime) are 11 and 12 after the command name.
        out.insert(tid, (name, (ticks(11) + ticks(12)) / clock_ticks()));
    }
    out
}

fn clock_ticks() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 {
        t as f64
    } else {
        100.0
    }
}

/// User plus system CPU time of the whole process (s), threads that ended included.
fn process_cpu() -> f64 {
    // SAFETY: getrusage writes into the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Resets the process's peak RSS (`VmHWM`) to its current RSS.
fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// Peak resident set size (MB) since the last reset, from /proc.
fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// What the feed thread sees of the run.
#[derive(Default)]
struct Progress {
    ready: AtomicBool,
    failed: AtomicBool,
    results: AtomicU64,
}

/// The bench's observer: counts the results for the feed thread and hands everything on to
/// the run's own observer (the `websocket` run's HTTP feed; nothing for the others).
struct Watch<'a>(Arc<Progress>, &'a mut dyn Observer);

/// An observer that does nothing.
struct Nothing;

impl Observer for Nothing {}

/// `FRICTIOND_BENCH_FIFO=N`: the core thread runs SCHED_FIFO at priority N.
fn fifo_priority() -> Option<u8> {
    std::env::var("FRICTIOND_BENCH_FIFO")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&p| p > 0)
}

/// Puts the calling thread back on normal scheduling, so that the next run's threads do not
/// inherit SCHED_FIFO.
fn normal_scheduling() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: the parameter outlives the call; 0 is the calling thread.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
}

impl Observer for Watch<'_> {
    fn ready(&mut self) {
        // As `frictiond run` with `live.realtime_priority`: only the core thread runs
        // SCHED_FIFO, switched on once the other threads exist.
        if let Some(priority) = fifo_priority() {
            if let Err(e) = frictiond::systemd::set_realtime(priority) {
                eprintln!("SCHED_FIFO refused: {e}");
            }
        }
        self.0.ready.store(true, Ordering::SeqCst);
    }
    fn result(&mut self, result: &CycleResult, completed: Instant) {
        self.1.result(result, completed);
        self.0.results.fetch_add(1, Ordering::Relaxed);
    }
    fn status(&mut self, status: &daemon::LiveStatus) {
        self.1.status(status);
    }
}

/// CPU and wall time over the time the feed ran.
struct Window {
    wall_s: f64,
    process_cpu_s: f64,
    /// CPU time by thread name, largest first.
    threads: Vec<(String, f64)>,
}

impl Window {
    fn one_core_pct(&self) -> f64 {
        100.0 * self.process_cpu_s / self.wall_s
    }
    fn machine_pct(&self) -> f64 {
        self.one_core_pct() / cores() as f64
    }
    fn thread_line(&self) -> String {
        self.threads
            .iter()
            .filter(|(_, s)| *s >= 0.005 * self.wall_s)
            .map(|(n, s)| format!("{n} {:.0} %", 100.0 * s / self.wall_s))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// What a feed sent.
#[derive(Debug, Default, Clone, Copy)]
struct Fed {
    blocks: u64,
    block_errors: u64,
    /// Samples of all sampled channels in the sample blocks.
    samples: u64,
    /// Of those, cylinder-pressure samples.
    pressure_samples: u64,
    frames: u64,
    /// Blocks the feed sent more than 5 ms after they were due.
    late: u64,
    /// Frames the feed sent more than 5 ms after they were due.
    late_frames: u64,
}

/// One run of the daemon with a recording, fed by `feed` on another thread once the sources
/// are up. After the feed, the run goes on until no result has come for a second (the core
/// drains its queue), then the shutdown signal ends it.
fn drive(
    config: &Config,
    inputs: &Inputs,
    record_dir: &Path,
    name: &str,
    feed: impl FnOnce() -> Fed + Send,
) -> (RunSummary, Fed, Window) {
    drive_observed(config, inputs, record_dir, name, &mut Nothing, feed)
}

/// [`drive`] with `observer` seeing the run's results and status too.
fn drive_observed(
    config: &Config,
    inputs: &Inputs,
    record_dir: &Path,
    name: &str,
    observer: &mut dyn Observer,
    feed: impl FnOnce() -> Fed + Send,
) -> (RunSummary, Fed, Window) {
    reset_peak_rss();
    let record = RecordTo {
        dir: record_dir.join(name),
        prefix: name.into(),
        options: config.recorder_options(),
        queue_capacity: config.raw.live.logger_queue_items,
        attachments: vec![(
            "demo.toml".into(),
            "application/toml".into(),
            DEMO.as_bytes().to_vec(),
        )],
    };
    // FRICTIOND_BENCH_NO_RECORD=1 runs without the logger (to see what the recording costs).
    let record = std::env::var_os("FRICTIOND_BENCH_NO_RECORD")
        .is_none()
        .then_some(record);
    let options = RunOptions::from_config(config, record);
    let shutdown = Shutdown::new();
    let progress = Arc::new(Progress::default());
    let mut watch = Watch(progress.clone(), observer);
    std::thread::scope(|s| {
        let feeder = std::thread::Builder::new()
            .name("bench-feed".into())
            .spawn_scoped(s, || {
                while !progress.ready.load(Ordering::SeqCst) {
                    if progress.failed.load(Ordering::SeqCst) {
                        return None;
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
                let before = thread_cpu();
                let cpu0 = process_cpu();
                let t0 = Instant::now();
                let fed = feed();
                let wall_s = t0.elapsed().as_secs_f64();
                let process_cpu_s = process_cpu() - cpu0;
                let mut by_name: HashMap<String, f64> = HashMap::new();
                for (tid, (n, cpu)) in thread_cpu() {
                    let start = before.get(&tid).map_or(0.0, |b| b.1);
                    *by_name.entry(n).or_default() += cpu - start;
                }
                let mut threads: Vec<_> = by_name.into_iter().collect();
                threads.sort_by(|a, b| b.1.total_cmp(&a.1));
                // The core drains what is queued; then the run ends.
                let mut last = progress.results.load(Ordering::Relaxed);
                let mut quiet_since = Instant::now();
                while quiet_since.elapsed() < Duration::from_secs(1) {
                    std::thread::sleep(Duration::from_millis(50));
                    let now = progress.results.load(Ordering::Relaxed);
                    if now != last {
                        last = now;
                        quiet_since = Instant::now();
                    }
                }
                shutdown.trigger();
                Some((
                    fed,
                    Window {
                        wall_s,
                        process_cpu_s,
                        threads,
                    },
                ))
            })
            .expect("feed thread");
        let summary = daemon::run(config, inputs, &options, &shutdown, &mut watch);
        normal_scheduling();
        if summary.is_err() {
            progress.failed.store(true, Ordering::SeqCst);
        }
        let fed = feeder.join().expect("feed thread panicked");
        let summary = summary.expect("daemon run");
        let (fed, window) = fed.expect("feed");
        (summary, fed, window)
    })
}

/// The largest block of `config` (one revolution of every channel), with room to spare, as
/// `frictiond sim` sizes it.
fn max_block_bytes(config: &Config) -> usize {
    let samples = config.core.encoder.edges_per_rev as usize * config.core.channels.len().max(1);
    2 * (HEADER_LEN + 4 * config.core.channels.len() + 9 * samples + 4 * samples)
}

/// Pre-simulated blocks that repeat seamlessly: the lead-in and cycle 0 once, then the body
/// of `cycles` whole cycles again and again, shifted each time by the body's edges, record
/// time and sample block numbers.
struct Loop {
    prelude: Vec<Record>,
    body: Vec<Record>,
    edges: u64,
    duration_ns: i64,
    sample_blocks: u64,
    /// Of the channels in the sample blocks, how many are cylinder pressures.
    pressure_channels: usize,
    /// The channels in the sample blocks (sampled at every edge).
    sampled_channels: usize,
}

fn blocks_only(records: Vec<Record>) -> Vec<Record> {
    records
        .into_iter()
        .filter(|r| matches!(r, Record::Encoder(_) | Record::Samples(_)))
        .collect()
}

fn last_edge_time(records: &[Record]) -> i64 {
    records
        .iter()
        .rev()
        .find_map(|r| match r {
            Record::Encoder(b) => b.t_ns.last().copied(),
            _ => None,
        })
        .expect("an encoder block")
}

impl Loop {
    fn new(config: &Config, cycles: usize) -> Loop {
        let mut sim = Simulator::new(&config.core, &config.sim).expect("simulator");
        let mut prelude = Vec::new();
        sim.next_cycle(&mut prelude);
        let mut body = Vec::new();
        for _ in 0..cycles {
            sim.next_cycle(&mut body);
        }
        let prelude = blocks_only(prelude);
        let body = blocks_only(body);
        let edges = body
            .iter()
            .map(|r| match r {
                Record::Encoder(b) => b.t_ns.len() as u64,
                _ => 0,
            })
            .sum();
        let sample_blocks = body
            .iter()
            .filter(|r| matches!(r, Record::Samples(_)))
            .count() as u64;
        let pressure_channels = body
            .iter()
            .find_map(|r| match r {
                Record::Samples(b) => Some(
                    b.channels
                        .iter()
                        .filter(|&&c| {
                            config.core.channels[c as usize].kind == ChannelKind::CylinderPressure
                        })
                        .count(),
                ),
                _ => None,
            })
            .unwrap_or(0);
        let sampled_channels = body
            .iter()
            .find_map(|r| match r {
                Record::Samples(b) => Some(b.channels.len()),
                _ => None,
            })
            .unwrap_or(0);
        Loop {
            duration_ns: last_edge_time(&body) - last_edge_time(&prelude),
            prelude,
            body,
            edges,
            sample_blocks,
            pressure_channels,
            sampled_channels,
        }
    }

    fn bytes(&self) -> usize {
        self.prelude
            .iter()
            .chain(&self.body)
            .map(|r| match r {
                Record::Encoder(b) => 9 * b.t_ns.len(),
                Record::Samples(b) => 4 * b.data.len(),
                _ => 0,
            })
            .sum()
    }

    /// The samples of all channels in the body's sample blocks.
    fn body_samples(&self) -> u64 {
        self.body
            .iter()
            .map(|r| match r {
                Record::Samples(b) => b.data.len() as u64,
                _ => 0,
            })
            .sum()
    }

    /// Publishes the blocks, paced to `rate` samples per second, for `seconds`.
    fn publish(self, publisher: &mut ShmPublisher, rate: f64, seconds: f64) -> Fed {
        self.publish_counted(publisher, rate, seconds, &AtomicU64::new(0))
    }

    /// [`Loop::publish`], keeping the count of the samples sent in `sent`.
    fn publish_counted(
        mut self,
        publisher: &mut ShmPublisher,
        rate: f64,
        seconds: f64,
        sent: &AtomicU64,
    ) -> Fed {
        let mut fed = Fed::default();
        let t0 = Instant::now();
        let end = Duration::from_secs_f64(seconds);
        let mut send = |r: &Record, fed: &mut Fed| {
            // The block is due when the samples before it have taken their share of time.
            let due = Duration::from_secs_f64(fed.samples as f64 / rate);
            let now = t0.elapsed();
            if due > now {
                std::thread::sleep(due - now);
            } else if now - due > Duration::from_millis(5) {
                fed.late += 1;
            }
            match publisher.publish(r) {
                Ok(()) => fed.blocks += 1,
                Err(_) => fed.block_errors += 1,
            }
            if let Record::Samples(b) = r {
                fed.samples += b.data.len() as u64;
                fed.pressure_samples += (b.samples_per_channel * self.pressure_channels) as u64;
                sent.store(fed.samples, Ordering::Relaxed);
            }
        };
        for r in &self.prelude {
            send(r, &mut fed);
        }
        while t0.elapsed() < end {
            for r in &self.body {
                send(r, &mut fed);
            }
            // The next pass continues where this one ended.
            for r in &mut self.body {
                match r {
                    Record::Encoder(b) => {
                        b.first_edge += self.edges;
                        b.t_ns.iter_mut().for_each(|t| *t += self.duration_ns);
                    }
                    Record::Samples(b) => {
                        b.seq += self.sample_blocks;
                        match &mut b.clock {
                            SampleClock::Angle { first_edge } => *first_edge += self.edges,
                            SampleClock::Time { t0_ns, .. } => *t0_ns += self.duration_ns,
                        }
                    }
                    _ => {}
                }
            }
        }
        fed
    }
}

/// One line of the final table.
struct Row {
    name: String,
    seconds: f64,
    target: String,
    reached: String,
    lost: String,
    cpu: String,
    latency: String,
    rss_mb: f64,
}

/// The losses of a run: queue drops, sequence gaps, logger overflow, and what was sent but
/// never arrived.
fn losses(s: &RunSummary, sent_blocks: u64, sent_frames: u64) -> (u64, String) {
    let shm = s.shm.unwrap_or_default();
    let overflow = s.logger.as_ref().map_or(0, |l| l.status.overflow);
    let can_records = s.records.saturating_sub(shm.blocks);
    let missing_blocks = sent_blocks.saturating_sub(shm.blocks);
    let missing_frames = sent_frames.saturating_sub(can_records);
    let total = s.dropped + shm.seq_gaps + overflow + missing_blocks + missing_frames;
    (
        total,
        format!(
            "dropped {} / gaps {} ({} blocks) / overflow {} / not arrived {}",
            s.dropped,
            shm.seq_gaps,
            shm.missed_blocks,
            overflow,
            missing_blocks + missing_frames
        ),
    )
}

fn latency(s: &RunSummary) -> String {
    format!(
        "{:.0} / {:.0} / {:.0}",
        s.latency.p50_us, s.latency.p99_us, s.latency.max_us
    )
}

fn print_run(name: &str, s: &RunSummary, fed: &Fed, w: &Window) {
    let (_, lost) = losses(s, fed.blocks, fed.frames);
    println!("{name}:");
    println!(
        "  fed {:.1} s: {} blocks ({} errors, {} late > 5 ms), {:.1} M samples ({:.1} M cylinder pressure), {} CAN frames ({} late > 5 ms)",
        w.wall_s,
        fed.blocks,
        fed.block_errors,
        fed.late,
        fed.samples as f64 / 1e6,
        fed.pressure_samples as f64 / 1e6,
        fed.frames,
        fed.late_frames
    );
    println!(
        "  daemon: {} records, {} cycles ({} invalid); {lost}",
        s.records, s.cycles, s.counters.invalid_cycles
    );
    println!(
        "  latency (record that completes a cycle -> result): p50 {:.0} us, p99 {:.0} us, max {:.0} us over {} cycles",
        s.latency.p50_us, s.latency.p99_us, s.latency.max_us, s.latency.count
    );
    if let Some(l) = &s.logger {
        let bytes = l.summary.as_ref().map_or(0, |x| x.bytes);
        println!(
            "  recording: {} messages, {:.1} MB ({:.1} MB/s){}",
            l.status.written,
            bytes as f64 / 1e6,
            bytes as f64 / 1e6 / w.wall_s,
            l.status
                .error
                .as_ref()
                .map_or(String::new(), |e| format!(", error: {e}"))
        );
    }
    println!(
        "  CPU {:.0} % of one core, {:.0} % of the machine ({} cores); by thread: {}",
        w.one_core_pct(),
        w.machine_pct(),
        cores(),
        w.thread_line()
    );
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "  peak RSS {:.0} MB; load average after the run {}",
        peak_rss_mb(),
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
}

fn row(name: &str, s: &RunSummary, fed: &Fed, w: &Window, target: String, reached: String) -> Row {
    let (total, _) = losses(s, fed.blocks, fed.frames);
    Row {
        name: name.into(),
        seconds: w.wall_s,
        target,
        reached,
        lost: total.to_string(),
        cpu: format!("{:.0} % / {:.0} %", w.one_core_pct(), w.machine_pct()),
        latency: latency(s),
        rss_mb: peak_rss_mb(),
    }
}

/// A unique service name and the shared-memory input of a run.
fn shm_input(root: &Path, name: &str) -> ShmInput {
    ShmInput {
        service: format!("frictiond/bench-{}-{name}", std::process::id()),
        root: Some(root.to_path_buf()),
    }
}

/// The demo rig at real time for `seconds`.
fn realtime(root: &Path, rec: &Path, seconds: f64) -> Row {
    // Torque sampled at every edge (a sample-block channel): this run has no CAN.
    let config = config(DEMO, &["sim.torque_over_can=false"]);
    let shm = shm_input(root, "realtime");
    let inputs = Inputs {
        shm: Some(shm.clone()),
        can: Vec::new(),
        control: None,
    };
    let (s, fed, w) = drive(&config, &inputs, rec, "realtime", || {
        run_demo_rig(&config, &shm, seconds)
    });
    print_run(
        "realtime: demo rig (0.5 deg, 2000 rpm, the demo config's channels) at real time",
        &s,
        &fed,
        &w,
    );
    realtime_row("realtime demo rig", &s, &fed, &w)
}

/// The table row of a run at real time, with the sample rate it reached.
fn realtime_row(name: &str, s: &RunSummary, fed: &Fed, w: &Window) -> Row {
    let rate = fed.samples as f64 / w.wall_s / 1e6;
    row(
        name,
        s,
        fed,
        w,
        "real time".into(),
        format!("{rate:.2} M samples/s"),
    )
}

/// The `websocket` run's observer: stores when each cycle was completed (the arrival of its
/// completing record), then hands the result and the status to the HTTP server, as
/// `frictiond run` does.
struct ToHttp {
    feed: HttpFeed,
    /// By cycle: when its completing record arrived, and when the result reached the feed.
    completed: Arc<Mutex<HashMap<u64, (Instant, Instant)>>>,
}

impl Observer for ToHttp {
    fn result(&mut self, result: &CycleResult, completed: Instant) {
        lock(&self.completed).insert(result.cycle, (completed, Instant::now()));
        self.feed.result(result);
    }
    fn status(&mut self, status: &daemon::LiveStatus) {
        self.feed.status(status);
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// What one WebSocket client received: the cycle and when, for every message.
type Received = Vec<(u64, Instant)>;

/// The numbers of the `websocket` run.
struct WsRow {
    seconds: f64,
    clients: usize,
    max_updates_hz: f64,
    updates: usize,
    per_client_per_s: f64,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    skipped: u64,
    dropped_slow: u64,
    /// Clients whose last update was not the run's last result.
    missed_last: usize,
    /// Updates that came a period or more after their cycle: the held newest result sent once
    /// the stream was quiet for a period (the pacing rule), the run's last one included.
    quiet: usize,
    core_latency: String,
}

/// The demo rig at real time into `daemon::run`, every result handed to the HTTP server,
/// and `clients` WebSocket clients on /api/v1/stream in this process (their own runtime):
/// from the arrival of the record that completes a cycle to its result on each client.
fn websocket(root: &Path, rec: &Path, seconds: f64, clients: usize) -> (Row, WsRow) {
    let config = config(DEMO, &["sim.torque_over_can=false"]);
    let shm = shm_input(root, "websocket");
    let inputs = Inputs {
        shm: Some(shm.clone()),
        can: Vec::new(),
        control: None,
    };
    let mut options = HttpOptions::new(
        &config.http,
        &config.core.steady,
        vec![format!("shm {}", shm.service)],
    );
    options.listen = "127.0.0.1:0".parse().expect("address");
    let (server, feed) = frictiond::sinks::http::start(&options).expect("HTTP server");
    let url = format!("ws://{}/api/v1/stream", server.local_addr());
    let client_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("bench-ws-client")
        .enable_all()
        .build()
        .expect("client runtime");
    let tasks: Vec<_> = (0..clients)
        .map(|_| {
            let (mut ws, _) = client_rt
                .block_on(tokio_tungstenite::connect_async(&url))
                .expect("WebSocket connect");
            client_rt.spawn(async move {
                let mut got = Received::new();
                while let Some(Ok(m)) = ws.next().await {
                    let at = Instant::now();
                    if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
                        // Only the cycle number: the rest of the JSON is not looked at.
                        let cycle = serde_json::from_str::<serde_json::Value>(&t)
                            .ok()
                            .and_then(|v| v["cycle"].as_u64())
                            .expect("a result with its cycle");
                        got.push((cycle, at));
                    }
                }
                got
            })
        })
        .collect();
    let t0 = Instant::now();
    while feed.stream_counts().clients_accepted < clients as u64 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "clients not accepted"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let completed = Arc::new(Mutex::new(HashMap::new()));
    let mut observer = ToHttp {
        feed,
        completed: completed.clone(),
    };
    let (s, fed, w) = drive_observed(&config, &inputs, rec, "websocket", &mut observer, || {
        run_demo_rig(&config, &shm, seconds)
    });
    // The last result goes out once the stream has been quiet for a period; then the server
    // stops and the clients' streams end.
    std::thread::sleep(Duration::from_secs_f64(2.0 / options.max_updates_hz + 0.5));
    let counts = observer.feed.stream_counts();
    server.stop();
    let received: Vec<Received> = tasks
        .into_iter()
        .map(|t| client_rt.block_on(t).expect("client task"))
        .collect();
    client_rt.shutdown_timeout(Duration::from_millis(200));

    let completed = lock(&completed);
    let last_cycle = completed.keys().max().copied();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let (mut delays, mut from_feed): (Vec<f64>, Vec<f64>) = received
        .iter()
        .flatten()
        .filter_map(|(cycle, at)| {
            completed.get(cycle).map(|(c, h)| {
                (
                    ms(at.saturating_duration_since(*c)),
                    ms(at.saturating_duration_since(*h)),
                )
            })
        })
        .unzip();
    delays.sort_by(f64::total_cmp);
    from_feed.sort_by(f64::total_cmp);
    let q = |p: f64| quantile(&delays, p);
    let period_ms = 1e3 / options.max_updates_hz;
    let quiet = delays.iter().filter(|&&d| d >= period_ms).count();
    // The updates that went out at their arrival (not held for a quiet period).
    let at_once: Vec<f64> = delays.iter().copied().filter(|&d| d < period_ms).collect();
    let missed_last = received
        .iter()
        .filter(|r| r.last().map(|l| l.0) != last_cycle)
        .count();
    let stream_s = received
        .iter()
        .filter_map(|r| Some(r.last()?.1 - r.first()?.1))
        .max()
        .unwrap_or_default()
        .as_secs_f64()
        .max(1e-9);
    let ws = WsRow {
        seconds: w.wall_s,
        clients,
        max_updates_hz: options.max_updates_hz,
        updates: delays.len(),
        per_client_per_s: delays.len() as f64 / clients as f64 / stream_s,
        p50_ms: q(0.50),
        p99_ms: q(0.99),
        max_ms: delays.last().copied().unwrap_or(f64::NAN),
        skipped: counts.updates_skipped,
        dropped_slow: counts.clients_dropped_slow,
        missed_last,
        quiet,
        core_latency: latency(&s),
    };
    print_run(
        &format!(
            "websocket: demo rig at real time, {clients} WebSocket clients at most {} updates/s",
            options.max_updates_hz
        ),
        &s,
        &fed,
        &w,
    );
    println!(
        "  WebSocket (record that completes a cycle -> result on a client): p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms over {} updates; {:.2} updates per client per second; {} published, {} sent, {} skipped, {} clients dropped slow; {} clients without the last result; {} updates sent after a quiet period (a period or more late); from the hand-over to the HTTP feed to the client: p50 {:.2} ms, p99 {:.2} ms; the {} updates sent at once: p99 {:.2} ms, max {:.2} ms",
        ws.p50_ms, ws.p99_ms, ws.max_ms, ws.updates, ws.per_client_per_s, counts.published, counts.updates_sent, ws.skipped, ws.dropped_slow, ws.missed_last, ws.quiet, quantile(&from_feed, 0.5), quantile(&from_feed, 0.99),
        at_once.len(), quantile(&at_once, 0.99), at_once.last().copied().unwrap_or(f64::NAN)
    );
    let row = realtime_row("websocket demo rig", &s, &fed, &w);
    (row, ws)
}

/// The `mqtt` run's observer: the daemon's own fan-out with only its MQTT sink, as `frictiond
/// run` has it, and when each cycle was completed and handed over; and the floor's bare
/// client, with when it was handed each result.
struct ToMqtt {
    fanout: SinkFanout<fn()>,
    completed: Arc<Mutex<HashMap<u64, (Instant, Instant)>>>,
    bare: rumqttc::AsyncClient,
    floor_topic: String,
    floor_sent: Arc<Mutex<HashMap<u64, Instant>>>,
    /// Results the bare client's request channel refused.
    floor_refused: u64,
}

impl ToMqtt {
    fn ours(&mut self, result: &CycleResult, completed: Instant) {
        lock(&self.completed).insert(result.cycle, (completed, Instant::now()));
        self.fanout.result(result, completed);
    }
    fn floor(&mut self, result: &CycleResult) {
        lock(&self.floor_sent).insert(result.cycle, Instant::now());
        let payload = serde_json::to_vec(result).expect("result JSON");
        // A full request channel loses a floor sample; it is counted and printed.
        if self
            .bare
            .try_publish(
                self.floor_topic.as_str(),
                rumqttc::QoS::AtLeastOnce,
                false,
                payload,
            )
            .is_err()
        {
            self.floor_refused += 1;
        }
    }
}

impl Observer for ToMqtt {
    fn result(&mut self, result: &CycleResult, completed: Instant) {
        if result.cycle % 2 == 0 {
            self.ours(result, completed);
            self.floor(result);
        } else {
            self.floor(result);
            self.ours(result, completed);
        }
    }
    fn status(&mut self, status: &daemon::LiveStatus) {
        self.fanout.status(status);
    }
}

/// The `p` quantile of `sorted` (the nearest rank), NaN for none.
fn quantile(sorted: &[f64], p: f64) -> f64 {
    sorted
        .get(((sorted.len() as f64 * p).ceil() as usize).saturating_sub(1))
        .copied()
        .unwrap_or(f64::NAN)
}

/// p50, p99 and max of `v` (sorted here).
fn quantiles(v: &mut [f64]) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (quantile(v, 0.5), quantile(v, 0.99), quantile(v, 1.0))
}

/// The numbers of the `mqtt` run, in ms.
struct MqttRow {
    seconds: f64,
    delivered: usize,
    sent: u64,
    /// From the record that completes a cycle to the subscriber.
    from_record: (f64, f64, f64),
    /// From the hand-over of the result to the fan-out to the subscriber.
    from_handover: (f64, f64, f64),
    /// A bare rumqttc client's publish call to the subscriber.
    floor: (f64, f64, f64),
    floor_messages: usize,
    handed: usize,
    floor_refused: u64,
    core_latency: String,
}

/// The demo rig at real time into `daemon::run` with the MQTT sink on a private broker, and
/// the floor's bare client beside it. See the module's documentation.
fn mqtt(root: &Path, rec: &Path, seconds: f64) -> (Row, MqttRow) {
    let broker = broker::Broker::start(broker::BrokerConf::Anonymous);
    let address = format!("mqtt.broker=\"127.0.0.1:{}\"", broker.port);
    let config = config(
        DEMO,
        &[
            "sim.torque_over_can=false",
            "mqtt.enabled=true",
            &address,
            "mqtt.cycle_interval_ms=0",
            "mqtt.qos=1",
            "rig.name=\"bench\"",
        ],
    );
    let spec = config.mqtt.clone().expect("[mqtt] on");
    let cycle_topic = format!("{}/cycle", spec.topic_prefix);
    let floor_topic = format!("{}/floor", spec.topic_prefix);
    let sub = broker::Subscriber::start(broker.port, &format!("{}/#", spec.topic_prefix), None);
    sub.wait_subscribed();
    let (client, feed) = frictiond::sinks::mqtt::start(&spec).expect("MQTT sink");
    assert!(
        broker::wait_until(Duration::from_secs(10), || client.is_connected()),
        "the sink did not connect: {:?}",
        client.counters()
    );
    let shm = shm_input(root, "mqtt");
    let inputs = Inputs {
        shm: Some(shm.clone()),
        can: Vec::new(),
        control: None,
    };
    let mut fanout = SinkFanout::new(None, true, (|| {}) as fn());
    fanout.mqtt = Some(MqttOut::new(feed));
    let completed = Arc::new(Mutex::new(HashMap::new()));
    let floor_sent = Arc::new(Mutex::new(HashMap::new()));
    let floor_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("bench-mqtt-floor")
        .enable_all()
        .build()
        .expect("floor runtime");
    let mut options = rumqttc::MqttOptions::new("bench-floor", "127.0.0.1", broker.port);
    options
        .set_max_packet_size(1 << 20, 1 << 20)
        .set_inflight(64);
    let (bare, mut eventloop) = rumqttc::AsyncClient::new(options, 256);
    let mut net = rumqttc::NetworkOptions::new();
    net.set_tcp_nodelay(true);
    eventloop.set_network_options(net);
    let floor_up = Arc::new(AtomicBool::new(false));
    let up = floor_up.clone();
    floor_rt.spawn(async move {
        while let Ok(event) = eventloop.poll().await {
            if matches!(event, rumqttc::Event::Incoming(rumqttc::Packet::ConnAck(_))) {
                up.store(true, Ordering::SeqCst);
            }
        }
    });
    assert!(
        broker::wait_until(Duration::from_secs(10), || floor_up.load(Ordering::SeqCst)),
        "the floor's client did not connect"
    );
    let mut observer = ToMqtt {
        fanout,
        completed: completed.clone(),
        bare: bare.clone(),
        floor_topic: floor_topic.clone(),
        floor_sent: floor_sent.clone(),
        floor_refused: 0,
    };
    let (s, fed, w) = drive_observed(&config, &inputs, rec, "mqtt", &mut observer, || {
        run_demo_rig(&config, &shm, seconds)
    });
    let handed = lock(&completed).len();
    let all_in = broker::wait_until(Duration::from_secs(5), || {
        sub.count(&cycle_topic) >= handed && sub.count(&floor_topic) >= handed
    });
    if !all_in {
        // The missing ones would be the slowest: the quantiles below leave them out.
        println!(
            "  NOT ALL DELIVERED within 5 s of the run's end: {} of {handed} cycles, {} of {handed} floor messages ({} refused by the bare client)",
            sub.count(&cycle_topic),
            sub.count(&floor_topic),
            observer.floor_refused
        );
    }
    let sent = client.counters().cycles_sent;
    client.stop();
    let _ = bare.try_disconnect();
    floor_rt.shutdown_timeout(Duration::from_millis(500));

    let cycle_of = |payload: &str| {
        serde_json::from_str::<serde_json::Value>(payload)
            .ok()
            .and_then(|v| v["cycle"].as_u64())
            .expect("a result with its cycle")
    };
    let received: Vec<_> = sub
        .received()
        .into_iter()
        .filter(|r| r.topic == cycle_topic)
        .collect();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let (mut from_record, mut from_handover): (Vec<f64>, Vec<f64>) = {
        let completed = lock(&completed);
        received
            .iter()
            .filter_map(|r| {
                let (c, h) = completed.get(&cycle_of(&r.payload))?;
                Some((
                    ms(r.at.saturating_duration_since(*c)),
                    ms(r.at.saturating_duration_since(*h)),
                ))
            })
            .unzip()
    };

    let mut floor: Vec<f64> = {
        let sent = lock(&floor_sent);
        sub.received()
            .iter()
            .filter(|r| r.topic == floor_topic)
            .filter_map(|r| {
                let at = sent.get(&cycle_of(&r.payload))?;
                Some(ms(r.at.saturating_duration_since(*at)))
            })
            .collect()
    };

    let row_m = MqttRow {
        seconds: w.wall_s,
        delivered: from_record.len(),
        sent,
        from_record: quantiles(&mut from_record),
        from_handover: quantiles(&mut from_handover),
        floor_messages: floor.len(),
        handed,
        floor_refused: observer.floor_refused,
        floor: quantiles(&mut floor),
        core_latency: latency(&s),
    };
    print_run(
        "mqtt: demo rig at real time, every cycle to a broker at QoS 1",
        &s,
        &fed,
        &w,
    );
    let row = realtime_row("mqtt demo rig", &s, &fed, &w);
    (row, row_m)
}

/// Runs the demo rig at real time; counts what it published.
fn run_demo_rig(config: &Config, shm: &ShmInput, seconds: f64) -> Fed {
    let options = RigOptions {
        shm_service: shm.service.clone(),
        shm_root: shm.root.clone(),
        can: None,
        duration_s: Some(seconds),
    };
    let sampled = config
        .core
        .channels
        .iter()
        .filter(|c| match c.kind {
            ChannelKind::Temperature | ChannelKind::Speed => false,
            ChannelKind::Torque => !config.sim.torque_over_can,
            _ => true,
        })
        .count() as u64;
    let pressure = config.core.engine.cylinders as u64;
    let mut edges = 0u64;
    let summary = run_rig(config, &options, &Shutdown::new(), |t| {
        edges += t.edges_emitted
    })
    .expect("rig");
    Fed {
        blocks: summary.emitted.blocks,
        block_errors: summary.emitted.block_errors,
        samples: edges * sampled,
        pressure_samples: edges * pressure,
        late: summary.emitted.late,
        ..Fed::default()
    }
}

/// The 0.1 deg, 6000 rpm rig republished at `rate_m` M samples/s for `seconds`.
fn ingest(root: &Path, rec: &Path, name: &str, rate_m: f64, seconds: f64, sim: &Loop) -> Row {
    let config = ingest_config();
    let shm = shm_input(root, name);
    let inputs = Inputs {
        shm: Some(shm.clone()),
        can: Vec::new(),
        control: None,
    };
    let mut publisher = ShmPublisher::with_root(&shm.service, max_block_bytes(&config), Some(root))
        .expect("publisher");
    let body = Loop {
        prelude: sim.prelude.clone(),
        body: sim.body.clone(),
        ..*sim
    };
    let (s, fed, w) = drive(&config, &inputs, rec, name, || {
        body.publish(&mut publisher, rate_m * 1e6, seconds)
    });
    print_run(
        &format!(
            "{name}: 0.1 deg, 6000 rpm, the demo config's channels, paced at {rate_m} M samples/s"
        ),
        &s,
        &fed,
        &w,
    );
    let rate = fed.samples as f64 / w.wall_s / 1e6;
    let record_s = fed.samples as f64 / (7200.0 * 6.0 * 50.0);
    println!(
        "  reached {rate:.2} M samples/s ({:.2} M cylinder-pressure samples/s), {:.1} s of record time in {:.1} s",
        fed.pressure_samples as f64 / w.wall_s / 1e6,
        record_s,
        w.wall_s
    );
    let (p50, p99, max) = evaluation_floor(&config, sim);
    println!(
        "  floor: the core's own work on the record that completes a cycle, the same records on this thread with nothing beside it: p50 {p50:.0} us, p99 {p99:.0} us, max {max:.0} us"
    );
    row(
        name,
        &s,
        &fed,
        &w,
        format!("{rate_m} M samples/s"),
        format!("{rate:.2} M samples/s"),
    )
}

/// The latency's floor: the time `Core::push` takes for each record that completes a cycle
/// (the filter, the TDC and the work integrals of the cycle), with no transport, no logger
/// and nothing else on the machine. Returns p50, p99 and max (us).
fn evaluation_floor(config: &Config, sim: &Loop) -> (f64, f64, f64) {
    let mut out = Vec::new();
    let mut took = Vec::new();
    for _ in 0..3 {
        let mut core = frictiond::core::Core::new(&config.core).expect("core");
        for r in sim.prelude.iter().chain(&sim.body) {
            let before = out.len();
            let t = Instant::now();
            core.push(r, &mut out);
            let dt = t.elapsed().as_secs_f64() * 1e6;
            if out.len() > before {
                took.push(dt);
            }
        }
        out.clear();
    }
    took.sort_by(f64::total_cmp);
    let at = |q: f64| took[((took.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99), at(1.0))
}

fn ingest_config() -> Config {
    // The demo config's channels at every edge: four cylinder pressures, intake pressure, the
    // flange torque and the camshaft torque.
    config(
        DEMO,
        &[
            "encoder.ppr=3600",
            "sim.speed_rpm=6000.0",
            "sim.torque_over_can=false",
        ],
    )
}

/// 20,000 CAN frames per second for `seconds` with the demo rig's blocks at real time.
fn can(root: &Path, rec: &Path, seconds: f64, rate: f64) -> Row {
    let text = format!("{DEMO}{CAN}");
    let config = config(&text, &["sim.torque_over_can=true", CAN_SIGNALS]);
    let dbc = Dbc::load_all(&dbc_paths(&config_path(), &config.raw.can)).expect("DBC");
    let map = config.signal_map(&dbc).expect("signal map");
    let frames = frame_mix(&map);
    let shm = shm_input(root, "can");
    let bus = CanPort::InProcess(InProcessBus::new("inprocess0"));
    let inputs = Inputs {
        shm: Some(shm.clone()),
        can: vec![bus.clone()],
        control: None,
    };
    let (s, fed, w) = drive(&config, &inputs, rec, "can", || {
        std::thread::scope(|sc| {
            let rig = sc.spawn(|| run_demo_rig(&config, &shm, seconds));
            // `ready` comes once the CAN source has its receiver open: the first frame counts.
            let can = send_frames(&bus, &frames, rate, seconds);
            let rig = rig.join().expect("rig");
            Fed {
                frames: can.frames,
                late_frames: can.late_frames,
                ..rig
            }
        })
    });
    print_run(
        &format!("can: {rate:.0} frames/s over the in-process bus, demo rig blocks at real time"),
        &s,
        &fed,
        &w,
    );
    let can_records = s.records.saturating_sub(s.shm.unwrap_or_default().blocks);
    let counters = serde_json::to_value(&s.counters).unwrap_or_default();
    let mut can_counters = Vec::new();
    collect_can_counters("", &counters, &mut can_counters);
    println!(
        "  CAN: {} frames sent, {} arrived at the core ({:.0} frames/s); core counters: {}",
        fed.frames,
        can_records,
        can_records as f64 / w.wall_s,
        can_counters.join(", ")
    );
    for c in &s.can {
        println!("  source {}: {:?}", c.interface, c.counters);
    }
    row(
        "can + realtime rig",
        &s,
        &fed,
        &w,
        format!("{rate:.0} frames/s"),
        format!("{:.0} frames/s", can_records as f64 / w.wall_s),
    )
}

/// The core's counters about CAN and decoding, whatever their names become.
fn collect_can_counters(prefix: &str, v: &serde_json::Value, out: &mut Vec<String>) {
    if let serde_json::Value::Object(m) = v {
        for (k, v) in m {
            let key = format!("{prefix}{k}");
            if v.is_object() {
                collect_can_counters(&format!("{key}."), v, out);
            } else if ["can", "dbc", "decode", "frame", "scalar", "signal"]
                .iter()
                .any(|w| key.contains(w))
            {
                out.push(format!("{key} {v}"));
            }
        }
    }
}

/// Twenty frames that repeat: sixteen flange torque frames, one of each of the others.
fn frame_mix(map: &SignalMap) -> Vec<CanFrame> {
    let mut frames = Vec::new();
    for i in 0..16 {
        let torque = -42.0 + 0.5 * (i as f64 * 0.4).sin();
        frames.push(
            map.encode(
                "FLANGE_TORQUE",
                &[("Torque", torque), ("TorqueCounter", i as f64)],
            )
            .expect("torque frame"),
        );
    }
    let others: [(&str, &[(&str, f64)]); 4] = [
        ("TEMPERATURES", &[("OilSupply", 90.1), ("CoolantOut", 89.7)]),
        (
            "ENGINE_SPEED",
            &[("Speed", 2000.25), ("SpeedDemand", 2000.0)],
        ),
        (
            "TEMP_MUX",
            &[
                ("SensorGroup", 0.0),
                ("OilGallery", 92.0),
                ("OilSump", 95.5),
            ],
        ),
        ("AMBIENT", &[("AmbientTemperature", 21.5)]),
    ];
    for (message, values) in others {
        frames.push(map.encode(message, values).expect("frame"));
    }
    frames
}

/// Sends `frames` round and round at `rate` frames per second for `seconds`.
fn send_frames(port: &CanPort, frames: &[CanFrame], rate: f64, seconds: f64) -> Fed {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let mut tx = runtime.block_on(port.open_tx()).expect("CAN tx");
    let mut fed = Fed::default();
    let t0 = Instant::now();
    let total = (rate * seconds) as u64;
    while fed.frames < total {
        let due = Duration::from_secs_f64(fed.frames as f64 / rate);
        let now = t0.elapsed();
        if due > now {
            std::thread::sleep(due - now);
        } else if now - due > Duration::from_millis(5) {
            fed.late_frames += 1;
        }
        let f = &frames[(fed.frames % frames.len() as u64) as usize];
        if runtime.block_on(tx.send(f)).is_ok() {
            fed.frames += 1;
        } else {
            fed.block_errors += 1;
            fed.frames += 1;
        }
    }
    fed
}

/// The heaviest rig the shipped configs describe (`config/rig.toml`, `config/demo.toml`): four
/// cylinders, 720 ppr with one edge per pulse (0.5 deg), six channels sampled at every edge
/// (four cylinder pressures, the intake pressure, the flange torque), at 6000 rpm: 72,000
/// edges and 432,000 samples a second, 50 cycles a second; on CAN the flange torque at 1 kHz
/// and the temperatures at 10 Hz (the simulator's rates), 1,010 frames a second.
fn heaviest_config() -> Config {
    let text = format!("{DEMO}{CAN}");
    config(
        &text,
        &[
            "sim.speed_rpm=6000.0",
            "sim.torque_over_can=false",
            // The flange torque is in the blocks: its CAN frames go through the queue, the
            // sequencer, the logger and the decode stage, but feed no channel.
            LOAD_CAN_SIGNALS,
            // Files of a minute of record time, which the run deletes once closed (the disk).
            "record.max_file_duration_s=60.0",
        ],
    )
}

/// The mapping of the `load` and `soak` runs: the shipped DBC's signals except the flange
/// torque (which these runs sample at every edge).
const LOAD_CAN_SIGNALS: &str = r#"can.signals=[{ message = "TEMPERATURES", signal = "OilSupply", channel = "oil_supply" }, { message = "TEMPERATURES", signal = "CoolantOut", channel = "coolant_out" }, { message = "ENGINE_SPEED", signal = "Speed", channel = "dyno_speed" }, { message = "TEMP_MUX", signal = "OilGallery", channel = "oil_gallery" }, { message = "TEMP_MUX", signal = "OilSump", channel = "oil_sump" }, { message = "TEMP_MUX", signal = "MainBearing1", channel = "bearing1" }, { message = "TEMP_MUX", signal = "MainBearing2", channel = "bearing2" }, { message = "AMBIENT", signal = "AmbientTemperature", channel = "ambient" },]"#;

/// The rig's CAN traffic in its proportions: 100 flange torque frames (1 kHz) to one
/// temperature frame (10 Hz).
fn rig_frames(map: &SignalMap) -> Vec<CanFrame> {
    let mut frames = Vec::new();
    for i in 0..100 {
        let torque = -42.0 + 0.5 * (i as f64 * 0.4).sin();
        frames.push(
            map.encode(
                "FLANGE_TORQUE",
                &[("Torque", torque), ("TorqueCounter", (i % 16) as f64)],
            )
            .expect("torque frame"),
        );
    }
    frames.push(
        map.encode("TEMPERATURES", &[("OilSupply", 90.1), ("CoolantOut", 89.7)])
            .expect("temperature frame"),
    );
    frames
}

/// One sample of the process's resources.
#[derive(Debug, Clone, Copy)]
struct Resources {
    /// Simulated (record) time at the sample, s.
    record_s: f64,
    rss_mb: f64,
    /// Of the RSS: the process's own memory (heap, stacks) and the shared memory it maps
    /// (iceoryx2's segments, which count as they are touched).
    anon_mb: f64,
    shmem_mb: f64,
    fds: usize,
    threads: usize,
}

fn resources(record_s: f64) -> Resources {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let mb = |key: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or(0.0, |kb| kb / 1024.0)
    };
    let count = |p: &str| std::fs::read_dir(p).map_or(0, |d| d.count());
    Resources {
        record_s,
        rss_mb: mb("VmRSS:"),
        anon_mb: mb("RssAnon:"),
        shmem_mb: mb("RssShmem:"),
        fds: count("/proc/self/fd"),
        threads: count("/proc/self/task"),
    }
}

/// Deletes the closed recordings in `dir` (all but the newest file) and returns their bytes.
fn delete_closed(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut files: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    // The names end in the file's number: the last one is being written.
    files.sort();
    files.pop();
    files
        .iter()
        .map(|p| {
            let bytes = std::fs::metadata(p).map_or(0, |m| m.len());
            let _ = std::fs::remove_file(p);
            bytes
        })
        .sum()
}

/// The bytes of the files in `dir`.
fn dir_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir).map_or(0, |d| {
        d.flatten()
            .filter_map(|e| e.metadata().ok())
            .map(|m| m.len())
            .sum()
    })
}

/// Least-squares slope of `y` over `x` (per unit of x).
fn slope(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx) * (a - mx)).sum();
    if sxx > 0.0 {
        sxy / sxx
    } else {
        0.0
    }
}

/// A client that reads the HTTP API as the operator page does (status, trend and the latest
/// result once a second each, traces every 2 s, /metrics every 5 s), with one GET per
/// connection; counts the answers by status code.
fn poll_like_the_page(addr: std::net::SocketAddr, stop: &AtomicBool) -> HashMap<u16, u64> {
    use std::io::{Read, Write};
    let mut codes: HashMap<u16, u64> = HashMap::new();
    let mut tick = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let mut paths = vec!["/api/v1/status", "/api/v1/trend", "/api/v1/latest"];
        if tick % 2 == 0 {
            paths.push("/api/v1/traces");
        }
        if tick % 5 == 0 {
            paths.push("/metrics");
        }
        for path in paths {
            let code = std::net::TcpStream::connect(addr)
                .and_then(|mut s| {
                    s.set_read_timeout(Some(Duration::from_secs(5)))?;
                    write!(
                        s,
                        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
                    )?;
                    let mut body = Vec::new();
                    s.read_to_end(&mut body)?;
                    Ok(String::from_utf8_lossy(&body)
                        .split_whitespace()
                        .nth(1)
                        .and_then(|c| c.parse().ok())
                        .unwrap_or(0))
                })
                .unwrap_or(0);
            *codes.entry(code).or_default() += 1;
        }
        tick += 1;
        std::thread::sleep(Duration::from_secs(1));
    }
    codes
}

/// The heaviest rig at `factor` times its rate (blocks and CAN frames) for `seconds` of wall
/// time, recording on, the process's RSS, open files and threads sampled every
/// `sample_record_s` of record time. With `http`, the results and status go to the HTTP
/// server, one WebSocket client reads the stream and one client polls the API like the page.
fn sustained(
    root: &Path,
    rec: &Path,
    name: &str,
    factor: f64,
    seconds: f64,
    sample_record_s: f64,
    http: bool,
) -> Row {
    let config = heaviest_config();
    let dbc = Dbc::load_all(&dbc_paths(&config_path(), &config.raw.can)).expect("DBC");
    let map = config.signal_map(&dbc).expect("signal map");
    let frames = rig_frames(&map);
    let t = Instant::now();
    let sim = &Loop::new(&config, 200);
    let record_rate = sim.body_samples() as f64 / (sim.duration_ns as f64 * 1e-9);
    println!(
        "{name}: pre-simulated 201 cycles of the 0.5 deg, 6000 rpm rig in {:.1} s ({:.0} samples per record second)",
        t.elapsed().as_secs_f64(),
        record_rate
    );
    let shm = shm_input(root, name);
    let bus = CanPort::InProcess(InProcessBus::new("inprocess0"));
    let inputs = Inputs {
        shm: Some(shm.clone()),
        can: vec![bus.clone()],
        control: None,
    };
    let mut publisher = ShmPublisher::with_root(&shm.service, max_block_bytes(&config), Some(root))
        .expect("publisher");
    let frame_rate = factor * 1010.0;

    // The HTTP side of the soak.
    let mut server = None;
    let mut observer: Box<dyn Observer> = Box::new(Nothing);
    let ws_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("bench-ws-client")
        .enable_all()
        .build()
        .expect("client runtime");
    let mut ws_task = None;
    let mut addr = None;
    if http {
        let mut options = HttpOptions::new(
            &config.http,
            &config.core.steady,
            vec![format!("shm {}", shm.service)],
        );
        options.listen = "127.0.0.1:0".parse().expect("address");
        let (srv, feed) = frictiond::sinks::http::start(&options).expect("HTTP server");
        let url = format!("ws://{}/api/v1/stream", srv.local_addr());
        addr = Some(srv.local_addr());
        let (mut ws, _) = ws_rt
            .block_on(tokio_tungstenite::connect_async(&url))
            .expect("WebSocket connect");
        ws_task = Some(ws_rt.spawn(async move {
            let mut n = 0u64;
            while let Some(Ok(m)) = ws.next().await {
                if m.is_text() {
                    n += 1;
                }
            }
            n
        }));
        // The sink fan-out of `frictiond run` with only the HTTP feed on: results, traces,
        // points and status reach the server as in the daemon.
        let mut fanout = SinkFanout::new(None, true, || {});
        fanout.http = Some(feed);
        observer = Box::new(fanout);
        server = Some(srv);
    }

    let samples = &AtomicU64::new(0);
    let done = &AtomicBool::new(false);
    let dir = &rec.join(name);
    let mut trace: Vec<Resources> = Vec::new();
    let mut deleted_bytes = 0u64;
    let mut codes = HashMap::new();
    let (s, fed, w) = drive_observed(&config, &inputs, rec, name, observer.as_mut(), || {
        std::thread::scope(|sc| {
            let sampler = sc.spawn(|| {
                let mut out = vec![resources(0.0)];
                let mut deleted = 0u64;
                let mut next = sample_record_s;
                while !done.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(100));
                    let record_s = samples.load(Ordering::Relaxed) as f64 / record_rate;
                    if record_s >= next {
                        deleted += delete_closed(dir);
                        let r = resources(record_s);
                        println!(
                            "  {:>6.1} min of record time: RSS {:.1} MB (own {:.1}, shared memory {:.1}), {} open files, {} threads",
                            r.record_s / 60.0,
                            r.rss_mb,
                            r.anon_mb,
                            r.shmem_mb,
                            r.fds,
                            r.threads
                        );
                        out.push(r);
                        next += sample_record_s;
                    }
                }
                (out, deleted)
            });
            let poller = addr.map(|a| sc.spawn(move || poll_like_the_page(a, done)));
            let can = sc.spawn(|| send_frames(&bus, &frames, frame_rate, seconds));
            let body = Loop {
                prelude: sim.prelude.clone(),
                body: sim.body.clone(),
                ..*sim
            };
            let fed = body.publish_counted(&mut publisher, factor * record_rate, seconds, samples);
            let can = can.join().expect("CAN sender");
            done.store(true, Ordering::Relaxed);
            let (out, deleted) = sampler.join().expect("sampler");
            trace = out;
            deleted_bytes = deleted;
            if let Some(p) = poller {
                codes = p.join().expect("poller");
            }
            Fed {
                frames: can.frames,
                late_frames: can.late_frames,
                ..fed
            }
        })
    });
    let after = resources(fed.samples as f64 / record_rate);
    print_run(
        &format!(
            "{name}: the heaviest rig (0.5 deg, 6000 rpm, {} sampled channels, 1,010 CAN frames/s) at {factor} times its rate{}",
            sim.sampled_channels,
            if http { ", HTTP server, one WebSocket client, one client polling like the page" } else { "" }
        ),
        &s,
        &fed,
        &w,
    );
    let record_s = fed.samples as f64 / record_rate;
    let can_records = s.records.saturating_sub(s.shm.unwrap_or_default().blocks);
    println!(
        "  reached {:.2} M samples/s ({:.1} times the rig), {:.0} cycles/s, {:.0} CAN frames/s arrived of {:.0} sent/s; {:.1} min of record time in {:.1} s; {:.1} GB recorded (closed files deleted during the run)",
        fed.samples as f64 / w.wall_s / 1e6,
        record_s / w.wall_s,
        s.cycles as f64 / w.wall_s,
        can_records as f64 / w.wall_s,
        fed.frames as f64 / w.wall_s,
        record_s / 60.0,
        w.wall_s,
        (deleted_bytes + delete_closed(dir) + dir_bytes(dir)) as f64 / 1e9
    );
    if let (Some(srv), Some(task)) = (server, ws_task) {
        std::thread::sleep(Duration::from_millis(500));
        srv.stop();
        let n = ws_rt.block_on(task).expect("WebSocket client");
        let mut codes: Vec<_> = codes.into_iter().collect();
        codes.sort();
        println!(
            "  HTTP: {n} WebSocket messages; the page-like poller's answers by status: {codes:?}"
        );
    }
    ws_rt.shutdown_timeout(Duration::from_millis(200));
    // Resources: first, last, max; growth per hour of record time after the first sample (the
    // warm-up: buffers, the first file, the thread pools).
    let first = trace.first().copied().unwrap_or(after);
    let last = trace.last().copied().unwrap_or(after);
    let steady: &[Resources] = if trace.len() > 2 { &trace[1..] } else { &trace };
    let x: Vec<f64> = steady.iter().map(|r| r.record_s / 3600.0).collect();
    let per_hour =
        |f: &dyn Fn(&Resources) -> f64| slope(&x, &steady.iter().map(f).collect::<Vec<_>>());
    let max = |f: &dyn Fn(&Resources) -> f64| trace.iter().map(f).fold(f64::MIN, f64::max);
    println!(
        "  resources over {} samples (every {:.0} s of record time): RSS first {:.1} / after warm-up {:.1} / last {:.1} / max {:.1} MB, growth {:+.2} MB per hour of record time; of it the process's own memory (RssAnon) {:.1} / {:.1} / {:.1} / max {:.1} MB, {:+.2} MB per hour, and mapped shared memory (RssShmem) {:.1} / {:.1} / {:.1} / max {:.1} MB; open files {} / {} / max {:.0}, {:+.2} per hour; threads {} / {} / max {:.0}, {:+.2} per hour; after the run: RSS {:.1} MB, {} open files, {} threads",
        trace.len(),
        sample_record_s,
        first.rss_mb,
        steady.first().map_or(0.0, |r| r.rss_mb),
        last.rss_mb,
        max(&|r| r.rss_mb),
        per_hour(&|r| r.rss_mb),
        first.anon_mb,
        steady.first().map_or(0.0, |r| r.anon_mb),
        last.anon_mb,
        max(&|r| r.anon_mb),
        per_hour(&|r| r.anon_mb),
        first.shmem_mb,
        steady.first().map_or(0.0, |r| r.shmem_mb),
        last.shmem_mb,
        max(&|r| r.shmem_mb),
        first.fds,
        last.fds,
        max(&|r| r.fds as f64),
        per_hour(&|r| r.fds as f64),
        first.threads,
        last.threads,
        max(&|r| r.threads as f64),
        per_hour(&|r| r.threads as f64),
        after.rss_mb,
        after.fds,
        after.threads
    );
    // The second half alone: whether what the first half built up still grows.
    let half: Vec<&Resources> = trace
        .iter()
        .filter(|r| r.record_s >= 0.5 * record_s)
        .collect();
    if half.len() > 2 {
        let x: Vec<f64> = half.iter().map(|r| r.record_s / 3600.0).collect();
        let y = |f: &dyn Fn(&Resources) -> f64| half.iter().map(|r| f(r)).collect::<Vec<_>>();
        let range = |f: &dyn Fn(&Resources) -> f64| {
            let v = y(f);
            (
                v.iter().copied().fold(f64::MAX, f64::min),
                v.iter().copied().fold(f64::MIN, f64::max),
            )
        };
        let (lo, hi) = range(&|r| r.rss_mb);
        println!(
            "  second half ({} samples from {:.0} min): RSS {lo:.1} to {hi:.1} MB, {:+.2} MB per hour (own memory {:+.2} MB per hour); open files {:+.2}, threads {:+.2} per hour",
            half.len(),
            half[0].record_s / 60.0,
            slope(&x, &y(&|r| r.rss_mb)),
            slope(&x, &y(&|r| r.anon_mb)),
            slope(&x, &y(&|r| r.fds as f64)),
            slope(&x, &y(&|r| r.threads as f64)),
        );
    }
    row(
        name,
        &s,
        &fed,
        &w,
        format!("{:.2} M samples/s", factor * record_rate / 1e6),
        format!("{:.2} M samples/s", fed.samples as f64 / w.wall_s / 1e6),
    )
}

fn main() {
    let names: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let wanted = |n: &str| names.is_empty() || names.iter().any(|a| a == n);
    let quick = env_f64("FRICTIOND_BENCH_SECONDS");
    let ingest_s = quick.unwrap_or(60.0);
    let cap = |s: f64| quick.map_or(s, |q| q.min(s));
    let rate_m = env_f64("FRICTIOND_BENCH_RATE_M").unwrap_or(10.0);
    let push = env_f64("FRICTIOND_BENCH_PUSH").unwrap_or(2.0);

    let dir =
        TempDir(std::env::temp_dir().join(format!("frictiond-bench-live-{}", std::process::id())));
    let _ = std::fs::remove_dir_all(&dir.0);
    let root = dir.0.join("iceoryx2");
    let rec = dir.0.join("rec");
    std::fs::create_dir_all(&root).expect("iceoryx2 root");
    std::fs::create_dir_all(&rec).expect("recording folder");
    println!(
        "live path, {} cores shared by the feed, the shared-memory thread, the core and the logger; recording zstd MCAP; core thread {}",
        cores(),
        fifo_priority().map_or("normal scheduling".to_string(), |p| format!("SCHED_FIFO {p}"))
    );
    // The load of other processes on the machine skews every number here: print it.
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average before the runs: {}", load.trim());

    let mut rows = Vec::new();
    if wanted("realtime") {
        rows.push(realtime(&root, &rec, cap(20.0)));
        let _ = std::fs::remove_dir_all(rec.join("realtime"));
    }
    if wanted("ingest") || wanted("push") {
        let t = Instant::now();
        let sim = Loop::new(&ingest_config(), 200);
        println!(
            "pre-simulated 201 cycles of the 0.1 deg, 6000 rpm rig in {:.1} s: {} blocks, {:.0} MB in memory, {:.2} s of record time per loop",
            t.elapsed().as_secs_f64(),
            sim.prelude.len() + sim.body.len(),
            sim.bytes() as f64 / 1e6,
            sim.duration_ns as f64 * 1e-9
        );
        if wanted("ingest") {
            rows.push(ingest(&root, &rec, "ingest", rate_m, ingest_s, &sim));
            let _ = std::fs::remove_dir_all(rec.join("ingest"));
        }
        if wanted("push") {
            let name = format!("push x{push}");
            rows.push(ingest(&root, &rec, &name, rate_m * push, cap(20.0), &sim));
            let _ = std::fs::remove_dir_all(rec.join(&name));
        }
    }
    if wanted("can") {
        rows.push(can(&root, &rec, cap(10.0), 20_000.0));
        let _ = std::fs::remove_dir_all(rec.join("can"));
    }
    // `load` and `soak` run only when named (they take 10 and 6 minutes).
    let named = |n: &str| names.iter().any(|a| a == n);
    let factor = env_f64("FRICTIOND_BENCH_FACTOR").unwrap_or(10.0);
    if named("load") {
        rows.push(sustained(
            &root,
            &rec,
            "load",
            factor,
            quick.unwrap_or(600.0),
            120.0,
            false,
        ));
        let _ = std::fs::remove_dir_all(rec.join("load"));
    }
    if named("soak") {
        // One hour of record time at `factor` times real time.
        let seconds = quick.unwrap_or(3600.0 / factor);
        rows.push(sustained(&root, &rec, "soak", factor, seconds, 120.0, true));
        let _ = std::fs::remove_dir_all(rec.join("soak"));
    }
    let mut mq = None;
    if wanted("mqtt") {
        let (row, m) = mqtt(&root, &rec, cap(30.0));
        rows.push(row);
        mq = Some(m);
        let _ = std::fs::remove_dir_all(rec.join("mqtt"));
    }
    let mut ws = None;
    if wanted("websocket") {
        let (row, w) = websocket(&root, &rec, cap(30.0), 10);
        rows.push(row);
        ws = Some(w);
        let _ = std::fs::remove_dir_all(rec.join("websocket"));
    }

    println!();
    println!(
        "{:<20} {:>6} {:>18} {:>18} {:>6} {:>17} {:>20} {:>8}",
        "run",
        "s",
        "target",
        "reached",
        "lost",
        "CPU core/machine",
        "latency p50/p99/max",
        "peak RSS"
    );
    for r in &rows {
        println!(
            "{:<20} {:>6.1} {:>18} {:>18} {:>6} {:>17} {:>17} us {:>5.0} MB",
            r.name, r.seconds, r.target, r.reached, r.lost, r.cpu, r.latency, r.rss_mb
        );
    }
    if let Some(w) = ws {
        println!();
        println!(
            "websocket: last record of a cycle -> result on a WebSocket client ({} clients, max_updates_hz {}, {:.1} s)",
            w.clients, w.max_updates_hz, w.seconds
        );
        println!(
            "{:>9} {:>9} {:>9} {:>8} {:>16} {:>8} {:>13} {:>12} {:>7} {:>24}",
            "p50 ms",
            "p99 ms",
            "max ms",
            "updates",
            "updates/client/s",
            "skipped",
            "dropped slow",
            "missed last",
            "quiet",
            "core p50/p99/max us"
        );
        println!(
            "{:>9.2} {:>9.2} {:>9.2} {:>8} {:>16.2} {:>8} {:>13} {:>12} {:>7} {:>24}",
            w.p50_ms,
            w.p99_ms,
            w.max_ms,
            w.updates,
            w.per_client_per_s,
            w.skipped,
            w.dropped_slow,
            w.missed_last,
            w.quiet,
            w.core_latency
        );
    }
    if let Some(m) = mq {
        println!();
        println!(
            "mqtt: cycle -> delivery to a subscriber through mosquitto on loopback, QoS 1, every cycle ({} of {} results delivered, {} acknowledged; floor: {} delivered, {} refused; {:.1} s)",
            m.delivered, m.handed, m.sent, m.floor_messages, m.floor_refused, m.seconds
        );
        println!(
            "{:<44} {:>9} {:>9} {:>9}",
            "from", "p50 ms", "p99 ms", "max ms"
        );
        for (name, q) in [
            ("the record that completes the cycle", m.from_record),
            ("the result handed to the fan-out", m.from_handover),
            (
                &*format!("floor: a bare rumqttc client ({} msgs)", m.floor_messages),
                m.floor,
            ),
        ] {
            println!("{name:<44} {:>9.3} {:>9.3} {:>9.3}", q.0, q.1, q.2);
        }
        println!(
            "hand-over to delivery against the floor: p50 {:.2}x, p99 {:.2}x; core p50/p99/max {} us",
            m.from_handover.0 / m.floor.0,
            m.from_handover.1 / m.floor.1,
            m.core_latency
        );
    }
}
