//! `sim`: the simulated rig on the real transports, at real time.

use std::io::{self, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use frictiond::config::Config;
use frictiond::daemon::rig::{self, RigOptions};

use crate::failure::{runtime, Failure};
use crate::live_sinks::kernel_port;
use crate::process::{init_logging, shutdown_on_signals};

pub fn sim(
    config: &Config,
    can_arg: Option<String>,
    duration_s: Option<f64>,
    truth: Option<&Path>,
) -> Result<(), Failure> {
    init_logging();
    let shutdown = shutdown_on_signals()?;
    let interface = can_arg.or_else(|| config.raw.live.can_interfaces.first().cloned());
    let can = interface
        .map(|name| kernel_port(&format!("CAN interface {name}"), name))
        .transpose()?;
    if can.is_none() && config.core.signal_map.is_some() {
        tracing::warn!(
            "no CAN interface (--can or live.can_interfaces): the [can]-mapped channels (torque, temperatures) are not sent"
        );
    }
    let options = RigOptions {
        shm_service: config.raw.live.shm_service.clone(),
        shm_root: config.raw.live.shm_root.as_ref().map(PathBuf::from),
        can,
        duration_s,
    };
    let mut truth_out = match truth {
        Some(path) => Some(io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("{}: cannot create the truth file", path.display()))
                .map_err(runtime)?,
        )),
        None => None,
    };
    tracing::info!(
        shm_service = %options.shm_service,
        can = ?options.can.as_ref().map(|c| c.interface().to_string()),
        "frictiond sim: publishing at real time"
    );
    let summary = rig::run_rig(config, &options, &shutdown, |t| {
        if let Some(w) = &mut truth_out {
            let _ = serde_json::to_writer(&mut *w, t).map(|_| w.write_all(b"\n"));
        }
    })
    .map_err(runtime)?;
    if let Some(w) = &mut truth_out {
        w.flush()
            .context("cannot write the truth file")
            .map_err(runtime)?;
    }
    eprintln!(
        "frictiond sim: {} cycles; {:?}",
        summary.cycles, summary.emitted
    );
    Ok(())
}
