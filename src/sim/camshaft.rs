//! The simulated camshaft drive torque of a `cam_torque` channel (N m at the camshaft).
//!
//! Each cylinder has an exhaust lobe from 130 deg (exhaust opening) and an intake lobe from
//! 350 deg (intake opening) after its firing TDC, each 240 crank deg long. Over a lobe the valve
//! spring resists while the valve opens and gives the energy back while it closes:
//! `A sin(2 pi x / 240 deg)` for x in [0, 240) deg into the lobe (`sim.cam_spring_torque_nm`
//! = A), which cancels over the lobe. The valve train's friction torque referred to the
//! camshaft, `T_vt,crank / i` (i = `camshaft.speed_ratio`), is added as a constant, so the
//! cycle mean of the channel is exactly that and the cam event's mean adds the springs' share
//! within the event.

use std::f64::consts::PI;

use crate::core::camshaft::CamshaftSpec;

/// Lobe starts after each cylinder's firing TDC (deg) and the lobe length (crank deg).
const LOBES_DEG: [f64; 2] = [130.0, 350.0];
const LOBE_LENGTH_DEG: f64 = 240.0;

#[derive(Debug, Clone)]
pub(crate) struct CamDrive {
    spec: CamshaftSpec,
    /// Cylinder k's firing TDC in cylinder 1's frame (deg).
    phases_deg: Vec<f64>,
    /// The springs' mean over the cam event per N m of amplitude.
    event_spring_per_nm: f64,
}

impl CamDrive {
    pub(crate) fn new(spec: CamshaftSpec, phases_deg: &[f64]) -> CamDrive {
        let mut d = CamDrive {
            spec,
            phases_deg: phases_deg.to_vec(),
            event_spring_per_nm: 0.0,
        };
        // The event mean of the springs, on a fine grid.
        let step = 0.01;
        let (mut sum, mut n) = (0.0, 0u32);
        for j in 0..(720.0 / step) as u32 {
            let theta = j as f64 * step;
            if d.spec.in_event(theta) {
                sum += d.springs(theta, 1.0);
                n += 1;
            }
        }
        d.event_spring_per_nm = if n > 0 { sum / n as f64 } else { 0.0 };
        d
    }

    /// The springs' torque at true crank angle `theta_deg` (cylinder 1's frame) for lobes of
    /// amplitude `a_nm`.
    fn springs(&self, theta_deg: f64, a_nm: f64) -> f64 {
        let mut t = 0.0;
        for phase in &self.phases_deg {
            for start in LOBES_DEG {
                let x = (theta_deg - phase - start).rem_euclid(720.0);
                if x < LOBE_LENGTH_DEG {
                    t += a_nm * (2.0 * PI * x / LOBE_LENGTH_DEG).sin();
                }
            }
        }
        t
    }

    /// The friction part at the camshaft (N m) of a crank-referred valve-train torque.
    pub(crate) fn friction_nm(&self, valvetrain_crank_nm: f64) -> f64 {
        valvetrain_crank_nm / self.spec.speed_ratio
    }

    /// The channel's true value at `theta_deg`.
    pub(crate) fn torque_nm(&self, theta_deg: f64, valvetrain_crank_nm: f64, a_nm: f64) -> f64 {
        self.friction_nm(valvetrain_crank_nm) + self.springs(theta_deg, a_nm)
    }

    /// The true mean over the cam event.
    pub(crate) fn event_mean_nm(&self, valvetrain_crank_nm: f64, a_nm: f64) -> f64 {
        self.friction_nm(valvetrain_crank_nm) + a_nm * self.event_spring_per_nm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_springs_cancel_over_the_cycle_and_the_event_mean_is_their_share() {
        let d = CamDrive {
            spec: CamshaftSpec::default(),
            phases_deg: vec![0.0, 180.0, 540.0, 360.0],
            event_spring_per_nm: 0.0,
        };
        let step = 0.5;
        let cycle: f64 = (0..1440)
            .map(|j| d.torque_nm(j as f64 * step, 5.0, 12.0))
            .sum::<f64>()
            / 1440.0;
        assert!((cycle - 10.0).abs() < 1e-9, "{cycle}");
        // The fine-grid event mean against a sum on the trace's grid.
        let mut d2 = d.clone();
        d2.event_spring_per_nm = {
            let (mut s, mut n) = (0.0, 0);
            for j in 0..1440 {
                let theta = -360.0 + j as f64 * step;
                if d.spec.in_event(theta) {
                    s += d.springs(theta, 1.0);
                    n += 1;
                }
            }
            s / n as f64
        };
        let fine = CamDrive::new(CamshaftSpec::default(), &d.phases_deg);
        assert!((fine.event_mean_nm(5.0, 12.0) - d2.event_mean_nm(5.0, 12.0)).abs() < 0.05);
    }
}
