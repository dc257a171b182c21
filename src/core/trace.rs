//! One cylinder's pressure over one cycle window, and the volumes at its samples.

use std::ops::Range;

use super::kinematics::Geometry;

/// One cylinder's pressure over one 720 deg cycle window, on the recorded angle grid.
///
/// `pressure_bar` holds N + 1 samples with N * `step_deg` = 720: sample j lies at recorded
/// angle `theta0_deg + j * step_deg` (cylinder frame) and the last sample, one cycle after the
/// first, closes the cycle.
#[derive(Debug, Clone, Copy)]
pub struct CycleTrace<'a> {
    pub theta0_deg: f64,
    pub step_deg: f64,
    pub pressure_bar: &'a [f64],
}

/// V and dV/dtheta at the samples of a cycle window, at *true* crank angles.
///
/// Sample j lies at true angle `theta0_true_deg + j * step_deg`, where
/// `theta0_true_deg = theta0_recorded + tdc_offset`. The table is built once per window layout
/// and TDC offset and reused from cycle to cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct VolumeTable {
    pub theta0_true_deg: f64,
    pub step_deg: f64,
    /// Volume (m^3) at each sample.
    pub v_m3: Vec<f64>,
    /// dV/dtheta (m^3/deg) at each sample.
    pub dv_m3_per_deg: Vec<f64>,
    /// ln V (V in m^3) at each sample, for the polytropic exponents.
    pub ln_v: Vec<f64>,
}

impl VolumeTable {
    /// Volumes at `len` samples starting at true angle `theta0_true_deg`.
    pub fn new(geometry: &Geometry, theta0_true_deg: f64, step_deg: f64, len: usize) -> Self {
        let angle = |j: usize| theta0_true_deg + j as f64 * step_deg;
        let v_m3: Vec<f64> = (0..len).map(|j| geometry.volume_m3(angle(j))).collect();
        VolumeTable {
            theta0_true_deg,
            step_deg,
            ln_v: v_m3.iter().map(|v| v.ln()).collect(),
            v_m3,
            dv_m3_per_deg: (0..len)
                .map(|j| geometry.dvolume_m3_per_deg(angle(j)))
                .collect(),
        }
    }

    pub fn len(&self) -> usize {
        self.v_m3.len()
    }

    pub fn is_empty(&self) -> bool {
        self.v_m3.is_empty()
    }

    /// True crank angle (deg) of sample `j`.
    pub fn angle_deg(&self, j: usize) -> f64 {
        self.theta0_true_deg + j as f64 * self.step_deg
    }

    /// The samples whose true angle lies within `[lo, hi]` (deg), clipped to the table.
    pub fn range(&self, window_deg: [f64; 2]) -> Range<usize> {
        let lo = ((window_deg[0] - self.theta0_true_deg) / self.step_deg - 1e-9).ceil();
        let hi = ((window_deg[1] - self.theta0_true_deg) / self.step_deg + 1e-9).floor() + 1.0;
        let n = self.len() as f64;
        let lo = lo.clamp(0.0, n) as usize;
        let hi = hi.clamp(0.0, n) as usize;
        lo..hi.max(lo)
    }
}
