//! What a live command starts besides the pipeline: the CAN ports of the config, the HTTP and
//! Foxglove servers feeding the [`SinkFanout`], and the closing summary.

use std::io::{self, Write};

use anyhow::anyhow;
use frictiond::config::Config;
use frictiond::daemon;
use frictiond::daemon::fanout::SinkFanout;
use frictiond::sinks::{console, foxglove, http, mqtt};
use frictiond::sources::can::{self, CanPort};

use crate::failure::{runtime, usage, Failure};

/// The CAN ports of `live.can_interfaces` (`inprocess` only in `demo`).
pub fn can_ports(config: &Config) -> Result<Vec<CanPort>, Failure> {
    let names = &config.raw.live.can_interfaces;
    if names.is_empty() {
        return Ok(Vec::new());
    }
    if names.iter().any(|n| n == "inprocess") {
        return Err(usage(anyhow!(
            "live.can_interfaces: \"inprocess\" is the bus inside `frictiond demo`; a separate daemon cannot share it"
        )));
    }
    names
        .iter()
        .map(|n| {
            let port = kernel_port(&format!("live.can_interfaces = {names:?}"), n.clone())?;
            if !can::interface_exists(n) {
                tracing::warn!(interface = %n, "no such CAN interface yet; waiting for it to appear");
            }
            Ok(port)
        })
        .collect()
}

/// A SocketCAN port, or the error that this kernel has none (`what` names the setting).
pub fn kernel_port(what: &str, interface: String) -> Result<CanPort, Failure> {
    if !can::kernel_can_available() {
        return Err(runtime(anyhow!(
            "{what}: this kernel has no SocketCAN (AF_CAN is refused); load the can and can-raw modules (`frictiond demo` runs over an in-process bus instead)"
        )));
    }
    Ok(CanPort::Kernel { interface })
}

/// Starts the HTTP server of `[http]` (unless it is off) and prints its address; the
/// feed goes to the console, which hands it the results and the status. With `control`
/// (a run whose core takes commands) and `[http.control]` on, the control endpoints send
/// their commands to the returned receiver.
pub fn start_http<F: FnMut()>(
    config: &Config,
    sources: Vec<String>,
    console: &mut SinkFanout<F>,
    control: bool,
) -> Result<
    (
        Option<http::HttpServer>,
        Option<daemon::control::ControlReceiver>,
    ),
    Failure,
> {
    let spec = &config.http;
    if !spec.enabled {
        eprintln!("http: off (http.enabled = false)");
        return Ok((None, None));
    }
    let mut options = http::HttpOptions::new(&config.http, &config.core.steady, sources);
    let mut receiver = None;
    match (&spec.control_token, control) {
        (Some(token), true) => {
            let (tx, rx) = daemon::control::channel();
            options.control = Some((token.clone(), tx));
            receiver = Some(rx);
            eprintln!("http: control endpoints on (token from http.control.token_file)");
        }
        (Some(_), false) => eprintln!("http: control endpoints off: this mode takes no commands"),
        (None, _) => {}
    }
    if let Some(w) = spec.exposure_warning() {
        eprintln!("warning: {w}");
        tracing::warn!("{w}");
    }
    let (server, feed) = match http::start(&options) {
        Ok(x) => x,
        // The measurement and the recording matter more than the page: the run goes on.
        Err(e @ http::HttpError::Bind { .. }) => {
            eprintln!("warning: {e}; running without the HTTP server");
            tracing::warn!("{e}; running without the HTTP server");
            return Ok((None, None));
        }
        Err(e) => return Err(runtime(e)),
    };
    eprintln!("http: listening on {}", server.page_url());
    console.http = Some(feed);
    Ok((Some(server), receiver))
}

/// Starts the Foxglove server of `[foxglove]` (unless it is off) and prints its address; the
/// feed goes to the console, which hands it the records, results and traces.
pub fn start_foxglove<F: FnMut()>(
    config: &Config,
    console: &mut SinkFanout<F>,
) -> Result<Option<foxglove::FoxgloveServer>, Failure> {
    let spec = &config.foxglove;
    if !spec.enabled {
        eprintln!("foxglove: off (foxglove.enabled = false)");
        return Ok(None);
    }
    if let Some(w) = spec.exposure_warning() {
        eprintln!("warning: {w}");
        tracing::warn!("{w}");
    }
    let (server, feed) = match foxglove::start(&foxglove::FoxgloveOptions::from_spec(spec)) {
        Ok(x) => x,
        // As with HTTP: the measurement and the recording go on without the live view.
        Err(e @ foxglove::FoxgloveError::Bind { .. }) => {
            eprintln!("warning: {e}; running without the Foxglove server");
            tracing::warn!("{e}; running without the Foxglove server");
            return Ok(None);
        }
        Err(e) => return Err(runtime(e)),
    };
    eprintln!("foxglove: {}", server.url());
    console.foxglove = Some(feed);
    Ok(Some(server))
}

/// Starts the MQTT sink of `[mqtt]` (unless it is off); its feed goes to the fan-out. A broker
/// that is down or refuses the credentials does not stop the run: the sink retries and says so.
pub fn start_mqtt<F: FnMut()>(
    config: &Config,
    console: &mut SinkFanout<F>,
) -> Result<Option<mqtt::MqttClient>, Failure> {
    let Some(spec) = &config.mqtt else {
        return Ok(None);
    };
    let (client, feed) = mqtt::start(spec).map_err(usage)?;
    eprintln!(
        "mqtt: publishing to {} under {}/ (cycle, point, alarm, status)",
        spec.broker, spec.topic_prefix
    );
    console.mqtt = Some(frictiond::daemon::fanout::MqttOut::new(feed));
    Ok(Some(client))
}

/// Stops the MQTT sink (the retained status goes offline) and prints what it sent.
pub fn stop_mqtt(client: Option<mqtt::MqttClient>) {
    let Some(client) = client else {
        return;
    };
    let c = client.counters();
    client.stop();
    eprintln!(
        "mqtt: {} cycles, {} points, {} alarms sent; {} points dropped, {} waiting; {} connects{}",
        c.cycles_sent,
        c.points_sent,
        c.alarms_sent,
        c.points_dropped,
        c.points_queued_now,
        c.connects,
        c.last_error
            .map(|e| format!("; last error: {e}"))
            .unwrap_or_default()
    );
}

/// The run's summary once the fan-out has flushed its results, or why they could not be
/// written.
pub fn finish_results<F: FnMut()>(
    fanout: SinkFanout<F>,
) -> Result<console::ResultsSummary, Failure> {
    fanout
        .finish()
        .map_err(|e| runtime(anyhow!("cannot write the results: {e}")))
}

/// Prints the end-of-run report of a live run.
pub fn print_run_summary(
    what: &str,
    all: &console::ResultsSummary,
    s: &frictiond::daemon::RunSummary,
) {
    let _ = io::stdout().flush();
    eprint!("\n{what} summary: {}", all.render());
    if let Some(line) = console::counters_line(&s.counters) {
        eprintln!("  {line}");
    }
    eprintln!(
        "  {} records, {} dropped at the core's queue; latency last record to result: p50 {:.0} us, p99 {:.0} us, max {:.0} us ({} cycles)",
        s.records, s.dropped, s.latency.p50_us, s.latency.p99_us, s.latency.max_us, s.latency.count
    );
    if let Some(shm) = &s.shm {
        eprintln!(
            "  shared memory: {} blocks, {} bad, {} version mismatches, {} gaps ({} blocks missed), {} resets, {} stale nodes removed",
            shm.blocks, shm.bad_blocks, shm.version_mismatches, shm.seq_gaps, shm.missed_blocks, shm.seq_resets, shm.stale_nodes_removed
        );
    }
    for c in &s.can {
        let n = c.counters.snapshot();
        eprintln!(
            "  CAN {}: {} frames ({} FD), {} error frames (bus-off {}, error-passive {}, warning {}), link down {} / up {}, {} dropped by the kernel, {} lagged, {} malformed",
            c.interface, n.frames, n.fd_frames, n.error_frames, n.bus_off, n.error_passive,
            n.error_warning, n.link_down, n.link_up, n.rx_overflow, n.lagged, n.malformed
        );
    }
    if let Some(c) = &s.results_to_can {
        let n = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
        eprintln!(
            "  results to CAN: {} results, {} frames sent, {} send errors, {} failed opens",
            n(&c.results),
            n(&c.frames_sent),
            n(&c.send_errors),
            n(&c.open_errors)
        );
    }
    for n in &s.notices {
        eprintln!("  {n}");
    }
    if let Some(l) = &s.logger {
        eprintln!("  {}", console::logger_line(l));
    }
}
