//! The simulator's fired cylinders (`engine.fired = true`, `[sim.fired]`): a Wiebe fuel burn
//! per cylinder cycle, with cycle-to-cycle variation and misfires, added to the motored cycle.
//!
//! The burn's pressure rise is the closed-system first law with a constant ratio of specific
//! heats `gamma`, on top of the motored pressure, whose heat loss, blow-by and gas exchange
//! it leaves as they are:
//!
//! `dD/dtheta = -gamma D V'/V + (gamma - 1) Q x'(theta) / V`, so
//! `D(theta) = (gamma - 1) V(theta)^-gamma integral V^(gamma - 1) Q x' dphi`,
//!
//! with the Wiebe mass fraction burnt `x = 1 - exp(-a ((theta - theta_s) / duration)^(m + 1))`,
//! `a = ln 1000` (99.9 % burnt at the end). After exhaust valve opening the rise blows down to
//! zero over 60 deg (a cos^2 taper). The truth of each cycle is the fuel burn itself: its
//! MFB50 and heat; what a heat-release analysis of the pressure finds differs from it by that
//! analysis's method (its gamma, the heat loss it does not see).

use serde::{Deserialize, Serialize};

use crate::core::kinematics::Geometry;

use super::rng::Rng;

/// `ln 1000`: the Wiebe efficiency parameter for 99.9 % burnt at the end of the duration.
const WIEBE_A: f64 = 6.907_755_278_982_137;
/// Exhaust valve opening (deg, own true angle) and the blow-down of the rise after it (deg).
const EVO_DEG: f64 = 130.0;
const BLOWDOWN_DEG: f64 = 60.0;
/// The grid of the pressure rise (deg).
const RISE_STEP_DEG: f64 = 0.1;

/// The `[sim.fired]` table: the fuel burn of a fired engine.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct FiredParams {
    /// Heat released by the fuel per cylinder cycle (J).
    pub heat_j: f64,
    /// Mean crank angle of 50 % mass fraction burnt (deg after firing TDC).
    pub mfb50_deg: f64,
    /// Wiebe burn duration, 0 to 99.9 % (deg).
    pub duration_deg: f64,
    /// Wiebe form factor m.
    pub wiebe_m: f64,
    /// Ratio of specific heats of the burning charge.
    pub gamma: f64,
    /// Cycle-to-cycle standard deviation of MFB50 (deg) and of the heat (% of `heat_j`).
    pub mfb50_std_deg: f64,
    pub heat_cov_pct: f64,
    /// Probability that a cylinder cycle misfires (no burn).
    pub misfire_rate: f64,
    /// Cylinder cycles that misfire, as `[cycle, cylinder]`.
    pub misfires: Vec<[u64; 2]>,
}

impl Default for FiredParams {
    fn default() -> Self {
        FiredParams {
            heat_j: 1000.0,
            mfb50_deg: 10.0,
            duration_deg: 50.0,
            wiebe_m: 1.5,
            gamma: 1.32,
            mfb50_std_deg: 1.0,
            heat_cov_pct: 2.0,
            misfire_rate: 0.0,
            misfires: Vec::new(),
        }
    }
}

impl FiredParams {
    /// The table with every random element off (`sim.noise = false`): no cycle-to-cycle
    /// variation and no random misfires; the listed misfires stay.
    pub fn noise_free(&self) -> Self {
        FiredParams {
            mfb50_std_deg: 0.0,
            heat_cov_pct: 0.0,
            misfire_rate: 0.0,
            ..self.clone()
        }
    }

    /// One cylinder cycle's burn: drawn from `rng` (always the same three draws, so that a
    /// listed misfire leaves the other cycles' burns unchanged).
    pub fn draw(&self, rng: &mut Rng, cycle: u64, cylinder: u32) -> Burn {
        let (a, b, c) = (rng.normal(), rng.normal(), rng.uniform());
        let misfire = c < self.misfire_rate
            || self
                .misfires
                .iter()
                .any(|&[n, k]| n == cycle && k == u64::from(cylinder));
        Burn {
            mfb50_deg: self.mfb50_deg + self.mfb50_std_deg * a,
            heat_j: if misfire {
                0.0
            } else {
                (self.heat_j * (1.0 + 0.01 * self.heat_cov_pct * b)).max(0.0)
            },
            misfire,
        }
    }

    /// The crank angle (deg) at which the Wiebe burn of `burn` reaches mass fraction `x`.
    pub fn angle_at_fraction(&self, burn: &Burn, x: f64) -> f64 {
        self.start_deg(burn) + self.duration_deg * self.fraction_shape(x)
    }

    /// `((theta - theta_s) / duration)` at mass fraction `x`.
    fn fraction_shape(&self, x: f64) -> f64 {
        (-(1.0 - x).ln() / WIEBE_A).powf(1.0 / (self.wiebe_m + 1.0))
    }

    /// The start of the burn (deg).
    fn start_deg(&self, burn: &Burn) -> f64 {
        burn.mfb50_deg - self.duration_deg * self.fraction_shape(0.5)
    }
}

/// One cylinder cycle's fuel burn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Burn {
    /// MFB50 of the Wiebe law (deg after firing TDC); meaningless for a misfire.
    pub mfb50_deg: f64,
    /// Heat released by the fuel (J); 0 for a misfire.
    pub heat_j: f64,
    pub misfire: bool,
}

/// The pressure rise of one burn over the motored pressure, on a grid of own true angles.
#[derive(Debug, Clone, PartialEq)]
pub struct PressureRise {
    theta0_deg: f64,
    rise_pa: Vec<f64>,
    /// The rise's work, integral of D dV (J): over the whole cycle and over [-180, 180] deg.
    pub work_j: f64,
    pub gross_work_j: f64,
}

impl PressureRise {
    /// The rise of `burn` in a cylinder of `geometry`; None for a misfire.
    pub fn new(params: &FiredParams, burn: &Burn, geometry: &Geometry) -> Option<PressureRise> {
        if burn.misfire || burn.heat_j <= 0.0 {
            return None;
        }
        let theta_s = params.start_deg(burn);
        let theta0 = theta_s.floor();
        let end = EVO_DEG + BLOWDOWN_DEG;
        let n = ((end - theta0) / RISE_STEP_DEG).ceil() as usize + 1;
        let g = params.gamma;
        let angle = |j: usize| theta0 + j as f64 * RISE_STEP_DEG;
        // dx/dtheta of the Wiebe law.
        let rate = |theta: f64| {
            let y = (theta - theta_s) / params.duration_deg;
            if y <= 0.0 {
                return 0.0;
            }
            let m1 = params.wiebe_m + 1.0;
            WIEBE_A * m1 / params.duration_deg * y.powf(m1 - 1.0) * (-WIEBE_A * y.powf(m1)).exp()
        };
        // The volume at each step, once for the integral, the rise and the work.
        let v: Vec<f64> = (0..n).map(|j| geometry.volume_m3(angle(j))).collect();
        let integrand = |j: usize| v[j].powf(g - 1.0) * burn.heat_j * rate(angle(j));
        let mut rise_pa = Vec::with_capacity(n);
        let mut integral = 0.0;
        let mut previous = integrand(0);
        for (j, vj) in v.iter().enumerate() {
            let theta = angle(j);
            if j > 0 {
                let f = integrand(j);
                integral += 0.5 * (previous + f) * RISE_STEP_DEG;
                previous = f;
            }
            let mut d = (g - 1.0) * integral / vj.powf(g);
            if theta > EVO_DEG {
                let s = ((theta - EVO_DEG) / BLOWDOWN_DEG).min(1.0);
                d *= (0.5 * std::f64::consts::PI * s).cos().powi(2);
            }
            rise_pa.push(d);
        }
        let (mut work_j, mut gross_work_j) = (0.0, 0.0);
        for j in 1..n {
            let w = 0.5 * (rise_pa[j - 1] + rise_pa[j]) * (v[j] - v[j - 1]);
            work_j += w;
            if angle(j) <= 180.0 + 1e-9 {
                gross_work_j += w;
            }
        }
        Some(PressureRise {
            theta0_deg: theta0,
            rise_pa,
            work_j,
            gross_work_j,
        })
    }

    /// The rise (Pa) at own true angle `theta_deg` (any angle; taken into [-360, 360)),
    /// linear between the grid points.
    pub fn at(&self, theta_deg: f64) -> f64 {
        let theta = (theta_deg + 360.0).rem_euclid(720.0) - 360.0;
        let x = (theta - self.theta0_deg) / RISE_STEP_DEG;
        if x < 0.0 {
            return 0.0;
        }
        let j = x.floor() as usize;
        match (self.rise_pa.get(j), self.rise_pa.get(j + 1)) {
            (Some(&a), Some(&b)) => a + (b - a) * (x - j as f64),
            (Some(&a), None) => a,
            _ => 0.0,
        }
    }

    /// The highest motored-plus-rise pressure (Pa) and its own true angle (deg), given the
    /// motored pressure at any angle, on the rise's grid refined by a parabola.
    pub fn peak(&self, motored_pa: impl Fn(f64) -> f64) -> (f64, f64) {
        let angle = |j: usize| self.theta0_deg + j as f64 * RISE_STEP_DEG;
        let p = |j: usize| motored_pa(angle(j)) + self.rise_pa[j];
        let (mut jm, mut pm) = (0, f64::MIN);
        for j in 0..self.rise_pa.len() {
            let v = p(j);
            if v > pm {
                (jm, pm) = (j, v);
            }
        }
        if jm == 0 || jm + 1 >= self.rise_pa.len() {
            return (pm, angle(jm));
        }
        let (a, b, c) = (p(jm - 1), pm, p(jm + 1));
        let denom = a - 2.0 * b + c;
        if denom >= 0.0 {
            return (pm, angle(jm));
        }
        let d = 0.5 * (a - c) / denom;
        (b - 0.25 * (a - c) * d, angle(jm) + d * RISE_STEP_DEG)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry() -> Geometry {
        Geometry::new(85.0, 88.0, 138.5, 0.0, 17.0).expect("geometry")
    }

    #[test]
    fn the_wiebe_angles_invert_the_law() {
        let p = FiredParams::default();
        let burn = Burn {
            mfb50_deg: 8.0,
            heat_j: 900.0,
            misfire: false,
        };
        assert!((p.angle_at_fraction(&burn, 0.5) - 8.0).abs() < 1e-12);
        let x = |theta: f64| {
            let y = (theta - p.start_deg(&burn)) / p.duration_deg;
            1.0 - (-WIEBE_A * y.powf(p.wiebe_m + 1.0)).exp()
        };
        for f in [0.05, 0.1, 0.5, 0.9] {
            assert!((x(p.angle_at_fraction(&burn, f)) - f).abs() < 1e-12);
        }
    }

    /// Constant-volume heat addition in the limit: the rise far after the burn, brought back
    /// to the volume at which the heat was added, is (gamma - 1) Q / V.
    #[test]
    fn a_short_burn_at_tdc_raises_the_pressure_by_the_constant_volume_amount() {
        let g = geometry();
        let p = FiredParams {
            duration_deg: 2.0,
            ..FiredParams::default()
        };
        let burn = Burn {
            mfb50_deg: 0.0,
            heat_j: 500.0,
            misfire: false,
        };
        let rise = PressureRise::new(&p, &burn, &g).expect("a burn");
        let (v0, v30) = (g.volume_m3(0.0), g.volume_m3(30.0));
        let expected = (p.gamma - 1.0) * 500.0 / v0 * (v0 / v30).powf(p.gamma);
        assert!(
            (rise.at(30.0) / expected - 1.0).abs() < 2e-3,
            "{} against {expected}",
            rise.at(30.0)
        );
        assert_eq!(rise.at(-100.0), 0.0);
        assert_eq!(rise.at(EVO_DEG + BLOWDOWN_DEG + 1.0), 0.0);
        // After bottom dead centre the piston rises: the rise's work there is negative.
        assert!(rise.work_j > 0.0 && rise.gross_work_j >= rise.work_j);
    }

    #[test]
    fn a_misfire_has_no_rise_and_the_listed_ones_misfire() {
        let p = FiredParams {
            misfires: vec![[3, 2]],
            ..FiredParams::default()
        };
        let mut rng = Rng::new(1, 8);
        let b = p.draw(&mut rng, 3, 2);
        assert!(b.misfire && b.heat_j == 0.0);
        assert!(PressureRise::new(&p, &b, &geometry()).is_none());
        assert!(!p.draw(&mut rng, 3, 1).misfire);
    }
}
