//! `export`: recordings as flat tables (CSV or Parquet).

use std::path::{Path, PathBuf};

use anyhow::anyhow;

use crate::failure::{runtime, usage, Failure};

/// `frictiond export`: the cycles of a replay and the operating points (the replay's, or
/// with `recorded_points` the logged ones) as CSV or Parquet tables.
pub fn export(
    files: &[PathBuf],
    config_file: Option<&Path>,
    sets: &[String],
    cycles_to: Option<&Path>,
    points_to: Option<&Path>,
    recorded_points: bool,
) -> Result<(), Failure> {
    use frictiond::sinks::table::{CycleTable, PointTable, TableFormat, TableWriter};
    if cycles_to.is_none() && points_to.is_none() {
        return Err(usage(anyhow!(
            "nothing to export: give --cycles OUT and/or --points OUT"
        )));
    }
    for to in [cycles_to, points_to].into_iter().flatten() {
        TableFormat::from_path(to).map_err(usage)?;
    }
    let config = frictiond::replay::replay_config(files, config_file, sets).map_err(usage)?;
    let cycle_table = CycleTable::new(&config.core);
    let mut cycles_out = match cycles_to {
        Some(path) => Some(TableWriter::create(path, cycle_table.columns()).map_err(runtime)?),
        None => None,
    };
    let mut write_error = None;
    let mut replayed_points = Vec::new();
    let mut summary = None;
    if cycles_out.is_some() || !recorded_points {
        let mut s = frictiond::replay::replay(
            files,
            &config,
            &frictiond::replay::ReplayOptions::default(),
            |r| {
                if let Some(w) = &mut cycles_out {
                    if write_error.is_none() {
                        if let Err(e) = w.write_row(&cycle_table.row(r)) {
                            write_error = Some(e);
                        }
                    }
                }
            },
            |_| {},
        )
        .map_err(runtime)?;
        if let Some(e) = write_error {
            return Err(runtime(e));
        }
        replayed_points = std::mem::take(&mut s.points);
        summary = Some(s);
    }
    if let Some(w) = cycles_out {
        let rows = w.finish().map_err(runtime)?;
        if let Some(path) = cycles_to {
            eprintln!("export: {rows} cycles to {}", path.display());
        }
    }
    if let Some(path) = points_to {
        let points = if recorded_points {
            frictiond::replay::operating_points(files).map_err(runtime)?
        } else {
            replayed_points
        };
        let table = PointTable::for_points(&config.core, &points);
        let mut w = TableWriter::create(path, table.columns()).map_err(runtime)?;
        for p in &points {
            w.write_row(&table.row(p)).map_err(runtime)?;
        }
        let rows = w.finish().map_err(runtime)?;
        eprintln!(
            "export: {rows} operating points ({}) to {}",
            if recorded_points {
                "as logged"
            } else {
                "replayed"
            },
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
