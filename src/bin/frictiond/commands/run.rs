//! `run`: the live daemon on the rig.

use std::path::{Path, PathBuf};

use frictiond::config::Config;
use frictiond::daemon;
use frictiond::daemon::record_to;
use frictiond::systemd;

use crate::failure::{runtime, usage, Failure};
use crate::live_sinks::{
    can_ports, finish_results, kernel_port, print_run_summary, start_foxglove, start_http,
    start_mqtt, stop_mqtt,
};
use crate::outputs::{results_sink, write_summary_json};
use crate::process::{init_logging, shutdown_on_signals};
use frictiond::daemon::fanout::SinkFanout;

/// Where a live run records: the folder, the config's recorder settings and the config file
/// attached.
pub fn record_to(
    config: &Config,
    dir: PathBuf,
    prefix: &str,
    config_path: &Path,
) -> record_to::RecordTo {
    let text = std::fs::read(config_path).unwrap_or_default();
    record_to::RecordTo {
        dir,
        prefix: prefix.into(),
        options: config.recorder_options(),
        queue_capacity: config.raw.live.logger_queue_items,
        attachments: vec![(
            config_path.display().to_string(),
            "application/toml".into(),
            text,
        )],
    }
}

pub fn run_daemon(
    config: &Config,
    record: Option<record_to::RecordTo>,
    results: Option<&str>,
    summary_to: Option<&Path>,
) -> Result<(), Failure> {
    init_logging();
    let shutdown = shutdown_on_signals()?;
    let mut inputs = daemon::Inputs {
        shm: Some(daemon::ShmInput::from_config(config)),
        can: can_ports(config)?,
        control: None,
    };
    let mut options = daemon::RunOptions::from_config(config, record);
    if let Some(out) = config.can_out() {
        options.results_to_can = Some(daemon::ResultsToCan {
            port: kernel_port("can_out.interface", out.interface)?,
            encoder: config.result_frames().map_err(usage)?,
            period: out.period,
        });
    }
    let notifier = systemd::Notifier::from_env().map_err(usage)?;
    let watchdog = systemd::Watchdog::new(
        systemd::watchdog_interval().map_err(usage)?,
        notifier.clone(),
    );
    let priority = config.raw.live.realtime_priority;
    let mut console = SinkFanout::new(results_sink(results)?, results == Some("-"), || {
        // On the core thread, after the I/O and logger threads exist: only the core runs
        // with real-time priority.
        if priority > 0 {
            match systemd::set_realtime(priority) {
                Ok(()) => tracing::info!(priority, "core thread runs SCHED_FIFO"),
                Err(e) => tracing::warn!(error = %e, "real-time scheduling refused"),
            }
        }
        tracing::info!("sources up; processing");
        if let Err(e) = notifier.ready_with_status("sources up; processing") {
            tracing::warn!(error = %e, "cannot tell systemd we are ready");
        }
    });
    console.watchdog = Some(watchdog);
    let mut sources = vec![format!("shm {}", config.raw.live.shm_service)];
    sources.extend(
        config
            .raw
            .live
            .can_interfaces
            .iter()
            .map(|c| format!("can {c}")),
    );
    let (server, control) = start_http(config, sources, &mut console, true)?;
    inputs.control = control;
    let fox = start_foxglove(config, &mut console)?;
    let mqtt = start_mqtt(config, &mut console)?;
    tracing::info!(
        shm_service = %config.raw.live.shm_service,
        can = ?config.raw.live.can_interfaces,
        "frictiond run: starting"
    );
    let summary = daemon::run(config, &inputs, &options, &shutdown, &mut console);
    if let Some(s) = server {
        s.stop();
    }
    if let Some(f) = fox {
        f.stop();
    }
    stop_mqtt(mqtt);
    let all = finish_results(console);
    let _ = systemd::Notifier::from_env().map(|n| n.stopping());
    let summary = summary.map_err(runtime)?;
    let all = all?;
    print_run_summary("frictiond run", &all, &summary);
    write_summary_json(summary_to, &summary)
}
