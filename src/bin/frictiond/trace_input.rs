//! Trace files as the input of `analyze`, `import` and `calibrate-tdc`: the config adapted to
//! the file, and the records.

use std::path::Path;

use anyhow::anyhow;
use frictiond::config::Config;
use frictiond::record::Record;
use frictiond::sources::{csv, traces};

use crate::args::{ConfigArgs, LayoutArg, TraceArgs};
use crate::failure::{usage, Failure};

/// Loads a trace file and the config adapted to it (encoder resolution and marks).
pub fn load_traces(
    cfg: &ConfigArgs,
    path: &Path,
    layout: Option<LayoutArg>,
    extra_sets: &[String],
) -> Result<(Config, csv::Traces), Failure> {
    let base = Config::load(&cfg.config, &cfg.sets).map_err(usage)?;
    let layout = match layout {
        Some(LayoutArg::Wide) => csv::Layout::Wide,
        Some(LayoutArg::Long) => csv::Layout::Long,
        None => match base.raw.csv.layout.as_deref() {
            Some("long") => csv::Layout::Long,
            _ => csv::Layout::Wide,
        },
    };
    let traces = csv::read_file(path, layout).map_err(usage)?;
    // The file decides the encoder; the user's own --set still win.
    let mut sets = traces::encoder_overrides(&traces);
    sets.extend_from_slice(extra_sets);
    sets.extend(cfg.sets.iter().cloned());
    let config = Config::load(&cfg.config, &sets).map_err(usage)?;
    Ok((config, traces))
}

/// Loads a trace file as records: the config adapted to the file, and the speed and torque
/// the file lacks from the flags or the config's `[csv]` table.
pub fn load_trace_records(
    cfg: &ConfigArgs,
    path: &Path,
    trace: &TraceArgs,
    extra_sets: &[String],
) -> Result<(Config, csv::Traces, Vec<Record>, traces::Mapping), Failure> {
    let (config, traces) = load_traces(cfg, path, trace.layout, extra_sets)?;
    let speed = trace
        .speed_rpm
        .or(config.raw.csv.speed_rpm)
        .ok_or_else(|| {
            usage(anyhow!(
                "{}: the file has no time base: give --speed-rpm or csv.speed_rpm",
                path.display()
            ))
        })?;
    let torque = trace.torque_nm.or(config.raw.csv.torque_nm);
    let (records, mapping) =
        traces::to_records(&traces, &config.core, speed, torque).map_err(usage)?;
    Ok((config, traces, records, mapping))
}
