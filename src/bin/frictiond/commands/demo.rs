//! `demo`: the embedded default, a simulated rig through the daemon in real time (or, with
//! `--fast`, straight into the core).

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use frictiond::config::Config;
use frictiond::daemon;
use frictiond::daemon::record_to;
use frictiond::daemon::rig::{self, RigOptions};
use frictiond::result::CycleResult;
use frictiond::sim::bearings::BearingTable;
use frictiond::simulated;
use frictiond::sinks::console;
use frictiond::sources::can::{self, CanPort};

use crate::failure::{runtime, usage, Failure};
use crate::live_sinks::{
    finish_results, print_run_summary, start_foxglove, start_http, start_mqtt, stop_mqtt,
};
use crate::outputs::results_sink;
use crate::process::shutdown_on_signals;
use frictiond::daemon::fanout::SinkFanout;

/// The embedded default config of `frictiond demo`.
pub const DEMO_CONFIG: &str = include_str!("../../../../config/demo.toml");
/// The DBC file the embedded demo config names.
pub const DEMO_DBC: &str = include_str!("../../../../config/frictiond.dbc");

/// The demo's config (a given file, or the embedded one with its DBC), with its name and text
/// for the recording's attachment.
pub fn load_config(
    path: Option<&Path>,
    sets: &[String],
) -> Result<(String, String, Config), Failure> {
    match path {
        Some(path) => Ok((
            path.display().to_string(),
            std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read", path.display()))
                .map_err(usage)?,
            Config::load(path, sets).map_err(usage)?,
        )),
        None => {
            let dbc = [frictiond::config::DbcSource {
                name: "frictiond.dbc".into(),
                origin: "frictiond.dbc".into(),
                text: DEMO_DBC.into(),
            }];
            let config =
                Config::from_toml_str_with_dbc(DEMO_CONFIG, Path::new("demo.toml"), sets, &dbc)
                    .map_err(usage)?;
            Ok(("demo.toml".to_string(), DEMO_CONFIG.to_string(), config))
        }
    }
}

/// `demo --fast`: the simulator straight into the core, without pacing or transports.
pub fn demo_fast(
    config: &Config,
    (config_name, config_text): (&str, &str),
    duration_s: Option<f64>,
    record_dir: Option<PathBuf>,
    results: Option<&str>,
    bearings_csv: Option<&Path>,
) -> Result<(), Failure> {
    let shutdown = shutdown_on_signals()?;
    let record = record_dir.map(|dir| demo_record_to(config, dir, config_name, config_text));
    eprintln!(
        "frictiond demo --fast: simulated rig straight into the core, in process and as fast as it runs (no shared memory, no CAN); {}",
        recording_line(&record)
    );
    let options = simulated::SimulatedOptions { duration_s, record };
    let mut console = SinkFanout::new(results_sink(results)?, results == Some("-"), || {});
    let (server, _) = start_http(
        config,
        vec!["simulator in process".into()],
        &mut console,
        false,
    )?;
    let fox = start_foxglove(config, &mut console)?;
    let mqtt = start_mqtt(config, &mut console)?;
    let mut observed = WithTruth {
        inner: &mut console,
        bearings: BearingTable::new(),
    };
    let summary = simulated::run(config, &options, &shutdown, &mut observed).map_err(runtime)?;
    if let Some(path) = bearings_csv {
        std::fs::write(path, observed.bearings.csv())
            .with_context(|| format!("{}: cannot write the bearing table", path.display()))
            .map_err(runtime)?;
    }
    if let Some(s) = server {
        s.stop();
    }
    if let Some(f) = fox {
        f.stop();
    }
    stop_mqtt(mqtt);
    let all = finish_results(console)?;
    let _ = io::stdout().flush();
    eprint!("\nfrictiond demo summary: {}", all.render());
    if let Some(line) = console::counters_line(&summary.counters) {
        eprintln!("  {line}");
    }
    if let Some(l) = &summary.logger {
        eprintln!("  {}", console::logger_line(l));
    }
    Ok(())
}

/// Where a live run records, for its first line.
pub fn recording_line(record: &Option<record_to::RecordTo>) -> String {
    match record {
        Some(r) => format!("recording into {}/", r.dir.display()),
        None => "not recording".into(),
    }
}

/// Where the demo records: the config and the DBC files attached.
pub fn demo_record_to(
    config: &Config,
    dir: PathBuf,
    name: &str,
    text: &str,
) -> record_to::RecordTo {
    record_to::RecordTo {
        dir,
        prefix: "demo".into(),
        options: config.recorder_options(),
        queue_capacity: config.raw.live.logger_queue_items,
        attachments: vec![(
            name.to_string(),
            "application/toml".into(),
            text.as_bytes().to_vec(),
        )],
    }
}

pub fn demo(
    config: &Config,
    (config_name, config_text): (&str, &str),
    duration_s: Option<f64>,
    record_dir: Option<PathBuf>,
    results: Option<&str>,
    truth: Option<&Path>,
) -> Result<(), Failure> {
    let shutdown = shutdown_on_signals()?;
    let mut truth_out = truth
        .map(|path| {
            std::fs::File::create(path)
                .map(io::BufWriter::new)
                .with_context(|| format!("{}: cannot create the truth file", path.display()))
                .map_err(runtime)
        })
        .transpose()?;
    // The demo's own iceoryx2 root and service, so that it never meets a daemon on this
    // machine.
    let pid = std::process::id();
    let shm_root = std::env::temp_dir().join(format!("frictiond-demo-{pid}"));
    std::fs::create_dir_all(&shm_root)
        .with_context(|| format!("{}: cannot create the iceoryx2 root", shm_root.display()))
        .map_err(runtime)?;
    let shm = daemon::ShmInput {
        service: format!("frictiond/demo-{pid}"),
        root: Some(shm_root.clone()),
    };
    let vcan = can::kernel_can_available() && can::interface_exists("vcan0");
    let port = if vcan {
        CanPort::Kernel {
            interface: "vcan0".into(),
        }
    } else {
        CanPort::InProcess(can::InProcessBus::new("inprocess0"))
    };
    let record = record_dir.map(|dir| demo_record_to(config, dir, config_name, config_text));
    eprintln!(
        "frictiond demo: simulated {}-cylinder rig, {:.3} l, at real time; blocks over iceoryx2 shared memory ({}), CAN over {}; {}; Ctrl-C ends with a summary",
        config.core.engine.cylinders,
        config.core.engine.displacement_total_m3() * 1e3,
        shm.service,
        if vcan {
            "SocketCAN vcan0".to_string()
        } else {
            "an in-process bus (this machine has no SocketCAN vcan0)".to_string()
        },
        recording_line(&record)
    );
    let mut inputs = daemon::Inputs {
        shm: Some(shm.clone()),
        can: vec![port.clone()],
        control: None,
    };
    let options = daemon::RunOptions::from_config(config, record);
    let rig_options = RigOptions {
        shm_service: shm.service.clone(),
        shm_root: shm.root.clone(),
        can: Some(port),
        duration_s,
    };
    let mut rig_thread = None;
    let mut console = SinkFanout::new(results_sink(results)?, results == Some("-"), || {
        // The rig starts once the daemon's sources are up, so nothing it sends is missed.
        let config = config.clone();
        let options = rig_options.clone();
        let stop = shutdown.clone();
        let mut truth_out = truth_out.take();
        rig_thread = Some(std::thread::spawn(move || {
            let mut written = Ok(());
            let r = rig::run_rig(&config, &options, &stop, |t| {
                if let (Some(w), Ok(())) = (&mut truth_out, &written) {
                    written = serde_json::to_writer(&mut *w, t)
                        .map_err(io::Error::from)
                        .and_then(|()| w.write_all(b"\n"));
                }
            });
            if let (Some(w), Ok(())) = (&mut truth_out, &written) {
                written = w.flush();
            }
            // What the rig sent is still on its way through the transports.
            std::thread::sleep(Duration::from_millis(300));
            stop.trigger();
            (r, written)
        }));
    });
    let sources = vec![
        format!("shm {}", shm.service),
        format!("can {}", inputs.can[0].interface()),
    ];
    let (server, control) = start_http(config, sources, &mut console, true)?;
    inputs.control = control;
    let fox = start_foxglove(config, &mut console)?;
    let mqtt = start_mqtt(config, &mut console)?;
    let summary = daemon::run(config, &inputs, &options, &shutdown, &mut console);
    shutdown.trigger();
    if let Some(s) = server {
        s.stop();
    }
    if let Some(f) = fox {
        f.stop();
    }
    stop_mqtt(mqtt);
    let all = finish_results(console);
    let rig = rig_thread.take().map(|h| h.join());
    let _ = std::fs::remove_dir_all(&shm_root);
    let summary = summary.map_err(runtime)?;
    let all = all?;
    print_run_summary("frictiond demo", &all, &summary);
    match rig {
        Some(Ok((_, Err(e)))) => return Err(runtime(anyhow!("cannot write the truth file: {e}"))),
        Some(Ok((Ok(r), Ok(())))) => {
            eprintln!("  rig: {} cycles simulated; {:?}", r.cycles, r.emitted)
        }
        Some(Ok((Err(e), Ok(())))) => {
            return Err(runtime(anyhow!("the simulated rig failed: {e}")))
        }
        Some(Err(_)) => return Err(runtime(anyhow!("the simulated rig panicked"))),
        None => {}
    }
    Ok(())
}

/// An observer that hands everything on and collects the simulator's truth into the
/// bearing table.
pub struct WithTruth<'a, O> {
    inner: &'a mut O,
    bearings: BearingTable,
}

impl<O: daemon::Observer> daemon::Observer for WithTruth<'_, O> {
    fn ready(&mut self) {
        self.inner.ready()
    }
    fn result(&mut self, result: &CycleResult, completed: Instant) {
        self.inner.result(result, completed)
    }
    fn record(&mut self, record: &frictiond::sequencer::Sequenced) {
        self.inner.record(record)
    }
    fn trace(&mut self, trace: &frictiond::result::ProcessedTrace) {
        self.inner.trace(trace)
    }
    fn point(&mut self, point: &frictiond::result::OperatingPoint) {
        self.inner.point(point)
    }
    fn tick(&mut self, now: Instant) {
        self.inner.tick(now)
    }
    fn status(&mut self, status: &daemon::LiveStatus) {
        self.inner.status(status)
    }
    fn truth(&mut self, truth: &frictiond::sim::CycleTruth) {
        self.bearings.push(truth);
        self.inner.truth(truth)
    }
}
