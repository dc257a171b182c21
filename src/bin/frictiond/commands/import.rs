//! `import`: trace files (CSV, MDF4) or a candump log into an MCAP recording.

use std::path::Path;

use anyhow::anyhow;
use frictiond::config::Config;
use frictiond::daemon::record_to;
use frictiond::record::Record;
use frictiond::recording::writer::Recorder;
use frictiond::sequencer::Sequencer;

use crate::args::{ConfigArgs, InputArgs, TraceArgs};
use crate::failure::{runtime, usage, Failure};
use crate::trace_input::{stopped, Input};

pub fn import(
    cfg: &ConfigArgs,
    input: &InputArgs,
    candump_path: Option<&Path>,
    trace: &TraceArgs,
    out: &Path,
) -> Result<(), Failure> {
    if let Some(path) = candump_path {
        let config = Config::load(&cfg.config, &cfg.sets).map_err(usage)?;
        let frames = frictiond::sources::candump::read_file(path).map_err(usage)?;
        let mut w = Writer::create(&config, out)?;
        for f in frames {
            w.write(Record::Can(f))?;
        }
        return w.finish(out);
    }
    if input.csv.is_none() && input.mdf4.is_empty() {
        return Err(usage(anyhow!("give --csv, --mdf4 or --candump")));
    }
    let mut input = Input::open(cfg, input, trace, &[])?;
    input.read_all()?;
    for note in &input.notes {
        eprintln!("note: {note}");
    }
    let mut w = Writer::create(&input.config, out)?;
    // The records go into the recording as they are read: a file of any size is imported
    // in the memory of a few chunks.
    let mut failed = None;
    let read = input.each_record(|r| {
        if failed.is_none() {
            failed = w.write(r.clone()).err();
        }
    });
    if let Some(e) = failed {
        return Err(e);
    }
    // What was read before a damaged part of the file is still written.
    let finished = w.finish(out);
    let summary = stopped(read?)?;
    if let Some(report) = &summary.signals {
        eprintln!("{}:\n{report}", input.path.display());
    }
    finished
}

/// A new recording with the config's metadata and DBC files, its records in order.
struct Writer {
    recorder: Recorder,
    sequencer: Sequencer,
    records: u64,
}

impl Writer {
    /// The input is checked first: a bad input is reported even where the output exists.
    fn create(config: &Config, out: &Path) -> Result<Writer, Failure> {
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
        Ok(Writer {
            recorder,
            sequencer: Sequencer::new(),
            records: 0,
        })
    }

    fn write(&mut self, record: Record) -> Result<(), Failure> {
        let s = self.sequencer.assign(record);
        self.records += 1;
        self.recorder.write_raw(s.seq, &s.record).map_err(runtime)
    }

    fn finish(self, out: &Path) -> Result<(), Failure> {
        let (_, written) = self.recorder.finish_as(out).map_err(runtime)?;
        for f in &written {
            eprintln!("wrote {} ({} records)", f.display(), self.records);
        }
        Ok(())
    }
}
