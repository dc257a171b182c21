//! The friction map: operating points binned over speed x load x temperature, per stage.
//!
//! Binning (every level is a bin centre; a point goes to the nearest one):
//!
//! - **speed**: to the nearest of `speed_levels_rpm` when given (`--speed-levels`), else to
//!   the *observed* levels: the points' mean speeds sorted and split wherever two neighbours
//!   lie more than `speed_tolerance_rpm` (50) apart; each group's level is its mean rounded
//!   to 10 rpm.
//! - **load**: by the point's mean peak cylinder pressure `pmax_bar`, to the nearest of
//!   `load_levels_bar`, else observed levels as for speed with `load_tolerance_bar` (5),
//!   rounded to 1 bar. (The intake pressure is the other usual load axis; the operating
//!   point does not carry it yet, so pmax is the load here.)
//! - **temperature**: the point's mean of the oil channel (`oil_channel`, else the first
//!   temperature channel whose name contains "oil", else the first one) to the nearest of
//!   `temperature_levels_c`, else to the nearest multiple of `temperature_step_c` (5 C).
//!
//! Points without speed, pmax, FMEP or oil temperature are left out (and listed). Several
//! points in one bin are averaged: FMEP is the mean of their means, and its expanded
//! uncertainty is the largest of theirs combined in quadrature with the 95 % interval of
//! their spread (t · s / √n), which is conservative: the systematic part (flange class, TDC)
//! does not average down.

use std::collections::BTreeMap;
use std::path::Path;

use crate::core::stats::student_t_975;
use crate::result::OperatingPoint;

use super::CampaignError;

/// How points are binned.
#[derive(Debug, Clone, PartialEq)]
pub struct MapSpec {
    pub speed_levels_rpm: Option<Vec<f64>>,
    pub speed_tolerance_rpm: f64,
    pub load_levels_bar: Option<Vec<f64>>,
    pub load_tolerance_bar: f64,
    pub temperature_levels_c: Option<Vec<f64>>,
    pub temperature_step_c: f64,
    pub oil_channel: Option<String>,
}

impl Default for MapSpec {
    fn default() -> Self {
        MapSpec {
            speed_levels_rpm: None,
            speed_tolerance_rpm: 50.0,
            load_levels_bar: None,
            load_tolerance_bar: 5.0,
            temperature_levels_c: None,
            temperature_step_c: 5.0,
            oil_channel: None,
        }
    }
}

/// One bin of the map: stage x temperature x load x speed.
#[derive(Debug, Clone, PartialEq)]
pub struct MapRow {
    /// The strip-down stage (`points.stage`); "" when the run named none.
    pub stage: String,
    pub temperature_c: f64,
    pub load_bar: f64,
    pub speed_rpm: f64,
    /// Operating points and cycles averaged into the bin.
    pub points: u32,
    pub cycles: u32,
    pub speed_mean_rpm: f64,
    pub pmax_mean_bar: f64,
    pub oil_temperature_mean_c: f64,
    pub fmep_bar: f64,
    pub fmep_ci95_bar: f64,
    /// Expanded (k = 2) uncertainty of `fmep_bar`.
    pub fmep_u_bar: f64,
    pub friction_torque_nm: f64,
    pub friction_power_kw: f64,
    pub imep_net_bar: f64,
    pub bmep_bar: f64,
}

/// The map and what did not go into it.
#[derive(Debug, Clone, Default)]
pub struct FrictionMap {
    /// Sorted by stage, temperature, load, speed.
    pub rows: Vec<MapRow>,
    /// Points left out, with the reason.
    pub skipped: Vec<String>,
}

/// The oil temperature channel of a point.
fn oil_of(p: &OperatingPoint, channel: Option<&str>) -> Option<f64> {
    let t = &p.temperatures_c;
    let key = match channel {
        Some(c) => Some(c.to_string()),
        None => t
            .keys()
            .find(|k| k.to_ascii_lowercase().contains("oil"))
            .or_else(|| t.keys().next())
            .cloned(),
    }?;
    t.get(&key).map(|m| m.mean)
}

/// Observed levels: sorted values split at gaps wider than `tol`, each group's mean rounded
/// to a multiple of `round`.
pub fn observed_levels(values: &[f64], tol: f64, round: f64) -> Vec<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let mut levels = Vec::new();
    let mut group: Vec<f64> = Vec::new();
    for x in v {
        if let Some(last) = group.last() {
            if x - last > tol {
                levels.push(group.iter().sum::<f64>() / group.len() as f64);
                group.clear();
            }
        }
        group.push(x);
    }
    if !group.is_empty() {
        levels.push(group.iter().sum::<f64>() / group.len() as f64);
    }
    let mut out: Vec<f64> = levels.iter().map(|l| (l / round).round() * round).collect();
    out.dedup();
    out
}

/// The level nearest to `x`.
pub fn nearest(levels: &[f64], x: f64) -> f64 {
    levels
        .iter()
        .copied()
        .min_by(|a, b| (a - x).abs().total_cmp(&(b - x).abs()))
        .unwrap_or(x)
}

/// A bin key from a level (ordered, exact for levels written with up to 3 decimals).
fn key(x: f64) -> i64 {
    (x * 1000.0).round() as i64
}

/// Stage and the keys of the temperature, load and speed levels.
type BinKey = (String, i64, i64, i64);
/// The levels (temperature, load, speed) and the points of a bin.
type Bin<'a, 'b> = (f64, f64, f64, Vec<&'b Usable<'a>>);

struct Usable<'a> {
    p: &'a OperatingPoint,
    speed: f64,
    pmax: f64,
    oil: f64,
    fmep: f64,
}

/// Bins `points` into the friction map.
pub fn build_map(points: &[OperatingPoint], spec: &MapSpec) -> FrictionMap {
    let mut map = FrictionMap::default();
    let mut usable = Vec::new();
    for p in points {
        let speed = p.speed_rpm.map(|m| m.mean);
        let pmax = p.pmax_bar.map(|m| m.mean);
        let fmep = p.fmep_bar.map(|m| m.mean);
        let oil = oil_of(p, spec.oil_channel.as_deref());
        match (speed, pmax, oil, fmep) {
            (Some(speed), Some(pmax), Some(oil), Some(fmep)) => usable.push(Usable {
                p,
                speed,
                pmax,
                oil,
                fmep,
            }),
            _ => map.skipped.push(format!(
                "point {} (stage {:?}, cycles {}..={}): no {}",
                p.point,
                p.stage.as_deref().unwrap_or(""),
                p.first_cycle,
                p.last_cycle,
                [
                    ("speed", speed.is_none()),
                    ("pmax", pmax.is_none()),
                    ("oil temperature", oil.is_none()),
                    ("FMEP", fmep.is_none()),
                ]
                .iter()
                .filter(|(_, m)| *m)
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", ")
            )),
        }
    }
    let speeds: Vec<f64> = usable.iter().map(|u| u.speed).collect();
    let loads: Vec<f64> = usable.iter().map(|u| u.pmax).collect();
    let speed_levels = spec
        .speed_levels_rpm
        .clone()
        .unwrap_or_else(|| observed_levels(&speeds, spec.speed_tolerance_rpm, 10.0));
    let load_levels = spec
        .load_levels_bar
        .clone()
        .unwrap_or_else(|| observed_levels(&loads, spec.load_tolerance_bar, 1.0));
    let mut bins: BTreeMap<BinKey, Bin> = BTreeMap::new();
    for u in &usable {
        let t = match &spec.temperature_levels_c {
            Some(l) => nearest(l, u.oil),
            None => (u.oil / spec.temperature_step_c).round() * spec.temperature_step_c,
        };
        let l = nearest(&load_levels, u.pmax);
        let s = nearest(&speed_levels, u.speed);
        let stage = u.p.stage.clone().unwrap_or_default();
        bins.entry((stage, key(t), key(l), key(s)))
            .or_insert_with(|| (t, l, s, Vec::new()))
            .3
            .push(u);
    }
    for ((stage, ..), (t, l, s, us)) in bins {
        let n = us.len() as f64;
        let mean = |f: &dyn Fn(&Usable) -> f64| us.iter().map(|u| f(u)).sum::<f64>() / n;
        let fmep = mean(&|u| u.fmep);
        let spread = if us.len() > 1 {
            let var = us.iter().map(|u| (u.fmep - fmep).powi(2)).sum::<f64>() / (n - 1.0);
            student_t_975(us.len() - 1) * var.sqrt() / n.sqrt()
        } else {
            0.0
        };
        let ci_max = us
            .iter()
            .map(|u| u.p.fmep_bar.map_or(0.0, |m| m.ci95))
            .fold(0.0, f64::max);
        let u_max = us
            .iter()
            .map(|u| {
                u.p.fmep_uncertainty_bar
                    .unwrap_or_else(|| u.p.fmep_bar.map_or(0.0, |m| m.ci95))
            })
            .fold(0.0, f64::max);
        let opt_mean = |f: &dyn Fn(&OperatingPoint) -> Option<f64>| {
            let v: Vec<f64> = us.iter().filter_map(|u| f(u.p)).collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        map.rows.push(MapRow {
            stage,
            temperature_c: t,
            load_bar: l,
            speed_rpm: s,
            points: us.len() as u32,
            cycles: us.iter().map(|u| u.p.cycles - u.p.invalid_cycles).sum(),
            speed_mean_rpm: mean(&|u| u.speed),
            pmax_mean_bar: mean(&|u| u.pmax),
            oil_temperature_mean_c: mean(&|u| u.oil),
            fmep_bar: fmep,
            fmep_ci95_bar: ci_max.hypot(spread),
            fmep_u_bar: u_max.hypot(spread),
            friction_torque_nm: opt_mean(&|p| p.friction_torque_nm.map(|m| m.mean)),
            friction_power_kw: opt_mean(&|p| p.friction_power_kw.map(|m| m.mean)),
            imep_net_bar: opt_mean(&|p| p.imep_net_bar.map(|m| m.mean)),
            bmep_bar: opt_mean(&|p| p.bmep_bar.map(|m| m.mean)),
        });
    }
    map
}

/// The columns of `map.csv`, in order.
pub const COLUMNS: [&str; 16] = [
    "stage",
    "oil_temperature_c",
    "pmax_bar",
    "speed_rpm",
    "points",
    "cycles",
    "speed_mean_rpm",
    "pmax_mean_bar",
    "oil_temperature_mean_c",
    "fmep_bar",
    "fmep_ci95_bar",
    "fmep_u_bar",
    "friction_torque_nm",
    "friction_power_kw",
    "imep_net_bar",
    "bmep_bar",
];

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        String::new()
    }
}

/// `map.csv`: one line per bin, the columns of [`COLUMNS`]; `oil_temperature_c`, `pmax_bar`
/// and `speed_rpm` are the bin levels, the `*_mean_*` columns what the points measured.
/// Empty cells for values no point had.
pub fn to_csv(rows: &[MapRow]) -> String {
    let mut s = COLUMNS.join(",");
    s.push('\n');
    for r in rows {
        let cells = [
            csv_text(&r.stage),
            num(r.temperature_c),
            num(r.load_bar),
            num(r.speed_rpm),
            r.points.to_string(),
            r.cycles.to_string(),
            num(r.speed_mean_rpm),
            num(r.pmax_mean_bar),
            num(r.oil_temperature_mean_c),
            num(r.fmep_bar),
            num(r.fmep_ci95_bar),
            num(r.fmep_u_bar),
            num(r.friction_torque_nm),
            num(r.friction_power_kw),
            num(r.imep_net_bar),
            num(r.bmep_bar),
        ];
        s.push_str(&cells.join(","));
        s.push('\n');
    }
    s
}

fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// A parsed CSV table: header names and rows of cells (quotes handled, `#` lines skipped).
pub(crate) struct Table {
    pub header: Vec<String>,
    /// (line number, cells)
    pub rows: Vec<(usize, Vec<String>)>,
}

pub(crate) fn parse_table(text: &str, path: &Path) -> Result<Table, CampaignError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (_, head) = lines.next().ok_or_else(|| CampaignError::Table {
        path: path.to_owned(),
        line: 1,
        message: "empty: no header line".into(),
    })?;
    let header = split_csv(head)
        .into_iter()
        .map(|h| h.trim().to_string())
        .collect();
    let rows = lines.map(|(n, l)| (n, split_csv(l))).collect();
    Ok(Table { header, rows })
}

fn split_csv(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '"' if quoted && chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            '"' => quoted = !quoted,
            ',' if !quoted => out.push(std::mem::take(&mut cur)),
            c => cur.push(c),
        }
    }
    out.push(cur);
    out
}

impl Table {
    pub fn column(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    pub fn need(&self, name: &str, path: &Path) -> Result<usize, CampaignError> {
        self.column(name).ok_or_else(|| CampaignError::Table {
            path: path.to_owned(),
            line: 1,
            message: format!("no column `{name}` in the header"),
        })
    }
}

/// A number cell: empty is NaN, anything else must parse.
pub(crate) fn cell(
    cells: &[String],
    col: usize,
    name: &str,
    line: usize,
    path: &Path,
) -> Result<f64, CampaignError> {
    let text = cells.get(col).map(|s| s.trim()).unwrap_or("");
    if text.is_empty() {
        return Ok(f64::NAN);
    }
    text.parse().map_err(|_| CampaignError::Table {
        path: path.to_owned(),
        line,
        message: format!("column `{name}`: {text:?} is not a number"),
    })
}

/// Reads a `map.csv` written by [`to_csv`] (columns found by name).
pub fn from_csv(text: &str, path: &Path) -> Result<Vec<MapRow>, CampaignError> {
    let t = parse_table(text, path)?;
    let c: Vec<usize> = COLUMNS
        .iter()
        .map(|n| t.need(n, path))
        .collect::<Result<_, _>>()?;
    let mut rows = Vec::new();
    for (line, cells) in &t.rows {
        let f = |i: usize| cell(cells, c[i], COLUMNS[i], *line, path);
        let int = |i: usize| -> Result<u32, CampaignError> {
            let v = f(i)?;
            Ok(if v.is_finite() { v as u32 } else { 0 })
        };
        rows.push(MapRow {
            stage: cells.get(c[0]).cloned().unwrap_or_default(),
            temperature_c: f(1)?,
            load_bar: f(2)?,
            speed_rpm: f(3)?,
            points: int(4)?,
            cycles: int(5)?,
            speed_mean_rpm: f(6)?,
            pmax_mean_bar: f(7)?,
            oil_temperature_mean_c: f(8)?,
            fmep_bar: f(9)?,
            fmep_ci95_bar: f(10)?,
            fmep_u_bar: f(11)?,
            friction_torque_nm: f(12)?,
            friction_power_kw: f(13)?,
            imep_net_bar: f(14)?,
            bmep_bar: f(15)?,
        });
        if !rows.last().is_some_and(|r: &MapRow| r.fmep_bar.is_finite()) {
            return Err(CampaignError::Table {
                path: path.to_owned(),
                line: *line,
                message: "column `fmep_bar` is empty".into(),
            });
        }
    }
    Ok(rows)
}

/// Reads a `map.csv` file.
pub fn read_csv(path: &Path) -> Result<Vec<MapRow>, CampaignError> {
    let text = std::fs::read_to_string(path).map_err(|e| CampaignError::io(path, e))?;
    from_csv(&text, path)
}

/// Writes the map's table into `dir`: `map.csv` now. The hook for the Parquet table: once
/// `sinks::table` has its Parquet writer, call it here with the same columns.
pub fn write_tables(rows: &[MapRow], dir: &Path) -> Result<Vec<std::path::PathBuf>, CampaignError> {
    use crate::sinks::table::{Column, ColumnType, TableWriter, Value};
    let path = dir.join("map.csv");
    super::write_file(&path, to_csv(rows).as_bytes())?;
    // The same table as Parquet: `stage` text, `points` and `cycles` integers, the rest floats
    // (null where the CSV cell is empty).
    let parquet = dir.join("map.parquet");
    let columns = COLUMNS
        .iter()
        .map(|c| {
            let ty = match *c {
                "stage" => ColumnType::Text,
                "points" | "cycles" => ColumnType::Int,
                _ => ColumnType::Float,
            };
            Column::new(*c, ty)
        })
        .collect();
    let mut w = TableWriter::create(&parquet, columns)?;
    let f = |x: f64| {
        if x.is_finite() {
            Value::Float(x)
        } else {
            Value::Null
        }
    };
    for r in rows {
        w.write_row(&[
            Value::Text(r.stage.clone()),
            f(r.temperature_c),
            f(r.load_bar),
            f(r.speed_rpm),
            Value::Int(r.points as i64),
            Value::Int(r.cycles as i64),
            f(r.speed_mean_rpm),
            f(r.pmax_mean_bar),
            f(r.oil_temperature_mean_c),
            f(r.fmep_bar),
            f(r.fmep_ci95_bar),
            f(r.fmep_u_bar),
            f(r.friction_torque_nm),
            f(r.friction_power_kw),
            f(r.imep_net_bar),
            f(r.bmep_bar),
        ])?;
    }
    w.finish()?;
    Ok(vec![path, parquet])
}

/// The distinct values of a level, sorted.
pub fn levels(rows: &[MapRow], f: impl Fn(&MapRow) -> f64) -> Vec<f64> {
    let mut v: Vec<f64> = rows.iter().map(f).collect();
    v.sort_by(f64::total_cmp);
    v.dedup_by(|a, b| key(*a) == key(*b));
    v
}

/// The distinct stages, in first-seen order.
pub fn stages(rows: &[MapRow]) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for r in rows {
        if !v.contains(&r.stage) {
            v.push(r.stage.clone());
        }
    }
    v
}

/// Whether two levels are the same bin.
pub fn same(a: f64, b: f64) -> bool {
    key(a) == key(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observed_levels_split_at_gaps_and_round() {
        let l = observed_levels(&[1498.0, 1503.0, 2001.0, 1999.0, 2996.0], 50.0, 10.0);
        assert_eq!(l, vec![1500.0, 2000.0, 3000.0]);
        assert_eq!(nearest(&l, 2400.0), 2000.0);
    }
}
