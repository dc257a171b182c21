//! The camshaft drive torque: the valve-train friction measured where a pulley or in-line
//! camshaft torque channel exists (`kind = "cam_torque"`, N m at the sensor, sampled per
//! encoder edge like the cylinder pressures).
//!
//! Per cycle, over cylinder 1's window:
//!
//! ```text
//!  T_cam,cycle = mean of T_cam over the 720 deg          (the valve springs' torque, stored and
//!  T_cam,event = mean of T_cam over the cam event          returned, cancels over a cycle)
//!  FMEP_cam    = T_cam,cycle * i * 4 pi / V_d             (i = camshaft speed / crank speed)
//! ```
//!
//! `FMEP_cam` is the drive's friction referred to the crankshaft (power balance:
//! T_crank = i T_cam), comparable with the valve train of the strip-down breakdown. The event is
//! `[camshaft] event_start_deg` (true crank angle in cylinder 1's frame, 0 = firing TDC) for
//! `event_length_deg`, wrapping at 720 deg; the default, 130 to 580 deg, spans cylinder 1's
//! exhaust opening to its intake closing.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

/// `[camshaft]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CamshaftSpec {
    /// Start of the cam event (deg, true crank angle, cylinder 1's frame).
    #[serde(default = "default_event_start")]
    pub event_start_deg: f64,
    /// Length of the cam event (crank deg, more than 0, at most 720).
    #[serde(default = "default_event_length")]
    pub event_length_deg: f64,
    /// Camshaft speed over crankshaft speed (0.5 on a four-stroke engine).
    #[serde(default = "default_speed_ratio")]
    pub speed_ratio: f64,
}

fn default_event_start() -> f64 {
    130.0
}
fn default_event_length() -> f64 {
    450.0
}
fn default_speed_ratio() -> f64 {
    0.5
}

impl Default for CamshaftSpec {
    fn default() -> Self {
        CamshaftSpec {
            event_start_deg: default_event_start(),
            event_length_deg: default_event_length(),
            speed_ratio: default_speed_ratio(),
        }
    }
}

impl CamshaftSpec {
    /// Whether the true crank angle `theta_deg` (cylinder 1's frame) lies in the cam event.
    pub fn in_event(&self, theta_deg: f64) -> bool {
        (theta_deg - self.event_start_deg).rem_euclid(720.0) < self.event_length_deg
    }

    /// Every problem with the table, as (key under `camshaft.`, message).
    pub fn validate(&self) -> Vec<(&'static str, String)> {
        let mut p = Vec::new();
        if !self.event_start_deg.is_finite() {
            p.push((
                "event_start_deg",
                format!("= {}: must be finite", self.event_start_deg),
            ));
        }
        if !(self.event_length_deg > 0.0 && self.event_length_deg <= 720.0) {
            p.push((
                "event_length_deg",
                format!(
                    "= {}: must lie in (0, 720] crank deg",
                    self.event_length_deg
                ),
            ));
        }
        if !(self.speed_ratio.is_finite() && self.speed_ratio > 0.0) {
            p.push((
                "speed_ratio",
                format!("= {}: must be more than 0", self.speed_ratio),
            ));
        }
        p
    }
}

/// The camshaft torque of one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CamTorque {
    /// Mean over the cycle (N m at the sensor).
    pub mean_nm: f64,
    /// Mean over the cam event (N m at the sensor).
    pub event_mean_nm: f64,
    /// The cycle mean referred to the crankshaft as a mean effective pressure (bar).
    pub drive_fmep_bar: f64,
}

/// The means of one cycle window: `values[j]` at true crank angle `theta0_deg + j * step_deg`
/// (cylinder 1's frame), the window being 720 deg (`values.len() * step_deg`). `None` when a
/// value is not finite or the event holds no sample.
pub fn cycle_means(
    values: &[f64],
    theta0_deg: f64,
    step_deg: f64,
    spec: &CamshaftSpec,
    displacement_total_m3: f64,
) -> Option<CamTorque> {
    if values.is_empty() {
        return None;
    }
    // One pass for both sums. The angles only grow along the window, so the whole number of
    // cycles taken off each is carried from sample to sample instead of divided out: the
    // remainder is the one `in_event` takes (a zero's sign aside, which no comparison sees).
    // `Iterator::sum` starts from -0.0, so `all` does too.
    let (mut all, mut sum, mut n) = (-0.0, 0.0, 0usize);
    let x0 = theta0_deg - spec.event_start_deg;
    let mut k = (x0 / 720.0).floor();
    if x0 - 720.0 * k < 0.0 {
        k -= 1.0;
    }
    for (j, v) in values.iter().enumerate() {
        all += v;
        let x = (theta0_deg + j as f64 * step_deg) - spec.event_start_deg;
        let mut r = x - 720.0 * k;
        while r >= 720.0 {
            let r1 = x - 720.0 * (k + 1.0);
            if r1 < 0.0 {
                break;
            }
            k += 1.0;
            r = r1;
        }
        if r < spec.event_length_deg {
            sum += v;
            n += 1;
        }
    }
    // A value that is not finite leaves the sum of all not finite: only then is the window
    // scanned for one (a sum that overflowed is no reason to refuse).
    if !all.is_finite() && values.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mean_nm = all / values.len() as f64;
    (n > 0).then(|| CamTorque {
        mean_nm,
        event_mean_nm: sum / n as f64,
        drive_fmep_bar: drive_fmep_bar(mean_nm, spec.speed_ratio, displacement_total_m3),
    })
}

/// The mean effective pressure (bar) of a camshaft torque `torque_nm` referred to the
/// crankshaft: the work of one four-stroke cycle, i T 4 pi, over the displacement.
pub fn drive_fmep_bar(torque_nm: f64, speed_ratio: f64, displacement_total_m3: f64) -> f64 {
    torque_nm * speed_ratio * 4.0 * PI / displacement_total_m3 * 1e-5
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_one_pass_means_are_those_of_the_event_test_per_sample() {
        let reference = |values: &[f64], theta0: f64, step: f64, spec: &CamshaftSpec| {
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            let (mut sum, mut n) = (0.0, 0usize);
            for (j, v) in values.iter().enumerate() {
                if spec.in_event(theta0 + j as f64 * step) {
                    sum += v;
                    n += 1;
                }
            }
            (n > 0).then(|| (mean, sum / n as f64))
        };
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut unit = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for case in 0..3000 {
            let step = [0.5, 0.1, 1.0, 0.25, 0.2][case % 5];
            let n = (720.0 / step) as usize;
            let theta0 = (unit() - 0.5) * 2000.0;
            let spec = CamshaftSpec {
                event_start_deg: (unit() - 0.5) * 3000.0,
                event_length_deg: [720.0, 450.0, 0.5, 1e-9, 719.9][case % 5],
                speed_ratio: 0.5,
            };
            let values: Vec<f64> = (0..n).map(|_| unit() * 30.0 - 5.0).collect();
            let got = cycle_means(&values, theta0, step, &spec, 1e-3);
            let want = reference(&values, theta0, step, &spec);
            assert_eq!(
                got.map(|c| (c.mean_nm.to_bits(), c.event_mean_nm.to_bits())),
                want.map(|(a, b)| (a.to_bits(), b.to_bits())),
                "case {case}: theta0 {theta0}, start {}",
                spec.event_start_deg
            );
        }
    }

    #[test]
    fn a_spring_lobe_cancels_over_the_cycle_and_not_over_half_of_it() {
        let spec = CamshaftSpec {
            event_start_deg: -360.0,
            event_length_deg: 180.0,
            speed_ratio: 0.5,
        };
        let step = 0.5;
        let friction = 10.0;
        // One lobe: +20 N m while the valve opens (-360..-240), -20 N m while it closes.
        let values: Vec<f64> = (0..1440)
            .map(|j| {
                let theta = -360.0 + j as f64 * step;
                let lobe = if (-360.0..-240.0).contains(&theta) {
                    20.0
                } else if (-240.0..-120.0).contains(&theta) {
                    -20.0
                } else {
                    0.0
                };
                friction + lobe
            })
            .collect();
        let vd = 2.0e-3;
        let c = cycle_means(&values, -360.0, step, &spec, vd).unwrap();
        assert!((c.mean_nm - friction).abs() < 1e-12);
        // The event -360..-180: 120 deg at +20, 60 deg at -20.
        assert!((c.event_mean_nm - (friction + 20.0 * (120.0 - 60.0) / 180.0)).abs() < 1e-9);
        // 10 N m at the camshaft is 5 N m at the crank: 5 * 4 pi / 2 l = 0.314 bar.
        assert!((c.drive_fmep_bar - 5.0 * 4.0 * PI / vd * 1e-5).abs() < 1e-12);
    }

    #[test]
    fn the_event_wraps_at_720_degrees_and_bad_values_give_nothing() {
        let spec = CamshaftSpec::default();
        assert!(spec.in_event(130.0) && spec.in_event(359.0) && spec.in_event(-360.0));
        assert!(spec.in_event(-141.0) && !spec.in_event(-140.0) && !spec.in_event(0.0));
        assert!(cycle_means(&[1.0, f64::NAN], 0.0, 360.0, &spec, 1e-3).is_none());
        let bad = CamshaftSpec {
            event_start_deg: f64::NAN,
            event_length_deg: 0.0,
            speed_ratio: -1.0,
        };
        assert_eq!(bad.validate().len(), 3);
    }
}
