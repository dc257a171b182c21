//! Simulated journal-bearing friction tables: what a bearing simulation code (EHD / mobility
//! method) would hand the engineer for a campaign's holds, to subtract from a strip-down
//! stage's FMEP.
//!
//! One row per `sim.schedule` hold (cycles with `holding = true`), from the simulator's
//! truth: the means over the hold of speed, mean peak cylinder pressure, intake pressure,
//! media temperatures and the bearing component of the friction model. The "simulation" is
//! the truth with a documented model error: it over-predicts by [`BEARING_MODEL_BIAS`]
//! (2 %), and states an expanded (k = 2) uncertainty of [`BEARING_MODEL_U`] (5 %) of its
//! value, which covers the bias.

use std::collections::BTreeMap;

use crate::sim::CycleTruth;

/// Relative systematic error of the simulated bearing friction.
pub const BEARING_MODEL_BIAS: f64 = 0.02;
/// Relative expanded (k = 2) uncertainty stated with it.
pub const BEARING_MODEL_U: f64 = 0.05;

/// The header of [`BearingTable::csv`].
pub const BEARING_CSV_HEADER: &str = "stage,step,speed_rpm,intake_pressure_bar,pmax_bar,oil_temperature_c,coolant_temperature_c,fmep_bearing_bar,fmep_bearing_u_bar,fmep_bearing_truth_bar";

#[derive(Debug, Clone, Default)]
struct Sums {
    n: u64,
    speed: f64,
    intake: f64,
    pmax: f64,
    oil: f64,
    coolant: f64,
    bearing: f64,
}

/// Collects the truth of a run into the bearing table.
#[derive(Debug, Clone, Default)]
pub struct BearingTable {
    stage: String,
    /// By schedule step (`-1`: no schedule).
    holds: BTreeMap<i64, Sums>,
}

impl BearingTable {
    pub fn new() -> BearingTable {
        BearingTable::default()
    }

    /// Takes one cycle's truth; only holding cycles count.
    pub fn push(&mut self, t: &CycleTruth) {
        if !t.holding {
            return;
        }
        self.stage = t.stage.name().to_string();
        let key = t.schedule_step.map_or(-1, i64::from);
        let s = self.holds.entry(key).or_default();
        let n_cyl = t.cylinders.len().max(1) as f64;
        s.n += 1;
        s.speed += t.speed_rpm;
        s.intake += t.manifold_pressure_bar;
        s.pmax += t.cylinders.iter().map(|c| c.pmax_bar).sum::<f64>() / n_cyl;
        s.oil += t.oil_temperature_c;
        s.coolant += t.coolant_temperature_c;
        s.bearing += t.fmep_bearing_bar;
    }

    /// The table as CSV: one row per hold, in schedule order.
    pub fn csv(&self) -> String {
        let mut out = String::from(BEARING_CSV_HEADER);
        out.push('\n');
        for (step, s) in &self.holds {
            let n = s.n.max(1) as f64;
            let truth = s.bearing / n;
            let sim = truth * (1.0 + BEARING_MODEL_BIAS);
            let step = if *step < 0 {
                String::new()
            } else {
                step.to_string()
            };
            out.push_str(&format!(
                "{},{step},{:.1},{:.3},{:.2},{:.2},{:.2},{:.5},{:.5},{:.5}\n",
                self.stage,
                s.speed / n,
                s.intake / n,
                s.pmax / n,
                s.oil / n,
                s.coolant / n,
                sim,
                BEARING_MODEL_U * sim,
                truth
            ));
        }
        out
    }
}
