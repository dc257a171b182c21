//! Replay: recorded raw records through the same core, in the order they were logged.
//!
//! The recording's own effective config (its `config` metadata record) is the default; a
//! config file of the same rig and `--set` overrides change the processing, never the raw data.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::config::{overrides, Config, ConfigSource, DbcSource, LoadError};
use crate::core::{Core, CoreError, Counters, Notice};
use crate::pipeline::{Outputs, Pipeline};
use crate::recording::reader::{Item, ReadError, Reader};
use crate::recording::writer::{Recorder, RecordingError};
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};
use crate::sequencer::Sequenced;

#[derive(Debug, Error)]
pub enum ReplayError {
    #[error("{path}: no `config` metadata record: give --config")]
    NoConfig { path: PathBuf },
    #[error("{path}: a turbocharger bench recording (no crank angle): analyse it with `frictiond turbo`")]
    TurboRecording { path: PathBuf },
    #[error(transparent)]
    Config(#[from] LoadError),
    #[error("core: {0}")]
    Core(#[from] CoreError),
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("output recording: {0}")]
    Recording(#[from] RecordingError),
    #[error("no recording given")]
    NoFiles,
    #[error("{path}: the recorded config names the DBC file {name:?}, but the recording has no attachment of that name: give --config")]
    NoDbc { path: PathBuf, name: String },
}

/// The effective config a recording was made with (TOML text), from its first file.
pub fn recorded_config_text(path: &Path) -> Result<String, ReplayError> {
    recorded_config(path).map(|(text, _)| text)
}

/// The effective config a recording was made with (TOML text) and the texts of its attached
/// files (candidates for the DBC files the config names), from its first file.
pub fn recorded_config(path: &Path) -> Result<(String, Vec<DbcSource>), ReplayError> {
    let mut text = None;
    let mut attached = Vec::new();
    for item in Reader::open(path) {
        match item {
            Ok(Item::Metadata { name, entries }) if name == "config" => {
                if let Some(t) = entries.get("toml") {
                    text.get_or_insert_with(|| t.clone());
                }
            }
            Ok(Item::Metadata { name, .. }) if name == crate::recording::codec::TURBO_METADATA => {
                return Err(ReplayError::TurboRecording {
                    path: path.to_owned(),
                })
            }
            Ok(Item::Attachment { name, data, .. }) => {
                if let Ok(t) = String::from_utf8(data) {
                    attached.push(DbcSource {
                        origin: PathBuf::from(format!("{}#{name}", path.display())),
                        name,
                        text: t,
                    });
                }
            }
            // Metadata and attachments come first: once messages start, there are none.
            Ok(Item::Raw { .. } | Item::Result(_)) => break,
            Ok(_) => {}
            Err(e) => return Err(e.into()),
        }
    }
    match text {
        Some(t) => Ok((t, attached)),
        None => Err(ReplayError::NoConfig {
            path: path.to_owned(),
        }),
    }
}

/// The config of a replay: `config_file` if given (with its DBC files from disk), else the
/// recording's own with the DBC files attached to it; then `sets`.
pub fn replay_config(
    files: &[PathBuf],
    config_file: Option<&Path>,
    sets: &[String],
) -> Result<Config, ReplayError> {
    let source = config_file.map(|p| ConfigSource::File(p.to_path_buf()));
    replay_config_from(files, source.as_ref(), sets)
}

/// [`replay_config`] with the config from a file or from text.
pub fn replay_config_from(
    files: &[PathBuf],
    config: Option<&ConfigSource>,
    sets: &[String],
) -> Result<Config, ReplayError> {
    let first = files.first().ok_or(ReplayError::NoFiles)?;
    Ok(match config {
        Some(source) => source.load(sets)?,
        None => {
            let (text, attached) = recorded_config(first)?;
            let name = PathBuf::from(format!("{}#config", first.display()));
            let raw = overrides::parse_with_overrides(&text, &name, sets)?;
            if let Some(missing) = raw
                .can
                .dbc_files
                .iter()
                .find(|f| !attached.iter().any(|a| &a.name == *f))
            {
                return Err(ReplayError::NoDbc {
                    path: first.clone(),
                    name: missing.clone(),
                });
            }
            Config::from_toml_str_with_dbc(&text, &name, sets, &attached)?
        }
    })
}

/// How a replay goes.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Pace at this multiple of the recorded speed (1.0 = as recorded); `None`: as fast as
    /// possible.
    pub rate: Option<f64>,
    /// Write the raw records and the new results into a new recording.
    pub out: Option<PathBuf>,
}

/// What a replay did.
#[derive(Debug, Default)]
pub struct ReplaySummary {
    pub records: u64,
    pub cycles: u64,
    /// Results that were in the recording (computed live), not used.
    pub recorded_results: u64,
    /// Problems the reader reported and skipped past (corrupt chunks, undecodable messages).
    pub skipped: Vec<String>,
    /// The error that ended the replay early (a truncated file), after every complete chunk
    /// before it was replayed.
    pub stopped_by: Option<ReadError>,
    pub counters: Counters,
    pub out_files: Vec<PathBuf>,
    pub pressure_samples: u64,
    /// The operating points the core found in the replayed cycles, in order (the live run's
    /// `/results/operating_point` when the settings are the recording's).
    pub points: Vec<OperatingPoint>,
}

/// Progress, for a progress line: record time covered (s) and cycles so far.
pub struct Progress {
    pub record_s: f64,
    pub cycles: u64,
}

/// Replays `files` in order as one campaign through a core built from `config`.
pub fn replay(
    files: &[PathBuf],
    config: &Config,
    options: &ReplayOptions,
    on_result: impl FnMut(&CycleResult),
    on_progress: impl FnMut(&Progress),
) -> Result<ReplaySummary, ReplayError> {
    replay_observed(files, config, options, on_result, |_| {}, on_progress)
}

/// What else leaves the core during a replay, in the order it leaves: a cycle's processed
/// traces (`record.trace_every_cycles`) follow its result, a point follows its last cycle.
#[derive(Debug, Clone, Copy)]
pub enum Completed<'a> {
    Trace(&'a ProcessedTrace),
    Point(&'a OperatingPoint),
}

/// [`replay`], handing the traces and operating points to `on_completed` as they leave the
/// core.
pub fn replay_observed(
    files: &[PathBuf],
    config: &Config,
    options: &ReplayOptions,
    mut on_result: impl FnMut(&CycleResult),
    mut on_completed: impl FnMut(Completed<'_>),
    mut on_progress: impl FnMut(&Progress),
) -> Result<ReplaySummary, ReplayError> {
    if files.is_empty() {
        return Err(ReplayError::NoFiles);
    }
    let mut pipeline = Pipeline::new(Core::new(&config.core)?);
    let mut out = match &options.out {
        Some(path) => {
            let mut rec = Recorder::create_at(
                path,
                &config.recorder_options(),
                &config.recording_metadata(),
            )?;
            for d in &config.dbc {
                rec.attach(
                    &d.name,
                    crate::daemon::record_to::DBC_MEDIA_TYPE,
                    d.text.as_bytes(),
                )?;
            }
            Some((rec, path.clone()))
        }
        None => None,
    };
    let mut summary = ReplaySummary::default();
    let wall0 = Instant::now();
    let mut t0: Option<i64> = None;
    let mut last_progress = Instant::now();
    let mut record_s = 0.0;
    let pressure_channels: Vec<u16> = config
        .core
        .channels
        .iter()
        .enumerate()
        .filter(|(_, c)| c.kind == crate::core::spec::ChannelKind::CylinderPressure)
        .map(|(i, _)| i as u16)
        .collect();
    let mut tally = Tally::default();
    let mut taken = 0u64;
    for (seq, record) in raw_records(files, &mut tally) {
        if let crate::record::Record::Samples(b) = &record {
            let n = b
                .channels
                .iter()
                .filter(|c| pressure_channels.contains(c))
                .count();
            summary.pressure_samples += (n * b.samples_per_channel) as u64;
        }
        if let Some(t) = record.start_ns() {
            let t0 = *t0.get_or_insert(t);
            record_s = (t - t0) as f64 * 1e-9;
            if let Some(rate) = options.rate.filter(|r| *r > 0.0) {
                let ahead = record_s / rate - wall0.elapsed().as_secs_f64();
                if ahead > 0.0 {
                    std::thread::sleep(Duration::from_secs_f64(ahead));
                }
            }
        }
        let mut step = ReplayOutputs {
            out: out.as_mut().map(|(rec, _)| rec),
            on_result: &mut on_result,
            on_completed: &mut on_completed,
            points: &mut summary.points,
            cycles: &mut summary.cycles,
        };
        pipeline.push_sequenced(&Sequenced { seq, record }, &mut step)?;
        // The clock is asked every 256 records, not every record.
        taken += 1;
        if taken % 256 == 0 && last_progress.elapsed() >= Duration::from_millis(250) {
            on_progress(&Progress {
                record_s,
                cycles: summary.cycles,
            });
            last_progress = Instant::now();
        }
    }
    tally.into_summary(&mut summary);
    pipeline.finish(&mut ReplayOutputs {
        out: out.as_mut().map(|(rec, _)| rec),
        on_result: &mut on_result,
        on_completed: &mut on_completed,
        points: &mut summary.points,
        cycles: &mut summary.cycles,
    })?;
    on_progress(&Progress {
        record_s,
        cycles: summary.cycles,
    });
    summary.counters = pipeline.counters();
    if let Some((rec, wanted)) = out {
        summary.out_files = rec.finish_as(&wanted)?.1;
    }
    Ok(summary)
}

/// Where a replay's step goes: results to `on_result`, operating points kept for the
/// summary, and with `--out` everything into the new recording.
struct ReplayOutputs<'a, F, T> {
    out: Option<&'a mut Recorder>,
    on_result: &'a mut F,
    on_completed: &'a mut T,
    points: &'a mut Vec<OperatingPoint>,
    cycles: &'a mut u64,
}

impl<F, T> Outputs for ReplayOutputs<'_, F, T>
where
    F: FnMut(&CycleResult),
    T: FnMut(Completed<'_>),
{
    type Error = RecordingError;

    fn raw(&mut self, s: &Sequenced) -> Result<(), RecordingError> {
        match self.out.as_deref_mut() {
            Some(rec) => rec.write_raw(s.seq, &s.record),
            None => Ok(()),
        }
    }

    fn result(&mut self, r: CycleResult) -> Result<(), RecordingError> {
        if let Some(rec) = self.out.as_deref_mut() {
            rec.write_result(&r)?;
        }
        (self.on_result)(&r);
        *self.cycles += 1;
        Ok(())
    }

    fn trace(&mut self, t: ProcessedTrace) -> Result<(), RecordingError> {
        (self.on_completed)(Completed::Trace(&t));
        match self.out.as_deref_mut() {
            Some(rec) => rec.write_trace(&t),
            None => Ok(()),
        }
    }

    fn point(&mut self, p: OperatingPoint) -> Result<(), RecordingError> {
        if let Some(rec) = self.out.as_deref_mut() {
            rec.write_point(&p)?;
        }
        (self.on_completed)(Completed::Point(&p));
        self.points.push(p);
        Ok(())
    }

    /// A replay's notices are in its counters; the live run logged them already.
    fn notice(&mut self, _notice: Notice) {}
}

/// The operating points logged in recordings (`/results/operating_point`, as the live run
/// computed them), in file order over `paths` taken as one campaign. A truncated file ends
/// the reading (the points before it are kept, as a replay keeps its records); any other
/// read or decode error is returned, naming the file and offset.
pub fn operating_points(paths: &[PathBuf]) -> Result<Vec<OperatingPoint>, ReplayError> {
    if paths.is_empty() {
        return Err(ReplayError::NoFiles);
    }
    let mut points = Vec::new();
    for item in Reader::new(paths) {
        match item {
            Ok(Item::Point(p)) => points.push(*p),
            Ok(_) => {}
            Err(ReadError::Truncated { .. }) => break,
            Err(e) => return Err(e.into()),
        }
    }
    Ok(points)
}

/// Re-emits the raw records of `files` onto the live transports at their recorded pacing
/// (`replay --to-can`): CAN frames onto the emitter's CAN port, sample and encoder blocks
/// onto its iceoryx2 service. Stops early when `shutdown` is triggered.
pub fn re_emit(
    files: &[PathBuf],
    emitter: &mut crate::daemon::emit::Emitter,
    shutdown: &crate::daemon::Shutdown,
    mut on_progress: impl FnMut(&Progress),
) -> Result<ReplaySummary, ReplayError> {
    if files.is_empty() {
        return Err(ReplayError::NoFiles);
    }
    let mut summary = ReplaySummary::default();
    let mut last_progress = Instant::now();
    let mut record_s = 0.0;
    let mut tally = Tally::default();
    for (_, record) in raw_records(files, &mut tally) {
        if shutdown.is_triggered() {
            break;
        }
        emitter.emit(&record);
        if let Some(s) = emitter.elapsed_record_s(&record) {
            record_s = s;
        }
        if last_progress.elapsed() >= Duration::from_millis(250) {
            on_progress(&Progress {
                record_s,
                cycles: 0,
            });
            last_progress = Instant::now();
        }
    }
    tally.into_summary(&mut summary);
    Ok(summary)
}

/// What reading the recordings gave besides the raw records.
#[derive(Default)]
struct Tally {
    records: u64,
    recorded_results: u64,
    skipped: Vec<String>,
    stopped_by: Option<ReadError>,
}

impl Tally {
    fn into_summary(self, summary: &mut ReplaySummary) {
        summary.records = self.records;
        summary.recorded_results = self.recorded_results;
        summary.skipped = self.skipped;
        summary.stopped_by = self.stopped_by;
    }
}

/// The raw records of `files` in file order, with their sequence numbers. Results recorded
/// live are counted, problems the reader skipped past are kept, and a truncated file ends the
/// records (every complete chunk before it was read).
///
/// The files are read, decompressed and decoded on a thread of their own, in batches handed
/// over in file order, so that the core works on one batch while the next is read: the order,
/// and so every result, is that of one thread. The thread stops when the records are taken no
/// further.
fn raw_records<'a>(
    files: &'a [PathBuf],
    tally: &'a mut Tally,
) -> impl Iterator<Item = (u64, crate::record::Record)> + 'a {
    const BATCH: usize = 256;
    let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<Result<Item, ReadError>>>(4);
    let files = files.to_vec();
    std::thread::Builder::new()
        .name("replay-read".into())
        .spawn(move || {
            let mut batch = Vec::with_capacity(BATCH);
            for item in Reader::raw_only(&files) {
                let last = matches!(item, Err(ReadError::Truncated { .. }));
                batch.push(item);
                if batch.len() == BATCH || last {
                    if tx.send(std::mem::take(&mut batch)).is_err() {
                        return;
                    }
                    batch.reserve(BATCH);
                }
                if last {
                    return;
                }
            }
            let _ = tx.send(batch);
        })
        .expect("a thread for the reader");
    rx.into_iter()
        .flatten()
        .map_while(move |item| match item {
            Ok(Item::Raw { seq, record }) => {
                tally.records += 1;
                Some(Some((seq, record)))
            }
            Ok(Item::Undecoded { topic }) => {
                if topic == crate::recording::codec::TOPIC_CYCLE {
                    tally.recorded_results += 1;
                }
                Some(None)
            }
            Ok(_) => Some(None),
            Err(e @ ReadError::Truncated { .. }) => {
                tally.stopped_by = Some(e);
                None
            }
            Err(e) => {
                tally.skipped.push(e.to_string());
                Some(None)
            }
        })
        .flatten()
}
