//! The strip-down breakdown: friction split into crankshaft bearings, valve train and piston
//! group, by the combined measurement/simulation approach of pressurized motoring.
//!
//! Inputs per operating point (matched by the speed, load and oil temperature bins of the
//! maps, see below):
//!
//! - `FMEP_full`, `U_full`: the measured FMEP of the complete engine (map of stage `full`)
//!   with its expanded (k = 2) uncertainty;
//! - `FMEP_0`, `U_0`: the measured FMEP of stage 0, the engine stripped of the piston group
//!   (pistons, rings, connecting rods), so crankshaft with its bearings and valve train remain;
//! - `FMEP_B,full`, `U_B,full` and `FMEP_B,0`, `U_B,0`: the simulated friction of the
//!   crankshaft bearings (main and big-end bearings under the loads of each stage, an
//!   EHD/hydrodynamic bearing model), from the bearing tables, with their stated
//!   uncertainties.
//!
//! Then
//!
//! ```text
//! FMEP_valve_train   = FMEP_0 − FMEP_B,0
//! FMEP_piston_group  = FMEP_full − FMEP_valve_train − FMEP_B,full
//!                    = FMEP_full − FMEP_0 + FMEP_B,0 − FMEP_B,full
//! FMEP_bearings      = FMEP_B,full
//!
//! U_valve_train  = √(U_0² + U_B,0²)
//! U_piston_group = √(U_full² + U_0² + U_B,0² + U_B,full²)
//! ```
//!
//! The uncertainties are combined in quadrature, taking the four inputs as independent (the
//! valve train's share of `U_0` and `U_B,0` enters the piston group once, through the expanded
//! form). A bearing model error common to both stages is correlated in reality; then the
//! quadrature sum over-states `U_piston_group`, which is the safe side.
//!
//! Matching: a stage-0 row is taken at the same speed and oil temperature bin as the full
//! row, and at the same load bin when stage 0 has one; without its pistons stage 0 has no
//! compression, so usually it has one load level only, and then its nearest load is used
//! (the row says which, `stage0_pmax_bar`). A bearing row is the one nearest in speed
//! (within `speed_tolerance_rpm`), oil temperature (within `temperature_tolerance_c`) and,
//! when the table has `pmax_bar`, peak pressure (within `load_tolerance_bar`; the stage-0
//! table is matched at stage 0's own pmax). A table without `pmax_bar` is matched on speed and
//! temperature only.
//!
//! Further stages (`--stage NAME=MAP.csv`, e.g. `no_rings`) are carried along: each one's
//! FMEP and its difference to the stage before it in the given order (full, the further
//! stages, stage 0) with the quadrature uncertainty, for the picture of what each strip-down
//! step removed.

use std::path::Path;

use super::map::{self, MapRow};
use super::CampaignError;

/// One line of a bearing-friction table (`speed_rpm, pmax_bar, oil_temperature_c,
/// fmep_bearing_bar, fmep_bearing_u_bar`; `pmax_bar` may be missing).
#[derive(Debug, Clone, PartialEq)]
pub struct BearingRow {
    pub speed_rpm: f64,
    pub pmax_bar: Option<f64>,
    pub oil_temperature_c: f64,
    pub fmep_bearing_bar: f64,
    /// Expanded (k = 2) uncertainty stated by the simulation (bar).
    pub fmep_bearing_u_bar: f64,
}

/// Reads a bearing table (columns by name, any order, `#` comment lines).
pub fn bearings_from_csv(text: &str, path: &Path) -> Result<Vec<BearingRow>, CampaignError> {
    let t = map::parse_table(text, path)?;
    let speed = t.need("speed_rpm", path)?;
    let pmax = t.column("pmax_bar");
    let temp = t.need("oil_temperature_c", path)?;
    let f = t.need("fmep_bearing_bar", path)?;
    let u = t.need("fmep_bearing_u_bar", path)?;
    let mut out = Vec::new();
    for (line, cells) in &t.rows {
        let c = |col, name| map::cell(cells, col, name, *line, path);
        let row = BearingRow {
            speed_rpm: c(speed, "speed_rpm")?,
            pmax_bar: match pmax {
                Some(col) => Some(c(col, "pmax_bar")?).filter(|v| v.is_finite()),
                None => None,
            },
            oil_temperature_c: c(temp, "oil_temperature_c")?,
            fmep_bearing_bar: c(f, "fmep_bearing_bar")?,
            fmep_bearing_u_bar: c(u, "fmep_bearing_u_bar")?,
        };
        for (name, v) in [
            ("speed_rpm", row.speed_rpm),
            ("oil_temperature_c", row.oil_temperature_c),
            ("fmep_bearing_bar", row.fmep_bearing_bar),
            ("fmep_bearing_u_bar", row.fmep_bearing_u_bar),
        ] {
            if !v.is_finite() {
                return Err(CampaignError::Table {
                    path: path.to_owned(),
                    line: *line,
                    message: format!("column `{name}` is empty"),
                });
            }
        }
        out.push(row);
    }
    Ok(out)
}

/// Reads a bearing table file.
pub fn read_bearings(path: &Path) -> Result<Vec<BearingRow>, CampaignError> {
    let text = std::fs::read_to_string(path).map_err(|e| CampaignError::io(path, e))?;
    bearings_from_csv(&text, path)
}

/// Matching tolerances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchSpec {
    pub speed_tolerance_rpm: f64,
    pub load_tolerance_bar: f64,
    pub temperature_tolerance_c: f64,
}

impl Default for MatchSpec {
    fn default() -> Self {
        MatchSpec {
            speed_tolerance_rpm: 50.0,
            load_tolerance_bar: 5.0,
            temperature_tolerance_c: 2.5,
        }
    }
}

/// A value with its expanded uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValueU {
    pub value: f64,
    pub u: f64,
}

/// One further stage at a point: its FMEP and what the step to it removed.
#[derive(Debug, Clone, PartialEq)]
pub struct StageStep {
    pub stage: String,
    pub fmep: ValueU,
    /// FMEP of the stage before it (in the given order) minus this one's.
    pub removed: ValueU,
}

/// The breakdown at one operating point.
#[derive(Debug, Clone, PartialEq)]
pub struct BreakdownRow {
    pub speed_rpm: f64,
    pub pmax_bar: f64,
    pub oil_temperature_c: f64,
    /// The load bin of the stage-0 row used (equal to `pmax_bar` when stage 0 had it).
    pub stage0_pmax_bar: f64,
    pub fmep_full: ValueU,
    pub fmep_stage0: ValueU,
    pub bearing_full: ValueU,
    pub bearing_stage0: ValueU,
    pub valve_train: ValueU,
    pub piston_group: ValueU,
    pub steps: Vec<StageStep>,
}

/// The breakdown and the points that could not be split.
#[derive(Debug, Clone, Default)]
pub struct Breakdown {
    pub rows: Vec<BreakdownRow>,
    pub unmatched: Vec<String>,
}

fn vu(r: &MapRow) -> ValueU {
    ValueU {
        value: r.fmep_bar,
        u: r.fmep_u_bar,
    }
}

fn quad(us: &[f64]) -> f64 {
    us.iter().map(|u| u * u).sum::<f64>().sqrt()
}

/// The stage row at `full`'s speed and temperature bins, at its load bin if it has it, else
/// at its nearest load.
fn stage_row<'a>(rows: &'a [MapRow], full: &MapRow) -> Option<&'a MapRow> {
    let same_st: Vec<&MapRow> = rows
        .iter()
        .filter(|r| map::same(r.speed_rpm, full.speed_rpm))
        .filter(|r| map::same(r.temperature_c, full.temperature_c))
        .collect();
    same_st
        .iter()
        .find(|r| map::same(r.load_bar, full.load_bar))
        .or_else(|| {
            same_st.iter().min_by(|a, b| {
                (a.load_bar - full.load_bar)
                    .abs()
                    .total_cmp(&(b.load_bar - full.load_bar).abs())
            })
        })
        .copied()
}

/// The bearing row nearest to a point, within the tolerances.
pub fn match_bearing<'a>(
    table: &'a [BearingRow],
    speed: f64,
    pmax: f64,
    temperature: f64,
    m: &MatchSpec,
) -> Option<&'a BearingRow> {
    table
        .iter()
        .filter(|b| (b.speed_rpm - speed).abs() <= m.speed_tolerance_rpm)
        .filter(|b| (b.oil_temperature_c - temperature).abs() <= m.temperature_tolerance_c)
        .filter(|b| {
            b.pmax_bar
                .is_none_or(|p| (p - pmax).abs() <= m.load_tolerance_bar)
        })
        .min_by(|a, b| {
            let d = |r: &BearingRow| {
                ((r.speed_rpm - speed) / m.speed_tolerance_rpm).powi(2)
                    + ((r.oil_temperature_c - temperature) / m.temperature_tolerance_c).powi(2)
                    + r.pmax_bar
                        .map_or(0.0, |p| ((p - pmax) / m.load_tolerance_bar).powi(2))
            };
            d(a).total_cmp(&d(b))
        })
}

/// Splits the friction of every full-engine bin (see the module docs for the equations).
/// `stages` are the further stages in strip-down order, between full and stage 0.
pub fn breakdown(
    full: &[MapRow],
    stage0: &[MapRow],
    stages: &[(String, Vec<MapRow>)],
    bearings_full: &[BearingRow],
    bearings_stage0: &[BearingRow],
    m: &MatchSpec,
) -> Breakdown {
    let mut out = Breakdown::default();
    for f in full {
        let what = format!(
            "{} rpm, {} bar, {} C",
            f.speed_rpm, f.load_bar, f.temperature_c
        );
        let Some(s0) = stage_row(stage0, f) else {
            out.unmatched.push(format!("{what}: no stage-0 point"));
            continue;
        };
        let Some(bf) = match_bearing(bearings_full, f.speed_rpm, f.load_bar, f.temperature_c, m)
        else {
            out.unmatched
                .push(format!("{what}: no row in the full engine's bearing table"));
            continue;
        };
        let Some(b0) = match_bearing(
            bearings_stage0,
            s0.speed_rpm,
            s0.load_bar,
            s0.temperature_c,
            m,
        ) else {
            out.unmatched
                .push(format!("{what}: no row in stage 0's bearing table"));
            continue;
        };
        let (ff, f0) = (vu(f), vu(s0));
        let bearing_full = ValueU {
            value: bf.fmep_bearing_bar,
            u: bf.fmep_bearing_u_bar,
        };
        let bearing_stage0 = ValueU {
            value: b0.fmep_bearing_bar,
            u: b0.fmep_bearing_u_bar,
        };
        let valve_train = ValueU {
            value: f0.value - bearing_stage0.value,
            u: quad(&[f0.u, bearing_stage0.u]),
        };
        let piston_group = ValueU {
            value: ff.value - valve_train.value - bearing_full.value,
            u: quad(&[ff.u, f0.u, bearing_stage0.u, bearing_full.u]),
        };
        let mut steps = Vec::new();
        let mut prev = ff;
        for (name, rows) in stages {
            if let Some(r) = stage_row(rows, f) {
                let v = vu(r);
                steps.push(StageStep {
                    stage: name.clone(),
                    fmep: v,
                    removed: ValueU {
                        value: prev.value - v.value,
                        u: quad(&[prev.u, v.u]),
                    },
                });
                prev = v;
            }
        }
        if !stages.is_empty() {
            steps.push(StageStep {
                stage: "stage0".into(),
                fmep: f0,
                removed: ValueU {
                    value: prev.value - f0.value,
                    u: quad(&[prev.u, f0.u]),
                },
            });
        }
        out.rows.push(BreakdownRow {
            speed_rpm: f.speed_rpm,
            pmax_bar: f.load_bar,
            oil_temperature_c: f.temperature_c,
            stage0_pmax_bar: s0.load_bar,
            fmep_full: ff,
            fmep_stage0: f0,
            bearing_full,
            bearing_stage0,
            valve_train,
            piston_group,
            steps,
        });
    }
    out
}

/// `breakdown.csv`: one line per point; every value with its `_u_bar` (k = 2); further stages
/// as `fmep_<stage>_bar`, `removed_<stage>_bar` and their `_u_bar`.
pub fn to_csv(b: &Breakdown) -> String {
    let mut stage_names: Vec<String> = Vec::new();
    for r in &b.rows {
        for s in &r.steps {
            if !stage_names.contains(&s.stage) {
                stage_names.push(s.stage.clone());
            }
        }
    }
    let mut head: Vec<String> = [
        "speed_rpm",
        "pmax_bar",
        "oil_temperature_c",
        "stage0_pmax_bar",
    ]
    .map(String::from)
    .to_vec();
    for n in [
        "fmep_full",
        "fmep_stage0",
        "fmep_bearing_full",
        "fmep_bearing_stage0",
        "fmep_valve_train",
        "fmep_piston_group",
    ] {
        head.push(format!("{n}_bar"));
        head.push(format!("{n}_u_bar"));
    }
    for s in &stage_names {
        for n in [format!("fmep_{s}"), format!("removed_{s}")] {
            head.push(format!("{n}_bar"));
            head.push(format!("{n}_u_bar"));
        }
    }
    let mut out = head.join(",");
    out.push('\n');
    for r in &b.rows {
        let mut cells: Vec<String> = [
            r.speed_rpm,
            r.pmax_bar,
            r.oil_temperature_c,
            r.stage0_pmax_bar,
        ]
        .iter()
        .map(|v| format!("{v}"))
        .collect();
        for v in [
            r.fmep_full,
            r.fmep_stage0,
            r.bearing_full,
            r.bearing_stage0,
            r.valve_train,
            r.piston_group,
        ] {
            cells.push(format!("{}", v.value));
            cells.push(format!("{}", v.u));
        }
        for s in &stage_names {
            match r.steps.iter().find(|x| &x.stage == s) {
                Some(x) => {
                    for v in [x.fmep, x.removed] {
                        cells.push(format!("{}", v.value));
                        cells.push(format!("{}", v.u));
                    }
                }
                None => cells.extend(std::iter::repeat_n(String::new(), 4)),
            }
        }
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_without_pmax_matches_on_speed_and_temperature() {
        let t = bearings_from_csv(
            "speed_rpm,oil_temperature_c,fmep_bearing_bar,fmep_bearing_u_bar\n\
             1000,90,0.3,0.02\n2000,90,0.5,0.02\n2000,110,0.4,0.02\n",
            Path::new("b.csv"),
        )
        .unwrap();
        let m = MatchSpec::default();
        let b = match_bearing(&t, 1990.0, 120.0, 91.0, &m).unwrap();
        assert_eq!(b.fmep_bearing_bar, 0.5);
        assert!(match_bearing(&t, 1500.0, 120.0, 90.0, &m).is_none());
    }
}
