//! `replay`: recordings through the same core, or re-emitted onto the live transports.

use std::io::{self, IsTerminal};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::anyhow;
use frictiond::daemon;
use frictiond::daemon::emit::Emitter;
use frictiond::sinks::console;
use frictiond::sources::shm::ShmPublisher;

use crate::failure::{runtime, usage, Failure};
use crate::live_sinks::kernel_port;
use crate::outputs::{results_sink, write_points_jsonl};
use crate::process::{init_logging, shutdown_on_signals};

pub fn replay_to_live(
    files: &[PathBuf],
    config_file: Option<&Path>,
    sets: &[String],
    to_can: Option<String>,
    to_shm: bool,
    rate: Option<f64>,
) -> Result<(), Failure> {
    init_logging();
    if rate.is_some_and(|r| r != 1.0) {
        return Err(usage(anyhow!(
            "--rate: re-emitting onto live transports runs at the recorded pacing (1.0) only, since the receiver's CAN timestamps are the kernel's"
        )));
    }
    let shutdown = shutdown_on_signals()?;
    let config = frictiond::replay::replay_config(files, config_file, sets).map_err(usage)?;
    let shm = if to_shm {
        let input = daemon::ShmInput::from_config(&config);
        Some(
            ShmPublisher::with_root(&input.service, 1 << 18, input.root.as_deref())
                .map_err(runtime)?,
        )
    } else {
        None
    };
    let port = to_can
        .map(|name| kernel_port(&format!("--to-can {name}"), name))
        .transpose()?;
    let mut emitter = Emitter::new(shm, port.as_ref(), None).map_err(runtime)?;
    let summary =
        frictiond::replay::re_emit(files, &mut emitter, &shutdown, |_| {}).map_err(runtime)?;
    eprintln!(
        "replay: {} records re-emitted: {:?}",
        summary.records,
        emitter.counters()
    );
    for s in &summary.skipped {
        eprintln!("  skipped: {s}");
    }
    match summary.stopped_by {
        Some(e) => Err(runtime(anyhow!("{e}"))),
        None => Ok(()),
    }
}

pub fn replay(
    files: &[PathBuf],
    config_file: Option<&Path>,
    sets: &[String],
    results_to: Option<&str>,
    points_to: Option<&str>,
    out: Option<PathBuf>,
    rate: Option<f64>,
) -> Result<(), Failure> {
    let started = Instant::now();
    if results_to == Some("-") && points_to == Some("-") {
        return Err(usage(anyhow!(
            "--results - and --points - would share stdout: send one of them to a file"
        )));
    }
    if let Some(o) = out.as_ref().filter(|o| o.exists()) {
        return Err(usage(anyhow!(
            "{}: exists; a recording is never overwritten, choose another name",
            o.display()
        )));
    }
    let config = frictiond::replay::replay_config(files, config_file, sets).map_err(usage)?;
    let options = frictiond::replay::ReplayOptions { rate, out };
    let mut sink = results_sink(results_to)?;
    let mut write_error: Option<io::Error> = None;
    let mut all = console::ResultsSummary::default();
    let progress = io::stderr().is_terminal();
    let summary = frictiond::replay::replay(
        files,
        &config,
        &options,
        |r| {
            if let Some(s) = &mut sink {
                if write_error.is_none() {
                    if let Err(e) = s.write(r) {
                        write_error = Some(e);
                    }
                }
            }
            all.add(r);
        },
        |p| {
            if progress {
                let dt = started.elapsed().as_secs_f64().max(1e-9);
                eprint!(
                    "\r  {:.1} s of record time, {} cycles, {:.0} cycles/s   ",
                    p.record_s,
                    p.cycles,
                    p.cycles as f64 / dt
                );
            }
        },
    )
    .map_err(runtime)?;
    if progress {
        eprintln!();
    }
    if let Some(to) = points_to {
        write_points_jsonl(to, &summary.points)?;
    }
    if let Some(s) = &mut sink {
        if let Err(e) = s.flush() {
            write_error.get_or_insert(e);
        }
    }
    if let Some(e) = write_error {
        if e.kind() != io::ErrorKind::BrokenPipe {
            return Err(runtime(anyhow!("cannot write the results: {e}")));
        }
    }
    let secs = started.elapsed().as_secs_f64();
    eprint!("replay: {}", all.render());
    eprintln!(
        "  {} records, {} pressure samples in {:.2} s ({:.1} M samples/s)",
        summary.records,
        summary.pressure_samples,
        secs,
        summary.pressure_samples as f64 / secs / 1e6
    );
    if let Some(line) = console::counters_line(&summary.counters) {
        eprintln!("  {line}");
    }
    for s in &summary.skipped {
        eprintln!("  skipped: {s}");
    }
    eprintln!("  {} operating points", summary.points.len());
    for f in &summary.out_files {
        eprintln!("  wrote {}", f.display());
    }
    match summary.stopped_by {
        Some(e) => Err(runtime(anyhow!("{e}"))),
        None => Ok(()),
    }
}
