//! The work of each Python function, in plain Rust: no Python object is touched here, so it
//! runs with the GIL released.

use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use frictiond::analyze::{Input, InputFiles, TraceOptions};
use frictiond::config::{Config, ConfigSource};
use frictiond::replay::{self, Completed, ReplayOptions};
use frictiond::result::ProcessedTrace;
use frictiond::sinks::dataset::{self, Entry, Table};
use frictiond::sinks::table::{CycleTable, PointTable};
use serde_json::json;

use crate::error::Failure;
use crate::table;

/// A table of results, what to say about the input, and the error that ended the reading
/// early (the results before it are in the table).
pub struct Output<T> {
    pub value: T,
    pub notes: Vec<String>,
    pub stopped_by: Option<Failure>,
}

fn arrow(e: impl std::fmt::Display) -> Failure {
    Failure::read(format!("cannot build the Arrow table: {e}"))
}

/// The results as one record batch, field for field.
fn results_batch(
    results: &[frictiond::result::CycleResult],
) -> Result<Option<RecordBatch>, Failure> {
    table::from_rows(results).map_err(arrow)
}

/// Per-cycle results of trace files (`frictiond analyze`).
pub fn analyze(
    files: &InputFiles,
    config: &ConfigSource,
    sets: &[String],
    options: &TraceOptions,
) -> Result<Output<Option<RecordBatch>>, Failure> {
    let mut input = Input::open(config, sets, files, options, &[])?;
    let mut notes = std::mem::take(&mut input.notes);
    let analysis = input.analyze(&mut |_, _| {})?;
    notes.extend(analysis.summary.notes);
    Ok(Output {
        value: results_batch(&analysis.results)?,
        notes,
        stopped_by: analysis.summary.stopped_by.map(Failure::from),
    })
}

/// The config of a replay: the given one, else the recording's own.
fn replay_config(
    files: &[PathBuf],
    config: Option<&ConfigSource>,
    sets: &[String],
) -> Result<Config, Failure> {
    Ok(replay::replay_config_from(files, config, sets)?)
}

/// What a replay leaves besides its results.
struct Replayed {
    results: Vec<frictiond::result::CycleResult>,
    traces: Vec<ProcessedTrace>,
    summary: replay::ReplaySummary,
}

fn run_replay(
    files: &[PathBuf],
    config: &Config,
    keep_trace: impl Fn(&ProcessedTrace) -> bool,
) -> Result<Replayed, Failure> {
    let mut results = Vec::new();
    let mut traces = Vec::new();
    let summary = replay::replay_observed(
        files,
        config,
        &ReplayOptions::default(),
        |r| results.push(r.clone()),
        |c| {
            if let Completed::Trace(t) = c {
                if keep_trace(t) {
                    traces.push(t.clone());
                }
            }
        },
        |_| {},
    )?;
    Ok(Replayed {
        results,
        traces,
        summary,
    })
}

/// What the reader skipped, as notes, and the error that ended the replay.
fn replay_notes(summary: &mut replay::ReplaySummary) -> (Vec<String>, Option<Failure>) {
    let notes = summary
        .skipped
        .iter()
        .map(|s| format!("skipped: {s}"))
        .collect();
    (notes, summary.stopped_by.take().map(Failure::read))
}

/// Per-cycle results of recordings through the core (`frictiond replay --results`).
pub fn replay(
    files: &[PathBuf],
    config: Option<&ConfigSource>,
    sets: &[String],
) -> Result<Output<Option<RecordBatch>>, Failure> {
    let config = replay_config(files, config, sets)?;
    let mut r = run_replay(files, &config, |_| false)?;
    let (notes, stopped_by) = replay_notes(&mut r.summary);
    Ok(Output {
        value: results_batch(&r.results)?,
        notes,
        stopped_by,
    })
}

/// Processed traces of a replay with a trace of every cycle, of one cylinder or all, of the
/// given cycles or all.
pub fn traces(
    files: &[PathBuf],
    config: Option<&ConfigSource>,
    sets: &[String],
    cylinder: Option<u32>,
    cycles: Option<&[u64]>,
) -> Result<Output<RecordBatch>, Failure> {
    let mut sets = sets.to_vec();
    sets.push("record.trace_every_cycles=1".into());
    let config = replay_config(files, config, &sets)?;
    if let Some(k) = cylinder {
        let n = config.core.engine.cylinders;
        if k == 0 || k > n {
            return Err(Failure::argument(format!(
                "cylinder={k}: the engine has cylinders 1 to {n}"
            )));
        }
    }
    let mut r = run_replay(files, &config, |t| {
        cylinder.is_none_or(|k| t.cylinder == k) && cycles.is_none_or(|c| c.contains(&t.cycle))
    })?;
    let (notes, stopped_by) = replay_notes(&mut r.summary);
    Ok(Output {
        value: table::traces_batch(&r.traces).map_err(arrow)?,
        notes,
        stopped_by,
    })
}

/// Operating points of recordings: those of a replay, or with `recorded` those the live run
/// logged.
pub fn points(
    files: &[PathBuf],
    config: Option<&ConfigSource>,
    sets: &[String],
    recorded: bool,
) -> Result<Output<Option<RecordBatch>>, Failure> {
    let (points, notes, stopped_by) = if recorded {
        (replay::operating_points(files)?, Vec::new(), None)
    } else {
        let config = replay_config(files, config, sets)?;
        let mut r = run_replay(files, &config, |_| false)?;
        let (notes, stopped_by) = replay_notes(&mut r.summary);
        (std::mem::take(&mut r.summary.points), notes, stopped_by)
    };
    Ok(Output {
        value: table::from_rows(&points).map_err(arrow)?,
        notes,
        stopped_by,
    })
}

/// What a valid config describes, as `frictiond validate` prints it.
pub fn validate(config: &ConfigSource, sets: &[String]) -> Result<serde_json::Value, Failure> {
    let config = config.load(sets)?;
    let e = &config.core.engine;
    Ok(json!({
        "cylinders": e.cylinders,
        "displacement_cm3": e.geometry.displacement_m3() * 1e6,
        "displacement_total_l": e.displacement_total_m3() * 1e3,
        "channels": config.core.channels.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
        "edges_per_rev": config.core.encoder.edges_per_rev,
        "can_signals": config.core.signal_map.as_ref().map(|m| m.mapped_signals()),
        "rig": config.partition().map(|p| json!({
            "rig": p.rig, "campaign": p.campaign, "stage": p.stage,
        })),
    }))
}

/// Adds the cycles and points of a replay of `files` to the dataset at `root`, as
/// `frictiond export --dataset` does: files named after the first recording, refused before
/// the replay when the recording is in the dataset already.
pub fn export_dataset(
    files: &[PathBuf],
    root: &Path,
    config: Option<&ConfigSource>,
    sets: &[String],
) -> Result<Output<serde_json::Value>, Failure> {
    let config = replay_config(files, config, sets)?;
    let partition = config.partition().ok_or_else(|| {
        Failure::input(format!(
            "{}: the recording's config names no rig and campaign for the dataset: give \
             overrides={{'rig.name': 'cell-3', 'rig.campaign': 'oil-ageing'}}",
            files[0].display()
        ))
    })?;
    let entry = Entry::open(root, partition, dataset::recording_name(&files[0]))?;
    let cycle_table = CycleTable::new(&config.core);
    let mut cycles = entry.create(Table::Cycles, cycle_table.columns())?;
    let mut write_error = None;
    let mut summary = replay::replay(
        files,
        &config,
        &ReplayOptions::default(),
        |r| {
            if write_error.is_none() {
                write_error = cycles.write_row(&cycle_table.row(r)).err();
            }
        },
        |_| {},
    )?;
    if let Some(e) = write_error {
        return Err(e.into());
    }
    // As the command line does, a recording that ends early (truncated) adds the cycles
    // before its end, and the error follows.
    let (notes, stopped_by) = replay_notes(&mut summary);
    let (cycle_rows, cycles_path) = cycles.finish()?;
    let point_table = PointTable::for_points(&config.core, &summary.points);
    let mut points = entry.create(Table::Points, point_table.columns())?;
    for p in &summary.points {
        points.write_row(&point_table.row(p))?;
    }
    let (point_rows, points_path) = points.finish()?;
    Ok(Output {
        value: json!({
            "cycles": cycle_rows,
            "points": point_rows,
            "files": [cycles_path.display().to_string(), points_path.display().to_string()],
        }),
        notes,
        stopped_by,
    })
}
