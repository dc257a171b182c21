//! `import`: CSV traces or a candump log into an MCAP recording.

use std::path::Path;

use anyhow::anyhow;
use frictiond::config::Config;
use frictiond::daemon::record_to;
use frictiond::record::Record;
use frictiond::recording::writer::Recorder;

use crate::args::{ConfigArgs, TraceArgs};
use crate::failure::{runtime, usage, Failure};
use crate::trace_input::load_trace_records;

pub fn import(
    cfg: &ConfigArgs,
    csv_path: Option<&Path>,
    candump_path: Option<&Path>,
    trace: &TraceArgs,
    out: &Path,
) -> Result<(), Failure> {
    let (config, records) = match (csv_path, candump_path) {
        (Some(path), None) => {
            let (config, records) = load_trace_records(cfg, path, trace, &[])?;
            (config, records)
        }
        (None, Some(path)) => {
            let config = Config::load(&cfg.config, &cfg.sets).map_err(usage)?;
            let frames = frictiond::sources::candump::read_file(path).map_err(usage)?;
            (config, frames.into_iter().map(Record::Can).collect())
        }
        _ => return Err(usage(anyhow!("give exactly one of --csv and --candump"))),
    };
    if out.exists() {
        return Err(usage(anyhow!(
            "{}: exists; a recording is never overwritten, choose another name",
            out.display()
        )));
    }
    let mut recorder = Recorder::create_at(
        out,
        &config.recorder_options(),
        &config.recording_metadata(),
    )
    .map_err(runtime)?;
    for d in &config.dbc {
        recorder
            .attach(&d.name, record_to::DBC_MEDIA_TYPE, d.text.as_bytes())
            .map_err(runtime)?;
    }
    let mut sequencer = frictiond::sequencer::Sequencer::new();
    let n = records.len();
    for r in records {
        let s = sequencer.assign(r);
        recorder.write_raw(s.seq, &s.record).map_err(runtime)?;
    }
    let (_, written) = recorder.finish_as(out).map_err(runtime)?;
    for f in &written {
        eprintln!("wrote {} ({n} records)", f.display());
    }
    Ok(())
}
