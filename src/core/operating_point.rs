//! Operating points: a steady stretch of cycles (or one an operator marked) averaged into one
//! record with means and 95 % intervals.
//!
//! ```text
//!  cycles ─► SteadyDetector ── steady ──► averaging `points.cycles` cycles ─► OperatingPoint
//!  mark ────────────────────────────────► averaging (steady or not)       ─┘
//! ```
//!
//! After a steady point is taken, the next one waits until the operating point has been
//! unsteady at least once, so a long hold gives one point, not a string of them. A mark starts
//! an average at once (a running average is restarted by it) and names the point.
//!
//! The detector is pure: it sees only results and marks, in sequence order, so a replay gives
//! the same points as the live run.

use std::collections::BTreeMap;

use crate::core::stats::student_t_975;
use crate::core::steady::{SteadyBands, SteadyDetector};
use crate::result::{CycleResult, MeanCi, OperatingPoint, PointTrigger};

/// `[points]`: how an operating point is averaged.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointSpec {
    /// Whether steady stretches become points by themselves (marks always do).
    #[serde(default = "yes")]
    pub on_steady: bool,
    /// Cycles averaged into one point (valid and invalid ones count; invalid ones are left out
    /// of the means).
    #[serde(default = "default_cycles")]
    pub cycles: u32,
    /// The strip-down stage of the run ("full", "no_pistons", …), copied into every point.
    #[serde(default)]
    pub stage: Option<String>,
}

fn yes() -> bool {
    true
}
fn default_cycles() -> u32 {
    100
}

impl Default for PointSpec {
    fn default() -> Self {
        PointSpec {
            on_steady: true,
            cycles: default_cycles(),
            stage: None,
        }
    }
}

/// Sums of one quantity over the cycles of a point.
#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    n: u32,
    sum: f64,
    sum_sq: f64,
}

impl Acc {
    fn add(&mut self, v: Option<f64>) {
        if let Some(v) = v.filter(|v| v.is_finite()) {
            self.n += 1;
            self.sum += v;
            self.sum_sq += v * v;
        }
    }

    fn mean_ci(&self) -> Option<MeanCi> {
        if self.n == 0 {
            return None;
        }
        let n = self.n as f64;
        let mean = self.sum / n;
        let var = if self.n > 1 {
            ((self.sum_sq - n * mean * mean) / (n - 1.0)).max(0.0)
        } else {
            0.0
        };
        let std = var.sqrt();
        let ci95 = if self.n > 1 {
            student_t_975(self.n as usize - 1) * std / n.sqrt()
        } else {
            f64::NAN
        };
        Some(MeanCi {
            mean,
            std,
            ci95: if ci95.is_finite() { ci95 } else { 0.0 },
            n: self.n,
        })
    }
}

/// A point being averaged.
#[derive(Debug, Clone)]
struct Running {
    trigger: PointTrigger,
    label: Option<String>,
    first_cycle: u64,
    last_cycle: u64,
    t_start_ns: i64,
    t_end_ns: i64,
    cycles: u32,
    invalid: u32,
    speed: Acc,
    fmep: Acc,
    friction_torque: Acc,
    friction_power: Acc,
    imep_net: Acc,
    bmep: Acc,
    torque: Acc,
    pmax: Acc,
    intake: Acc,
    oil_pressure: Acc,
    cam_mean: Acc,
    cam_event: Acc,
    cam_fmep: Acc,
    temperatures: BTreeMap<String, Acc>,
    /// The systematic part of the FMEP uncertainty of the last cycle's statistics (bar).
    fmep_systematic_bar: Option<f64>,
}

impl Running {
    fn new(trigger: PointTrigger, label: Option<String>, r: &CycleResult) -> Running {
        Running {
            trigger,
            label,
            first_cycle: r.cycle,
            last_cycle: r.cycle,
            t_start_ns: r.t_end_ns,
            t_end_ns: r.t_end_ns,
            cycles: 0,
            invalid: 0,
            speed: Acc::default(),
            fmep: Acc::default(),
            friction_torque: Acc::default(),
            friction_power: Acc::default(),
            imep_net: Acc::default(),
            bmep: Acc::default(),
            torque: Acc::default(),
            pmax: Acc::default(),
            intake: Acc::default(),
            oil_pressure: Acc::default(),
            cam_mean: Acc::default(),
            cam_event: Acc::default(),
            cam_fmep: Acc::default(),
            temperatures: BTreeMap::new(),
            fmep_systematic_bar: None,
        }
    }

    fn add(&mut self, r: &CycleResult) {
        self.last_cycle = r.cycle;
        self.t_end_ns = r.t_end_ns;
        self.cycles += 1;
        if let Some(s) = &r.stats {
            // The expanded uncertainty minus its statistical part leaves the systematic one
            // (flange class, TDC), which does not shrink with more cycles.
            let sys2 = (s.fmep_uncertainty_bar.powi(2) - s.fmep_ci95_bar.powi(2)).max(0.0);
            self.fmep_systematic_bar = Some(sys2.sqrt());
        }
        if !r.valid {
            self.invalid += 1;
            return;
        }
        self.speed.add(r.speed_rpm);
        self.fmep.add(r.fmep_bar);
        self.friction_torque.add(r.friction_torque_nm);
        self.friction_power.add(r.friction_power_kw);
        self.imep_net.add(r.imep_net_bar);
        self.bmep.add(r.bmep_bar);
        self.torque.add(r.torque_nm);
        self.pmax.add(r.pmax_bar);
        self.intake.add(r.intake_pressure_bar);
        self.oil_pressure.add(r.oil_pressure_bar);
        self.cam_mean.add(r.cam_torque_mean_nm);
        self.cam_event.add(r.cam_torque_event_mean_nm);
        self.cam_fmep.add(r.cam_drive_fmep_bar);
        for (k, v) in &r.temperatures_c {
            self.temperatures
                .entry(k.clone())
                .or_default()
                .add(Some(*v));
        }
    }

    fn finish(self, point: u32, stage: Option<String>) -> OperatingPoint {
        let fmep = self.fmep.mean_ci();
        let fmep_uncertainty_bar = match (&fmep, self.fmep_systematic_bar) {
            (Some(f), Some(sys)) => Some((f.ci95.powi(2) + sys.powi(2)).sqrt()),
            (Some(f), None) => Some(f.ci95),
            _ => None,
        };
        OperatingPoint {
            point,
            trigger: self.trigger,
            label: self.label,
            stage,
            first_cycle: self.first_cycle,
            last_cycle: self.last_cycle,
            t_start_ns: self.t_start_ns,
            t_end_ns: self.t_end_ns,
            cycles: self.cycles,
            invalid_cycles: self.invalid,
            speed_rpm: self.speed.mean_ci(),
            fmep_bar: fmep,
            fmep_uncertainty_bar,
            friction_torque_nm: self.friction_torque.mean_ci(),
            friction_power_kw: self.friction_power.mean_ci(),
            imep_net_bar: self.imep_net.mean_ci(),
            bmep_bar: self.bmep.mean_ci(),
            torque_nm: self.torque.mean_ci(),
            pmax_bar: self.pmax.mean_ci(),
            intake_pressure_bar: self.intake.mean_ci(),
            oil_pressure_bar: self.oil_pressure.mean_ci(),
            cam_torque_mean_nm: self.cam_mean.mean_ci(),
            cam_torque_event_mean_nm: self.cam_event.mean_ci(),
            cam_drive_fmep_bar: self.cam_fmep.mean_ci(),
            temperatures_c: self
                .temperatures
                .iter()
                .filter_map(|(k, a)| a.mean_ci().map(|m| (k.clone(), m)))
                .collect(),
        }
    }
}

/// Finds the operating points in a run's results.
#[derive(Debug, Clone)]
pub struct PointDetector {
    spec: PointSpec,
    steady: SteadyDetector,
    running: Option<Running>,
    /// A mark waiting for the next cycle.
    pending_mark: Option<String>,
    /// Whether the point has been unsteady since the last steady point was taken.
    armed: bool,
    next_point: u32,
}

impl PointDetector {
    pub fn new(spec: PointSpec, bands: SteadyBands) -> PointDetector {
        PointDetector {
            spec,
            steady: SteadyDetector::new(bands),
            running: None,
            pending_mark: None,
            armed: true,
            next_point: 0,
        }
    }

    /// An operator's mark: the next cycles are averaged into a point named `text`.
    pub fn mark(&mut self, text: &str) {
        self.running = None;
        self.pending_mark = Some(text.to_string());
    }

    /// Takes a cycle; returns a point when this cycle completes one.
    pub fn push(&mut self, r: &CycleResult) -> Option<OperatingPoint> {
        self.steady.push(r);
        let steady = self.steady.is_steady();
        if !steady {
            self.armed = true;
            // A steady point that stops being steady while it is averaged is dropped; a
            // marked one goes on (the operator asked for it).
            if self
                .running
                .as_ref()
                .is_some_and(|p| p.trigger == PointTrigger::Steady)
            {
                self.running = None;
            }
        }
        if let Some(label) = self.pending_mark.take() {
            self.running = Some(Running::new(PointTrigger::Mark, Some(label), r));
        } else if self.running.is_none() && steady && self.armed && self.spec.on_steady {
            self.running = Some(Running::new(PointTrigger::Steady, None, r));
            self.armed = false;
        }
        let p = self.running.as_mut()?;
        p.add(r);
        if p.cycles < self.spec.cycles.max(1) {
            return None;
        }
        let done = self.running.take()?;
        let point = self.next_point;
        self.next_point += 1;
        Some(done.finish(point, self.spec.stage.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cycle(n: u64, speed: f64, fmep: f64) -> CycleResult {
        let mut r: CycleResult = serde_json::from_str(
            r#"{"cycle":0,"t_end_ns":0,"speed_rpm":null,"speed_min_rpm":null,"speed_max_rpm":null,
            "valid":true,"flags":[],"imep_net_bar":null,"imep_gross_bar":null,"pmep_bar":null,
            "bmep_bar":null,"fmep_bar":null,"torque_nm":null,"friction_torque_nm":null,
            "friction_power_kw":null,"pmax_bar":null,"tdc_sensitivity_bar_per_deg":null,
            "cylinders":[],"temperatures_c":{"oil_supply":90.0},"stats":null}"#,
        )
        .unwrap();
        r.cycle = n;
        r.t_end_ns = n as i64 * 60_000_000;
        r.speed_rpm = Some(speed);
        r.pmax_bar = Some(40.0);
        r.fmep_bar = Some(fmep);
        r
    }

    fn detector(cycles: u32) -> PointDetector {
        PointDetector::new(
            PointSpec {
                cycles,
                stage: Some("full".into()),
                ..PointSpec::default()
            },
            SteadyBands {
                cycles: 10,
                ..SteadyBands::default()
            },
        )
    }

    #[test]
    fn one_point_per_steady_hold_and_none_during_a_ramp() {
        let mut d = detector(20);
        let mut points = Vec::new();
        let mut n = 0;
        // Hold at 1000 rpm for 100 cycles, ramp to 2000 over 50, hold 100.
        for _ in 0..100 {
            points.extend(d.push(&cycle(
                n,
                1000.0 + (n % 2) as f64,
                1.0 + 0.01 * (n % 3) as f64,
            )));
            n += 1;
        }
        for i in 0..50 {
            points.extend(d.push(&cycle(n, 1000.0 + 20.0 * i as f64, 1.5)));
            n += 1;
        }
        for _ in 0..100 {
            points.extend(d.push(&cycle(n, 2000.0, 2.0)));
            n += 1;
        }
        assert_eq!(points.len(), 2, "{points:#?}");
        let p = &points[0];
        assert_eq!(
            (p.point, p.first_cycle, p.last_cycle, p.cycles),
            (0, 9, 28, 20)
        );
        assert_eq!(p.trigger, PointTrigger::Steady);
        assert_eq!(p.stage.as_deref(), Some("full"));
        let f = p.fmep_bar.unwrap();
        assert!((f.mean - 1.01).abs() < 0.002, "{f:?}");
        assert!(f.ci95 > 0.0 && f.ci95 < 0.01, "{f:?}");
        assert_eq!(f.n, 20);
        assert_eq!(points[1].speed_rpm.unwrap().mean, 2000.0);
        assert!(points[1].first_cycle >= 150 + 9);
        assert_eq!(p.temperatures_c["oil_supply"].mean, 90.0);
    }

    #[test]
    fn a_mark_makes_a_point_even_while_unsteady_and_invalid_cycles_are_counted() {
        let mut d = detector(5);
        let mut points = Vec::new();
        for n in 0..3 {
            points.extend(d.push(&cycle(n, 1000.0 + 50.0 * n as f64, 1.0)));
        }
        d.mark("point 7");
        for n in 3..8 {
            let mut r = cycle(n, 1000.0 + 50.0 * n as f64, 1.0 + n as f64);
            if n == 4 {
                r.valid = false;
            }
            points.extend(d.push(&r));
        }
        assert_eq!(points.len(), 1);
        let p = &points[0];
        assert_eq!(p.trigger, PointTrigger::Mark);
        assert_eq!(p.label.as_deref(), Some("point 7"));
        assert_eq!(
            (p.first_cycle, p.last_cycle, p.cycles, p.invalid_cycles),
            (3, 7, 5, 1)
        );
        // The invalid cycle 4 is left out of the mean: (4 + 6 + 7 + 8) / 4.
        assert_eq!(p.fmep_bar.unwrap().mean, 6.25);
        assert_eq!(p.fmep_bar.unwrap().n, 4);
    }
}
