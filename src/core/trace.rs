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
        range_of(self.theta0_true_deg, self.step_deg, self.len(), window_deg)
    }

    /// The table read as it is, at the offset it was built at.
    pub fn view(&self) -> Volumes<'_> {
        Volumes {
            theta0_true_deg: self.theta0_true_deg,
            step_deg: self.step_deg,
            table: self,
            shift: None,
        }
    }
}

/// The samples of a grid (first true angle, step, length) within `[lo, hi]` (deg).
fn range_of(theta0_true_deg: f64, step_deg: f64, len: usize, window_deg: [f64; 2]) -> Range<usize> {
    let lo = ((window_deg[0] - theta0_true_deg) / step_deg - 1e-9).ceil();
    let hi = ((window_deg[1] - theta0_true_deg) / step_deg + 1e-9).floor() + 1.0;
    let n = len as f64;
    let lo = lo.clamp(0.0, n) as usize;
    let hi = hi.clamp(0.0, n) as usize;
    lo..hi.max(lo)
}

/// The volumes of a window at its TDC offset, read through a table built at a nearby offset.
///
/// A rolling TDC estimate moves the offset a little every cycle. Instead of writing a new
/// table per cycle, a shifted view applies the Taylor step `d` deg from the table's offset
/// sample by sample where a volume is read, and the integrals take the step as a sum of
/// their own (see `thermo`), so no table is written on the hot path.
#[derive(Debug, Clone, Copy)]
pub struct Volumes<'a> {
    pub theta0_true_deg: f64,
    pub step_deg: f64,
    table: &'a VolumeTable,
    shift: Option<Shift<'a>>,
}

/// The Taylor step of a shifted view: `d_deg` from the table's offset, with d2V/dtheta2.
#[derive(Debug, Clone, Copy)]
pub struct Shift<'a> {
    pub d_deg: f64,
    pub d2v: &'a [f64],
}

impl<'a> Volumes<'a> {
    /// `table` read `d_deg` from its offset, `d2v` its second derivative at its samples.
    pub fn shifted(table: &'a VolumeTable, d_deg: f64, d2v: &'a [f64]) -> Self {
        debug_assert_eq!(d2v.len(), table.len());
        Volumes {
            theta0_true_deg: table.theta0_true_deg + d_deg,
            step_deg: table.step_deg,
            table,
            shift: Some(Shift { d_deg, d2v }),
        }
    }

    /// The table underneath and the step from it (None: read as it is).
    pub fn parts(&self) -> (&'a VolumeTable, Option<Shift<'a>>) {
        (self.table, self.shift)
    }

    pub fn len(&self) -> usize {
        self.table.len()
    }

    pub fn is_empty(&self) -> bool {
        self.table.is_empty()
    }

    /// True crank angle (deg) of sample `j`.
    pub fn angle_deg(&self, j: usize) -> f64 {
        self.theta0_true_deg + j as f64 * self.step_deg
    }

    /// The samples whose true angle lies within `[lo, hi]` (deg), clipped to the table.
    pub fn range(&self, window_deg: [f64; 2]) -> Range<usize> {
        range_of(self.theta0_true_deg, self.step_deg, self.len(), window_deg)
    }

    /// Volume (m^3) at sample `j`: to second order in the step.
    #[inline]
    pub fn v(&self, j: usize) -> f64 {
        let t = self.table;
        match self.shift {
            None => t.v_m3[j],
            Some(s) => step_v(s.d_deg, t.v_m3[j], t.dv_m3_per_deg[j], s.d2v[j]),
        }
    }

    /// dV/dtheta (m^3/deg) at sample `j`: to first order in the step.
    #[inline]
    pub fn dv(&self, j: usize) -> f64 {
        let t = self.table;
        match self.shift {
            None => t.dv_m3_per_deg[j],
            Some(s) => step_dv(s.d_deg, t.dv_m3_per_deg[j], s.d2v[j]),
        }
    }

    /// [`Volumes::v`] and [`Volumes::dv`] at the samples `r` into `v` and `dv`, in one pass
    /// over the table's slices.
    pub fn write(&self, r: Range<usize>, v: &mut Vec<f64>, dv: &mut Vec<f64>) {
        let t = self.table;
        let (v0, dv0) = (&t.v_m3[r.clone()], &t.dv_m3_per_deg[r.clone()]);
        v.clear();
        dv.clear();
        match self.shift {
            None => {
                v.extend_from_slice(v0);
                dv.extend_from_slice(dv0);
            }
            Some(s) => {
                let (d, d2) = (s.d_deg, &s.d2v[r]);
                v.extend(
                    v0.iter()
                        .zip(dv0)
                        .zip(d2)
                        .map(|((&a, &b), &c)| step_v(d, a, b, c)),
                );
                dv.extend(dv0.iter().zip(d2).map(|(&b, &c)| step_dv(d, b, c)));
            }
        }
    }

    /// ln V at sample `j`: to first order in the step, plenty for a straight-line fit of
    /// ln p over ln V.
    #[inline]
    pub fn ln_v(&self, j: usize) -> f64 {
        let t = self.table;
        match self.shift {
            None => t.ln_v[j],
            Some(s) => t.ln_v[j] + s.d_deg * t.dv_m3_per_deg[j] / t.v_m3[j],
        }
    }
}

/// The volume `d` deg on from `v0`, to second order.
#[inline(always)]
fn step_v(d: f64, v0: f64, dv0: f64, d2v: f64) -> f64 {
    v0 + d * (dv0 + 0.5 * d * d2v)
}

/// The volume's derivative `d` deg on from `dv0`, to first order.
#[inline(always)]
fn step_dv(d: f64, dv0: f64, d2v: f64) -> f64 {
    dv0 + d * d2v
}
