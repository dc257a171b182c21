//! `export`: recordings as flat tables (CSV, Parquet or MDF4), their traces as MDF4, and
//! into a fleet dataset.

use std::path::{Path, PathBuf};

use anyhow::anyhow;
use frictiond::config::Config;
use frictiond::replay::{Completed, ReplaySummary};
use frictiond::result::OperatingPoint;
use frictiond::sinks::dataset::{self, DatasetFile, Entry, Table};
use frictiond::sinks::mdf4::{Mdf4Header, Mdf4Traces};
use frictiond::sinks::table::{CycleTable, PointTable, TableFormat, TableWriter};

use crate::failure::{runtime, usage, Failure};

/// Where `export` writes.
pub struct ExportTo {
    pub cycles: Option<PathBuf>,
    pub points: Option<PathBuf>,
    /// The replay's processed traces, as MDF4.
    pub traces: Option<PathBuf>,
    pub dataset: Option<PathBuf>,
    /// The points the live run logged instead of those of the replay.
    pub recorded_points: bool,
}

/// `frictiond export`: the cycles of a replay and the operating points (the replay's, or
/// with `recorded_points` the logged ones) as CSV or Parquet tables, and into a dataset.
pub fn export(
    files: &[PathBuf],
    config_file: Option<&Path>,
    sets: &[String],
    to: &ExportTo,
) -> Result<(), Failure> {
    if to.cycles.is_none() && to.points.is_none() && to.traces.is_none() && to.dataset.is_none() {
        return Err(usage(anyhow!(
            "nothing to export: give --cycles OUT, --points OUT, --traces OUT.mf4 and/or --dataset DIR"
        )));
    }
    for path in to.cycles.iter().chain(&to.points) {
        TableFormat::from_path(path).map_err(usage)?;
    }
    if let Some(path) = &to.traces {
        if TableFormat::from_path(path).ok() != Some(TableFormat::Mdf4) {
            return Err(usage(anyhow!(
                "{}: the traces are written as MDF4: the file name must end in .mf4",
                path.display()
            )));
        }
    }
    let config = frictiond::replay::replay_config(files, config_file, sets).map_err(usage)?;
    let cycle_table = CycleTable::new(&config.core);
    let mut cycles_out = match &to.cycles {
        Some(path) => Some(create_table(
            path,
            cycle_table.columns(),
            &config,
            files,
            "cycles",
        )?),
        None => None,
    };
    let mut traces_out = to
        .traces
        .as_ref()
        .map(|p| Mdf4Traces::create(p, &header(&config, files, "processed pressure traces")));
    // The dataset and its cycles file, opened before the replay.
    let mut dataset = match &to.dataset {
        Some(root) => {
            let d = dataset_entry(root, &config, files)?;
            let cycles = d
                .create(Table::Cycles, cycle_table.columns())
                .map_err(usage)?;
            Some((d, cycles))
        }
        None => None,
    };
    let mut summary =
        if cycles_out.is_some() || dataset.is_some() || traces_out.is_some() || !to.recorded_points
        {
            Some(replay_rows(
                files,
                &config,
                &cycle_table,
                cycles_out.as_mut(),
                dataset.as_mut().map(|(_, w)| w),
                traces_out.as_mut(),
            )?)
        } else {
            None
        };
    let replayed_points = summary
        .as_mut()
        .map(|s| std::mem::take(&mut s.points))
        .unwrap_or_default();
    if let Some(w) = cycles_out {
        let rows = w.finish().map_err(runtime)?;
        if let Some(path) = &to.cycles {
            eprintln!("export: {rows} cycles to {}", path.display());
        }
    }
    let points = if !to.recorded_points {
        replayed_points
    } else if to.points.is_some() || dataset.is_some() {
        frictiond::replay::operating_points(files).map_err(runtime)?
    } else {
        Vec::new()
    };
    let kind = if to.recorded_points {
        "as logged"
    } else {
        "replayed"
    };
    if let (Some(w), Some(path)) = (traces_out, &to.traces) {
        let n = w.finish().map_err(runtime)?;
        eprintln!("export: {n} cylinder traces to {}", path.display());
    }
    let table = PointTable::for_points(&config.core, &points);
    if let Some(path) = &to.points {
        let mut w = create_table(path, table.columns(), &config, files, "operating points")?;
        for p in &points {
            w.write_row(&table.row(p)).map_err(runtime)?;
        }
        let rows = w.finish().map_err(runtime)?;
        eprintln!(
            "export: {rows} operating points ({kind}) to {}",
            path.display()
        );
    }
    if let Some((d, w)) = dataset {
        let (rows, path) = w.finish().map_err(runtime)?;
        eprintln!("export: {rows} cycles to {}", path.display());
        let (rows, path) = dataset_points(&d, &table, &points)?;
        eprintln!(
            "export: {rows} operating points ({kind}) to {}",
            path.display()
        );
    }
    if let Some(s) = summary {
        for k in &s.skipped {
            eprintln!("  skipped: {k}");
        }
        if let Some(e) = s.stopped_by {
            return Err(runtime(anyhow!("{e}")));
        }
    }
    Ok(())
}

/// The replay of an export: each cycle's row to the cycles table and the dataset's cycles
/// file, each processed trace to the MDF4 traces. The first write error ends the writing and
/// is returned after the replay.
fn replay_rows(
    files: &[PathBuf],
    config: &Config,
    cycle_table: &CycleTable,
    mut cycles_out: Option<&mut TableWriter>,
    mut dataset_cycles: Option<&mut DatasetFile>,
    mut traces_out: Option<&mut Mdf4Traces>,
) -> Result<ReplaySummary, Failure> {
    let mut write_error = None;
    let mut trace_error = None;
    let s = frictiond::replay::replay_observed(
        files,
        config,
        &frictiond::replay::ReplayOptions::default(),
        |r| {
            if write_error.is_some() {
                return;
            }
            let row = cycle_table.row(r);
            if let Some(w) = cycles_out.as_deref_mut() {
                if let Err(e) = w.write_row(&row) {
                    write_error = Some(anyhow!(e));
                }
            }
            if let Some(w) = dataset_cycles.as_deref_mut() {
                if let Err(e) = w.write_row(&row) {
                    write_error = Some(anyhow!(e));
                }
            }
        },
        |c| {
            if let (Completed::Trace(t), Some(w), None) =
                (c, traces_out.as_deref_mut(), &trace_error)
            {
                if let Err(e) = w.push(t) {
                    trace_error = Some(e);
                }
            }
        },
        |_| {},
    )
    .map_err(runtime)?;
    if let Some(e) = write_error {
        return Err(runtime(e));
    }
    if let Some(e) = trace_error {
        return Err(runtime(e));
    }
    Ok(s)
}

/// The header comment of an MDF4 file: what it holds and the recording's metadata (software
/// versions, engine, the effective config) as `record.key` properties.
fn header(config: &Config, files: &[PathBuf], what: &str) -> Mdf4Header {
    let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    Mdf4Header {
        text: format!("frictiond export: {what} of {}", names.join(", ")),
        group: what.to_string(),
        properties: config
            .recording_metadata()
            .records
            .into_iter()
            .flat_map(|(r, kv)| kv.into_iter().map(move |(k, v)| (format!("{r}.{k}"), v)))
            .collect(),
    }
}

/// A table file in the format its name asks for, MDF4 with the recording's header.
fn create_table(
    path: &Path,
    columns: Vec<frictiond::sinks::table::Column>,
    config: &Config,
    files: &[PathBuf],
    what: &str,
) -> Result<TableWriter, Failure> {
    let format = TableFormat::from_path(path).map_err(usage)?;
    TableWriter::create_described(path, format, columns, &header(config, files, what))
        .map_err(runtime)
}

/// The dataset entry of the recordings: the rig's partition, named after the first file.
fn dataset_entry(root: &Path, config: &Config, files: &[PathBuf]) -> Result<Entry, Failure> {
    let partition = config.partition().ok_or_else(|| {
        usage(anyhow!(
            "{}: the recording's config names no rig and campaign for the dataset: give \
             --set 'rig.name=\"cell-3\"' --set 'rig.campaign=\"oil-ageing\"' (and record \
             them with [rig] name and campaign from now on)",
            files[0].display()
        ))
    })?;
    Entry::open(root, partition, dataset::recording_name(&files[0])).map_err(usage)
}

/// The points table of a dataset entry.
fn dataset_points(
    entry: &Entry,
    table: &PointTable,
    points: &[OperatingPoint],
) -> Result<(u64, PathBuf), Failure> {
    let mut w = entry
        .create(Table::Points, table.columns())
        .map_err(usage)?;
    for p in points {
        w.write_row(&table.row(p)).map_err(runtime)?;
    }
    w.finish().map_err(runtime)
}
