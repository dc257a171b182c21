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

/// A trace file with what its conversion into records needs.
pub struct TraceInput {
    pub config: Config,
    pub traces: csv::Traces,
    pub speed_rpm: f64,
    pub torque_nm: Option<f64>,
}

impl TraceInput {
    /// The file's records one at a time (see [`traces::TraceRecords`]).
    pub fn records(&self) -> Result<(traces::TraceRecords<'_>, traces::Mapping), Failure> {
        traces::TraceRecords::new(
            &self.traces,
            &self.config.core,
            self.speed_rpm,
            self.torque_nm,
        )
        .map_err(usage)
    }
}

/// Loads a trace file, and the speed and torque the file lacks from the flags or the config's
/// `[csv]` table.
pub fn load_trace_input(
    cfg: &ConfigArgs,
    path: &Path,
    trace: &TraceArgs,
    extra_sets: &[String],
) -> Result<TraceInput, Failure> {
    let (config, traces) = load_traces(cfg, path, trace.layout, extra_sets)?;
    let speed_rpm = trace
        .speed_rpm
        .or(config.raw.csv.speed_rpm)
        .ok_or_else(|| {
            usage(anyhow!(
                "{}: the file has no time base: give --speed-rpm or csv.speed_rpm",
                path.display()
            ))
        })?;
    let torque_nm = trace.torque_nm.or(config.raw.csv.torque_nm);
    Ok(TraceInput {
        config,
        traces,
        speed_rpm,
        torque_nm,
    })
}

/// Loads a trace file as records: the config adapted to the file, and the speed and torque
/// the file lacks from the flags or the config's `[csv]` table.
pub fn load_trace_records(
    cfg: &ConfigArgs,
    path: &Path,
    trace: &TraceArgs,
    extra_sets: &[String],
) -> Result<(Config, Vec<Record>), Failure> {
    let input = load_trace_input(cfg, path, trace, extra_sets)?;
    let (records, _) = traces::to_records(
        &input.traces,
        &input.config.core,
        input.speed_rpm,
        input.torque_nm,
    )
    .map_err(usage)?;
    Ok((input.config, records))
}
