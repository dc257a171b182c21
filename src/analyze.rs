//! Trace files through the core: the input of `analyze`, `import` and `calibrate-tdc` and of
//! the Python bindings' `analyze`. An input is angle-resolved traces (wide or long CSV, an
//! angle-based MDF4 group) or time-sampled data (a `time` CSV, time-based MDF4 groups with CAN
//! bus logging), with the config adapted to it, driven record by record.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::config::{Config, ConfigSource, LoadError};
use crate::core::{Core, CoreError, Counters};
use crate::record::Record;
use crate::result::CycleResult;
use crate::sources::csv::{self, CsvError};
use crate::sources::mdf4::Mdf4Error;
use crate::sources::mdf4_input::{self, Located, MapError, Mdf4File};
use crate::sources::sampled::{InputError, SampledRecords};
use crate::sources::signals::SignalReport;
use crate::sources::traces::{self, TraceError};

/// The input files: one CSV file, or one or more MDF4 files of one measurement.
#[derive(Debug, Clone, Default)]
pub struct InputFiles {
    pub csv: Option<PathBuf>,
    pub mdf4: Vec<PathBuf>,
}

/// How a CSV file is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CsvLayout {
    /// Angle-resolved: crank angle, then one column of pressure per cycle.
    Wide,
    /// Angle-resolved: columns `cycle`, `angle_deg` and named data columns.
    Long,
    /// Time-sampled rows with the encoder's own signal.
    Time,
}

/// What a trace file may lack, given by the caller (else taken from `[csv]`).
#[derive(Debug, Clone, Copy, Default)]
pub struct TraceOptions {
    /// The CSV layout; default: `csv.layout`, else wide.
    pub layout: Option<CsvLayout>,
    /// Engine speed (rpm) when the file has no time base.
    pub speed_rpm: Option<f64>,
    /// Constant flange torque (N m) when the file has no torque column.
    pub torque_nm: Option<f64>,
}

/// Why an input cannot be analysed.
#[derive(Debug, Error)]
pub enum AnalyzeError {
    #[error(transparent)]
    Config(#[from] LoadError),
    #[error("give one CSV file or one or more MDF4 files")]
    NoInput,
    #[error(transparent)]
    Csv(#[from] CsvError),
    #[error(transparent)]
    Map(#[from] MapError),
    #[error("{path}: {source}")]
    Mdf4 { path: PathBuf, source: Mdf4Error },
    #[error("{path}: the file has no time base: give the speed (--speed-rpm) or csv.speed_rpm")]
    NoSpeed { path: PathBuf },
    #[error(transparent)]
    Traces(#[from] TraceError),
    #[error(transparent)]
    Input(#[from] InputError),
    #[error(transparent)]
    Core(#[from] CoreError),
}

impl AnalyzeError {
    /// A file that could not be read (damaged, truncated, unreadable), as opposed to input
    /// whose content or settings are wrong.
    pub fn is_damage(&self) -> bool {
        matches!(
            self,
            AnalyzeError::Mdf4 { .. }
                | AnalyzeError::Map(MapError::Open { .. })
                | AnalyzeError::Input(
                    InputError::Mdf4 { .. } | InputError::Csv(CsvError::Io { .. })
                )
        )
    }
}

/// An input file and the config adapted to it.
pub struct Input {
    pub config: Config,
    /// What to say about the input before the results (ignored columns, partial cycles).
    pub notes: Vec<String>,
    /// The file named in messages.
    pub path: PathBuf,
    kind: Kind,
}

enum Kind {
    /// Angle-resolved traces, converted with a synthetic encoder at `speed_rpm`; the cycles of
    /// a wide CSV file may still be arriving.
    Traces {
        traces: csv::TraceStream,
        speed_rpm: f64,
        torque_nm: Option<f64>,
    },
    TimeCsv,
    Mdf4 {
        files: Vec<Mdf4File>,
        located: Located,
    },
}

/// What driving the input gave.
pub struct Summary {
    pub samples: u64,
    pub signals: Option<SignalReport>,
    /// What to say about the input after it was read (columns without a channel).
    pub notes: Vec<String>,
    /// The error that ended the reading early (a damaged file), after every record before
    /// it was given on.
    pub stopped_by: Option<AnalyzeError>,
}

/// The results of an input, and how its reading went.
pub struct Analysis {
    pub results: Vec<CycleResult>,
    pub counters: Counters,
    pub summary: Summary,
}

/// Progress over a long input: bytes read of the total.
pub type OnProgress<'a> = &'a mut dyn FnMut(u64, u64);

impl Input {
    /// Opens the input `files` name; `extra_sets` go before the caller's own `sets`.
    pub fn open(
        config: &ConfigSource,
        sets: &[String],
        files: &InputFiles,
        trace: &TraceOptions,
        extra_sets: &[String],
    ) -> Result<Input, AnalyzeError> {
        let mut all_sets = extra_sets.to_vec();
        all_sets.extend(sets.iter().cloned());
        let base = config.load(&all_sets)?;
        match (&files.csv, files.mdf4.as_slice()) {
            (Some(path), []) => {
                let layout = match trace.layout {
                    Some(l) => l,
                    None => match base.raw.csv.layout.as_deref().unwrap_or("wide") {
                        "time" => CsvLayout::Time,
                        "long" => CsvLayout::Long,
                        _ => CsvLayout::Wide,
                    },
                };
                let traces = match layout {
                    CsvLayout::Time => {
                        return Ok(Input {
                            config: base,
                            notes: Vec::new(),
                            path: path.clone(),
                            kind: Kind::TimeCsv,
                        })
                    }
                    CsvLayout::Long => {
                        csv::TraceStream::whole(csv::read_file(path, csv::Layout::Long)?)
                    }
                    CsvLayout::Wide => csv::TraceStream::open(path)?,
                };
                Input::traces(config, sets, trace, extra_sets, traces, Vec::new())
            }
            (None, paths) if !paths.is_empty() => {
                let files = paths
                    .iter()
                    .map(|p| Mdf4File::open(p))
                    .collect::<Result<Vec<_>, _>>()?;
                let spec = base.file_spec();
                match mdf4_input::locate(&files, &spec)? {
                    Located::Angle(plan) => {
                        let gains: Vec<(f64, f64)> = base
                            .core
                            .channels
                            .iter()
                            .map(|c| (c.gain, c.offset))
                            .collect();
                        let file = &files[plan.file];
                        let (traces, partial) = mdf4_input::angle_traces(
                            file, &plan, &spec, &gains,
                        )
                        .map_err(|source| AnalyzeError::Mdf4 {
                            path: file.path.clone(),
                            source,
                        })?;
                        let mut notes = Vec::new();
                        if partial > 0 {
                            notes.push(format!(
                                "{}: {partial} partial cycle(s) at the ends of the angle master left out",
                                file.path.display()
                            ));
                        }
                        let traces = csv::TraceStream::whole(traces);
                        Input::traces(config, sets, trace, extra_sets, traces, notes)
                    }
                    located => Ok(Input {
                        config: base,
                        notes: Vec::new(),
                        path: paths[0].clone(),
                        kind: Kind::Mdf4 { files, located },
                    }),
                }
            }
            _ => Err(AnalyzeError::NoInput),
        }
    }

    /// Angle-resolved traces: the file decides the encoder (the caller's own `sets` still
    /// win), the options or `[csv]` the speed and torque it lacks.
    fn traces(
        config: &ConfigSource,
        sets: &[String],
        trace: &TraceOptions,
        extra_sets: &[String],
        traces: csv::TraceStream,
        notes: Vec<String>,
    ) -> Result<Input, AnalyzeError> {
        let mut all_sets = traces::encoder_overrides(&traces.traces);
        all_sets.extend_from_slice(extra_sets);
        all_sets.extend(sets.iter().cloned());
        let config = config.load(&all_sets)?;
        let path = traces.traces.path.clone();
        let speed_rpm = trace
            .speed_rpm
            .or(config.raw.csv.speed_rpm)
            .ok_or_else(|| AnalyzeError::NoSpeed { path: path.clone() })?;
        let torque_nm = trace.torque_nm.or(config.raw.csv.torque_nm);
        Ok(Input {
            config,
            notes,
            path,
            kind: Kind::Traces {
                traces,
                speed_rpm,
                torque_nm,
            },
        })
    }

    /// Gives every record to `f` in order, once (a trace file's samples are let go as their
    /// records are made), and reports progress over the bytes of
    /// time-sampled files. A file damaged part way is [`Summary::stopped_by`], after the
    /// records read before the damage went to `f`. An error is an input that cannot be
    /// analysed; it may come after records went to `f`, since a wide CSV file is still being
    /// read while its first cycles are given on (see [`Input::read_all`]), and then nothing
    /// given on counts.
    pub fn each_record(
        &mut self,
        mut f: impl FnMut(&Record),
        on_progress: OnProgress<'_>,
    ) -> Result<Summary, AnalyzeError> {
        let spec = self.config.file_spec();
        let ignored = |path: &Path, columns: &[String]| {
            if columns.is_empty() {
                Vec::new()
            } else {
                vec![format!(
                    "{}: columns without a channel of that name are ignored: {}",
                    path.display(),
                    columns.join(", ")
                )]
            }
        };
        match &mut self.kind {
            Kind::Traces {
                traces,
                speed_rpm,
                torque_nm,
            } => {
                let (mut records, mapping) = traces::TraceRecords::new(
                    &traces.traces,
                    &self.config.core,
                    *speed_rpm,
                    *torque_nm,
                )?;
                let notes = ignored(&self.path, &mapping.ignored);
                // One revolution of records at a time, and each cycle's samples let go once
                // its records are made: the file's samples are never held twice. The cycles
                // of a wide file still being read come band by band.
                let mut samples = 0;
                let mut released = 0;
                loop {
                    while let Some(record) = records.next_record(&traces.traces) {
                        f(record);
                        for cycle in &mut traces.traces.cycles[released..records.cycles_done()] {
                            samples += cycle.samples() as u64;
                            cycle.data = Vec::new();
                        }
                        released = records.cycles_done();
                    }
                    if !traces.more()? {
                        break;
                    }
                }
                Ok(Summary {
                    samples,
                    signals: None,
                    notes,
                    stopped_by: None,
                })
            }
            Kind::TimeCsv => {
                let (records, mapping) = SampledRecords::csv(&self.path, &spec)?;
                let notes = ignored(&self.path, &mapping.ignored);
                drive(records, f, on_progress, notes)
            }
            Kind::Mdf4 { files, located } => {
                let records = SampledRecords::mdf4(files, located, &spec)?;
                drive(records, f, on_progress, Vec::new())
            }
        }
    }

    /// Reads the whole input before the first record is given on, for a caller that writes
    /// records as they come: an error of the file is then found before anything was written.
    pub fn read_all(&mut self) -> Result<(), AnalyzeError> {
        match &mut self.kind {
            Kind::Traces { traces, .. } => Ok(traces.read_all()?),
            Kind::TimeCsv | Kind::Mdf4 { .. } => Ok(()),
        }
    }

    /// Every cycle's result: the records through a core built from the input's config. What
    /// was read before a damaged part of the file is still evaluated (the damage is in
    /// [`Summary::stopped_by`]).
    pub fn analyze(&mut self, on_progress: OnProgress<'_>) -> Result<Analysis, AnalyzeError> {
        let mut core = Core::new(&self.config.core)?;
        let mut results = Vec::new();
        let summary = self.each_record(|record| core.push(record, &mut results), on_progress)?;
        core.finish(&mut results);
        Ok(Analysis {
            results,
            counters: core.counters(),
            summary,
        })
    }
}

/// Drives time-sampled records into `f`, reporting the bytes read every 4096 records.
fn drive(
    mut records: SampledRecords<'_>,
    mut f: impl FnMut(&Record),
    on_progress: OnProgress<'_>,
    notes: Vec<String>,
) -> Result<Summary, AnalyzeError> {
    let (_, total) = records.progress();
    let mut samples = 0u64;
    let mut n = 0u64;
    let result = loop {
        match records.next_record() {
            Ok(Some(r)) => {
                if let Record::Samples(b) = &r {
                    samples += b.data.len() as u64;
                }
                f(&r);
                n += 1;
                if n % 4096 == 0 {
                    on_progress(records.progress().0, total);
                }
            }
            Ok(None) => break Ok(()),
            Err(e) => break Err(e),
        }
    };
    on_progress(records.progress().0, total);
    Ok(Summary {
        samples,
        signals: records.report().cloned(),
        notes,
        stopped_by: result.err().map(AnalyzeError::Input),
    })
}
