//! The bearing-simulation hand-off (`frictiond bearing-inputs`): per operating point, the
//! boundary conditions a journal-bearing (EHD / mobility-method) simulation needs, from the
//! rig's measurements.
//!
//! ```text
//!  recordings ─► replay, every cycle's trace ─► mean pressure curve per point ─┐
//!  operating points (speed, supply, shells, oil pressure) ─────────────────────┴► BearingInputs
//!  BearingInputs ─► DIR/points.csv, DIR/<stage>-<recording>-point-NNN.csv
//!  the simulation's answer ─► a bearing table (`breakdown::bearings_from_csv`) ─► breakdown
//! ```
//!
//! The pressure curve is the mean over the point's valid cycles of each cylinder's
//! processed (filtered, TDC-aligned, pegged) pressure, resampled onto a common grid from
//! -360 to 360 deg of the cylinder's own crank angle (0 = its firing TDC). The main bearings'
//! equivalent temperature weights the supply and the shells' mean by `bearings.shell_weight`;
//! the big ends are that plus `bearings.big_end_offset_k`.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::{group_runs, write_file, CampaignError};
use crate::config::bearings::BearingSpec;
use crate::replay::{self, Completed, ReplayOptions};
use crate::result::{OperatingPoint, ProcessedTrace};

/// One cylinder's pressure averaged over cycles, on the common grid.
#[derive(Debug, Clone, Default)]
struct CurveSum {
    sum: Vec<f64>,
    cycles: u32,
}

/// The mean pressure curves of one point, one per cylinder, over `angle_deg`.
#[derive(Debug, Clone, PartialEq)]
pub struct MeanCurves {
    pub angle_deg: Vec<f64>,
    /// (cylinder number, pressure in bar at each angle), by cylinder.
    pub cylinders: Vec<(u32, Vec<f64>)>,
    /// Valid cycles averaged.
    pub cycles: u32,
}

impl MeanCurves {
    /// The mean over the cylinders of each curve's peak (bar).
    pub fn pmax_bar(&self) -> Option<f64> {
        if self.cylinders.is_empty() {
            return None;
        }
        let peaks = self
            .cylinders
            .iter()
            .map(|(_, p)| p.iter().copied().fold(f64::NEG_INFINITY, f64::max));
        Some(peaks.sum::<f64>() / self.cylinders.len() as f64)
    }
}

/// `trace` at the angles `-360 + j * step_deg` of its own crank angle, `j = 0..=720 / step`,
/// linear between its samples; the trace spans one whole cycle, so angles wrap around it.
fn resample(trace: &ProcessedTrace, step_deg: f64, out: &mut [f64]) {
    let p = &trace.pressure_bar;
    let last = p.len().saturating_sub(1);
    for (j, o) in out.iter_mut().enumerate() {
        let theta = -360.0 + j as f64 * step_deg;
        let x = (theta - trace.angle_start_deg).rem_euclid(720.0) / trace.angle_step_deg;
        let i = (x.floor() as usize).min(last);
        let f = x - i as f64;
        let next = (i + 1).min(last);
        *o = f64::from(p[i]) * (1.0 - f) + f64::from(p[next]) * f;
    }
}

/// Averages the traces of the cycles a point spans, as results, traces and points leave the
/// core in turn. Pure: it sees only what the replay hands it.
#[derive(Debug, Default)]
pub struct CurveAverager {
    /// Traces of the recent cycles, by cycle.
    traces: BTreeMap<u64, Vec<ProcessedTrace>>,
    valid: BTreeMap<u64, bool>,
    /// How many cycles back a point can reach (`points.cycles`).
    keep: u64,
}

impl CurveAverager {
    pub fn new(point_cycles: u32) -> CurveAverager {
        CurveAverager {
            keep: u64::from(point_cycles) + 1,
            ..CurveAverager::default()
        }
    }

    pub fn result(&mut self, cycle: u64, valid: bool) {
        self.valid.insert(cycle, valid);
        // A point spans its last `points.cycles` cycles: older ones are no longer needed.
        let oldest = cycle.saturating_sub(self.keep);
        self.valid = self.valid.split_off(&oldest);
        self.traces = self.traces.split_off(&oldest);
    }

    pub fn trace(&mut self, t: &ProcessedTrace) {
        self.traces.entry(t.cycle).or_default().push(t.clone());
    }

    /// The mean curves over the valid cycles of `first..=last` whose traces are kept.
    pub fn mean(&self, first: u64, last: u64) -> MeanCurves {
        let step = self
            .traces
            .range(first..=last)
            .flat_map(|(_, t)| t.first())
            .map(|t| t.angle_step_deg)
            .next()
            .unwrap_or(1.0);
        let n = (720.0 / step).round() as usize + 1;
        let mut sums: BTreeMap<u32, CurveSum> = BTreeMap::new();
        let mut cycles = 0;
        let mut buf = vec![0.0; n];
        for (cycle, traces) in self.traces.range(first..=last) {
            if self.valid.get(cycle) != Some(&true) {
                continue;
            }
            cycles += 1;
            for t in traces.iter().filter(|t| t.angle_step_deg == step) {
                resample(t, step, &mut buf);
                let s = sums.entry(t.cylinder).or_insert_with(|| CurveSum {
                    sum: vec![0.0; n],
                    cycles: 0,
                });
                s.sum.iter_mut().zip(&buf).for_each(|(a, b)| *a += b);
                s.cycles += 1;
            }
        }
        MeanCurves {
            angle_deg: (0..n).map(|j| -360.0 + j as f64 * step).collect(),
            cylinders: sums
                .into_iter()
                .map(|(k, s)| {
                    let c = f64::from(s.cycles.max(1));
                    (k, s.sum.into_iter().map(|v| v / c).collect())
                })
                .collect(),
            cycles,
        }
    }
}

/// What a bearing simulation gets for one operating point.
#[derive(Debug, Clone)]
pub struct BearingInputs {
    /// The run's first recording.
    pub recording: PathBuf,
    pub stage: String,
    pub point: OperatingPoint,
    pub curves: MeanCurves,
    pub supply_c: Option<f64>,
    /// Each shell channel's mean (C), in `bearings.shell_temperatures` order.
    pub shells_c: Vec<(String, Option<f64>)>,
    pub main_bearing_c: Option<f64>,
    pub big_end_c: Option<f64>,
    pub spec: BearingSpec,
}

impl BearingInputs {
    /// Forms one point's inputs from its operating point, its curves and `[bearings]`.
    pub fn new(
        recording: &Path,
        point: &OperatingPoint,
        curves: MeanCurves,
        spec: &BearingSpec,
    ) -> BearingInputs {
        let temperature = |name: &str| point.temperatures_c.get(name).map(|m| m.mean);
        let supply_c = spec.supply_temperature.as_deref().and_then(temperature);
        let shells_c: Vec<(String, Option<f64>)> = spec
            .shell_temperatures
            .iter()
            .map(|n| (n.clone(), temperature(n)))
            .collect();
        let read: Vec<f64> = shells_c.iter().filter_map(|(_, v)| *v).collect();
        let main_bearing_c = supply_c.map(|s| spec.main_bearing_c(s, &read));
        BearingInputs {
            recording: recording.to_owned(),
            stage: point.stage.clone().unwrap_or_else(|| "full".into()),
            point: point.clone(),
            curves,
            supply_c,
            shells_c,
            main_bearing_c,
            big_end_c: main_bearing_c.map(|t| t + spec.big_end_offset_k),
            spec: spec.clone(),
        }
    }

    /// The file name of the point's pressure curves.
    pub fn curve_file(&self) -> String {
        let stem = self
            .recording
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        format!("{}-{stem}-point-{:03}.csv", self.stage, self.point.point)
    }

    /// The pressure curves as CSV: crank angle, then one column per cylinder.
    pub fn curve_csv(&self) -> String {
        let mut out = format!(
            "# frictiond bearing-inputs: mean cylinder pressure of point {} ({} valid cycles) of {}, stage {}\n\
             # crank angle in each cylinder's own frame (0 deg = its firing TDC); absolute pressure\n",
            self.point.point,
            self.curves.cycles,
            self.recording.display(),
            self.stage
        );
        out.push_str("crank_angle_deg");
        for (k, _) in &self.curves.cylinders {
            let _ = write!(out, ",p_cyl{k}_bar");
        }
        out.push('\n');
        for (j, a) in self.curves.angle_deg.iter().enumerate() {
            let _ = write!(out, "{a:.3}");
            for (_, p) in &self.curves.cylinders {
                let _ = write!(out, ",{:.4}", p[j]);
            }
            out.push('\n');
        }
        out
    }
}

/// The columns of `points.csv` before the shells' and after them.
const HEAD: &str = "recording,stage,point,label,first_cycle,last_cycle,cycles,speed_rpm,intake_pressure_bar,pmax_bar,oil_supply_temperature_c,oil_supply_pressure_bar";
const TAIL: &str =
    "shell_weight,main_bearing_temperature_c,big_end_offset_k,big_end_temperature_c,pressure_file";

/// `points.csv`: one row per point, the shells' columns (`shell_<channel>_c`) the union of
/// every run's.
pub fn points_csv(inputs: &[BearingInputs]) -> String {
    let mut shells: Vec<&str> = Vec::new();
    for i in inputs {
        for (n, _) in &i.shells_c {
            if !shells.contains(&n.as_str()) {
                shells.push(n);
            }
        }
    }
    let mut out = String::from(
        "# frictiond bearing-inputs: one row per operating point; temperatures in C, pressures in bar (cylinder: absolute, oil: gauge), speed in rpm\n",
    );
    out.push_str(HEAD);
    for s in &shells {
        let _ = write!(out, ",shell_{s}_c");
    }
    let _ = writeln!(out, ",{TAIL}");
    let num = |v: Option<f64>, digits: usize| match v.filter(|v| v.is_finite()) {
        Some(v) => format!("{v:.digits$}"),
        None => String::new(),
    };
    for i in inputs {
        let p = &i.point;
        let _ = write!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            csv_text(&i.recording.display().to_string()),
            csv_text(&i.stage),
            p.point,
            csv_text(p.label.as_deref().unwrap_or("")),
            p.first_cycle,
            p.last_cycle,
            i.curves.cycles,
            num(p.speed_rpm.map(|m| m.mean), 2),
            num(p.intake_pressure_bar.map(|m| m.mean), 4),
            num(i.curves.pmax_bar(), 3),
            num(i.supply_c, 3),
            num(p.oil_pressure_bar.map(|m| m.mean), 4),
        );
        for s in &shells {
            let v = i
                .shells_c
                .iter()
                .find(|(n, _)| n == s)
                .and_then(|(_, v)| *v);
            let _ = write!(out, ",{}", num(v, 3));
        }
        let _ = writeln!(
            out,
            ",{},{},{},{},{}",
            i.spec.shell_weight,
            num(i.main_bearing_c, 3),
            i.spec.big_end_offset_k,
            num(i.big_end_c, 3),
            csv_text(&i.curve_file())
        );
    }
    out
}

/// A text cell, quoted where it holds a separator or a quote.
fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Replays each run of `paths` with its recorded config (plus `sets`), every cycle's trace
/// kept, and forms the inputs of each of its operating points.
pub fn bearing_inputs(
    paths: &[PathBuf],
    sets: &[String],
) -> Result<Vec<BearingInputs>, CampaignError> {
    if paths.is_empty() {
        return Err(CampaignError::Input("no recording given".into()));
    }
    let mut out = Vec::new();
    for run in group_runs(paths)? {
        let mut sets = sets.to_vec();
        // Every cycle's trace at full resolution: the curves average them.
        sets.push("record.trace_every_cycles=1".into());
        sets.push("record.trace_decimation=1".into());
        let config = replay::replay_config(&run, None, &sets)?;
        let spec = &config.bearings;
        if spec.supply_temperature.is_none() {
            return Err(CampaignError::Input(format!(
                "{}: the config names no oil supply temperature: set bearings.supply_temperature to its channel (e.g. --set 'bearings.supply_temperature=\"oil_supply\"')",
                run[0].display()
            )));
        }
        // Results and traces reach the averager through two callbacks of one replay.
        let averager = RefCell::new(CurveAverager::new(config.core.points.cycles));
        let mut run_inputs = Vec::new();
        replay::replay_observed(
            &run,
            &config,
            &ReplayOptions::default(),
            |r| averager.borrow_mut().result(r.cycle, r.valid),
            |c| match c {
                Completed::Trace(t) => averager.borrow_mut().trace(t),
                Completed::Point(p) => {
                    let curves = averager.borrow().mean(p.first_cycle, p.last_cycle);
                    run_inputs.push(BearingInputs::new(&run[0], p, curves, spec));
                }
            },
            |_| {},
        )?;
        if run_inputs.is_empty() {
            return Err(CampaignError::Input(format!(
                "{}: no operating point in the recording (a steady hold of [points] cycles, or an operator's mark, makes one)",
                run[0].display()
            )));
        }
        out.extend(run_inputs);
    }
    Ok(out)
}

/// Writes `points.csv` and each point's pressure curves into `dir`; returns the files.
pub fn write_inputs(dir: &Path, inputs: &[BearingInputs]) -> Result<Vec<PathBuf>, CampaignError> {
    std::fs::create_dir_all(dir).map_err(|e| CampaignError::io(dir, e))?;
    let mut files = Vec::new();
    for i in inputs {
        let path = dir.join(i.curve_file());
        write_file(&path, i.curve_csv().as_bytes())?;
        files.push(path);
    }
    let path = dir.join("points.csv");
    write_file(&path, points_csv(inputs).as_bytes())?;
    files.push(path);
    Ok(files)
}

/// One row of `points.csv` as a bearing simulation reads it back.
#[derive(Debug, Clone, PartialEq)]
pub struct InputRow {
    pub stage: String,
    pub point: u32,
    pub speed_rpm: f64,
    /// The mean over the cylinders of each mean curve's peak (bar abs).
    pub pmax_bar: f64,
    pub oil_supply_temperature_c: f64,
    pub oil_supply_pressure_bar: Option<f64>,
    pub main_bearing_temperature_c: f64,
    pub big_end_temperature_c: f64,
    /// The point's pressure curves, beside `points.csv`.
    pub pressure_file: PathBuf,
}

/// Reads `points.csv` (as [`write_inputs`] writes it), naming the file, line and column of a
/// bad cell.
pub fn read_points(path: &Path) -> Result<Vec<InputRow>, CampaignError> {
    let text = std::fs::read_to_string(path).map_err(|e| CampaignError::io(path, e))?;
    let t = super::map::parse_table(&text, path)?;
    let col = |name| t.need(name, path);
    let (stage, point, speed, pmax) = (
        col("stage")?,
        col("point")?,
        col("speed_rpm")?,
        col("pmax_bar")?,
    );
    let (supply, oil_p, main, big_end, file) = (
        col("oil_supply_temperature_c")?,
        col("oil_supply_pressure_bar")?,
        col("main_bearing_temperature_c")?,
        col("big_end_temperature_c")?,
        col("pressure_file")?,
    );
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut out = Vec::new();
    for (line, cells) in &t.rows {
        let num = |c: usize, name: &str| super::map::cell(cells, c, name, *line, path);
        let need = |c: usize, name: &str| {
            let v = num(c, name)?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(CampaignError::Table {
                    path: path.to_owned(),
                    line: *line,
                    message: format!("column `{name}` is empty"),
                })
            }
        };
        out.push(InputRow {
            stage: cells.get(stage).cloned().unwrap_or_default(),
            point: need(point, "point")? as u32,
            speed_rpm: need(speed, "speed_rpm")?,
            pmax_bar: need(pmax, "pmax_bar")?,
            oil_supply_temperature_c: need(supply, "oil_supply_temperature_c")?,
            oil_supply_pressure_bar: Some(num(oil_p, "oil_supply_pressure_bar")?)
                .filter(|v| v.is_finite()),
            main_bearing_temperature_c: need(main, "main_bearing_temperature_c")?,
            big_end_temperature_c: need(big_end, "big_end_temperature_c")?,
            pressure_file: dir.join(cells.get(file).cloned().unwrap_or_default()),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(cycle: u64, start: f64, f: impl Fn(f64) -> f64) -> ProcessedTrace {
        let step = 0.5;
        ProcessedTrace {
            cycle,
            cylinder: 1,
            t_end_ns: 0,
            angle_start_deg: start,
            angle_step_deg: step,
            pressure_bar: (0..=1440)
                .map(|j| f(start + j as f64 * step) as f32)
                .collect(),
            volume_cm3: Vec::new(),
            cam_torque_nm: Vec::new(),
            heat_release_start_deg: None,
            heat_release_j_per_deg: Vec::new(),
        }
    }

    /// A periodic curve, so a window that starts anywhere resamples to the same values.
    fn curve(theta: f64) -> f64 {
        1.0 + 50.0 * (-(theta.rem_euclid(720.0) - 360.0).powi(2) / 800.0).exp()
    }

    #[test]
    fn a_window_that_starts_elsewhere_resamples_onto_the_common_grid() {
        let t = trace(0, -180.25, |a| curve(a + 360.0));
        let mut out = vec![0.0; 1441];
        resample(&t, 0.5, &mut out);
        for (j, v) in out.iter().enumerate() {
            let theta = -360.0 + j as f64 * 0.5;
            // Linear interpolation of a curve with a second derivative below 0.13 bar/deg^2
            // over a quarter degree.
            assert!((v - curve(theta + 360.0)).abs() < 0.01, "{theta}: {v}");
        }
    }

    #[test]
    fn only_valid_cycles_of_the_span_are_averaged() {
        let mut a = CurveAverager::new(3);
        for c in 0..6u64 {
            a.result(c, c != 4);
            a.trace(&trace(c, -360.0, |_| c as f64));
        }
        let m = a.mean(3, 5);
        assert_eq!(m.cycles, 2);
        assert_eq!(m.cylinders[0].1[100], 4.0); // (3 + 5) / 2
        assert_eq!(m.angle_deg.first(), Some(&-360.0));
        assert_eq!(m.angle_deg.last(), Some(&360.0));
        // Cycles more than `points.cycles` + 1 back are gone.
        assert!(!a.traces.contains_key(&0) && a.traces.contains_key(&1));
    }
}
