//! The input files of `analyze`, `import` and `calibrate-tdc` ([`frictiond::analyze`]) with
//! what a terminal adds: a progress bar, notes on stderr, failures with their exit codes.

use std::io::IsTerminal;
use std::ops::{Deref, DerefMut};

use frictiond::analyze::{self, AnalyzeError, CsvLayout, InputFiles, Summary, TraceOptions};
use frictiond::config::ConfigSource;
use frictiond::record::Record;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::args::{ConfigArgs, InputArgs, LayoutArg, TraceArgs};
use crate::failure::{runtime, usage, Failure};

/// An input file and the config adapted to it.
pub struct Input(analyze::Input);

impl Deref for Input {
    type Target = analyze::Input;
    fn deref(&self) -> &analyze::Input {
        &self.0
    }
}

impl DerefMut for Input {
    fn deref_mut(&mut self) -> &mut analyze::Input {
        &mut self.0
    }
}

/// A failure with the exit code of its kind: a file that could not be read is a runtime
/// failure, input whose content or settings are wrong a usage one.
pub fn failure(e: AnalyzeError) -> Failure {
    if e.is_damage() {
        runtime(e)
    } else {
        usage(e)
    }
}

impl Input {
    /// Opens the input the arguments name; `extra_sets` go before the user's own `--set`.
    pub fn open(
        cfg: &ConfigArgs,
        input: &InputArgs,
        trace: &TraceArgs,
        extra_sets: &[String],
    ) -> Result<Input, Failure> {
        let files = InputFiles {
            csv: input.csv.clone(),
            mdf4: input.mdf4.clone(),
        };
        let options = TraceOptions {
            layout: trace.layout.map(|l| match l {
                LayoutArg::Wide => CsvLayout::Wide,
                LayoutArg::Long => CsvLayout::Long,
                LayoutArg::Time => CsvLayout::Time,
            }),
            speed_rpm: trace.speed_rpm,
            torque_nm: trace.torque_nm,
        };
        let source = ConfigSource::File(cfg.config.clone());
        analyze::Input::open(&source, &cfg.sets, &files, &options, extra_sets)
            .map(Input)
            .map_err(failure)
    }

    pub fn into_inner(self) -> analyze::Input {
        self.0
    }

    /// Gives every record to `f` in order, with a progress bar on a terminal. An input whose
    /// content or settings are wrong is an error, which may come after records went to `f` (a
    /// wide file is still being read while its first cycles are evaluated): keep nothing then.
    /// A file damaged part way is [`Summary::stopped_by`]: keep what was read, then [`stopped`].
    pub fn each_record(&mut self, f: impl FnMut(&Record)) -> Result<Summary, Failure> {
        let bar = if std::io::stderr().is_terminal() {
            ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr())
        } else {
            ProgressBar::hidden()
        };
        bar.set_style(
            ProgressStyle::with_template(
                "{bar:40} {bytes}/{total_bytes} {bytes_per_sec} eta {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        let mut progress = |done: u64, total: u64| {
            bar.set_length(total);
            bar.set_position(done);
        };
        let summary = self.0.each_record(f, &mut progress).map_err(failure);
        bar.finish_and_clear();
        let summary = summary?;
        for note in &summary.notes {
            eprintln!("note: {note}");
        }
        Ok(summary)
    }

    /// Reads the whole input before the first record is given on, for a caller that writes
    /// as it goes: a bad file then leaves nothing behind.
    pub fn read_all(&mut self) -> Result<(), Failure> {
        self.0.read_all().map_err(failure)
    }
}

/// The summary of a reading, or the damage that stopped it part way (after the signal report).
pub fn stopped(mut summary: Summary) -> Result<Summary, Failure> {
    match summary.stopped_by.take() {
        None => Ok(summary),
        Some(e) => {
            if let Some(report) = &summary.signals {
                eprintln!("{report}");
            }
            Err(failure(e))
        }
    }
}
