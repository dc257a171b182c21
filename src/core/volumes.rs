//! The volume table of a cylinder's window at its TDC offset: built once at a base offset,
//! moved to each cycle's offset by a Taylor step while the offset stays near the base.

use super::kinematics::Geometry;
use super::simd::avx2_dispatch;
use super::trace::VolumeTable;

/// Volumes of one cylinder's window at a base TDC offset, with the second derivative so that
/// a small change of the offset is applied by a Taylor step instead of a new table.
#[derive(Debug, Clone)]
pub(super) struct BaseVolumes {
    pub(super) offset_deg: f64,
    pub(super) table: VolumeTable,
    pub(super) d2v: Vec<f64>,
}

/// Offsets this far from the base are applied by the Taylor step (error below 1e-12 of Vd).
pub(super) const TAYLOR_LIMIT_DEG: f64 = 0.05;

impl BaseVolumes {
    pub(super) fn new(g: &Geometry, theta0_rec: f64, step: f64, len: usize, offset: f64) -> Self {
        let table = VolumeTable::new(g, theta0_rec + offset, step, len);
        let h = 1e-3;
        let d2v = (0..len)
            .map(|j| {
                let a = table.angle_deg(j);
                (g.dvolume_m3_per_deg(a + h) - g.dvolume_m3_per_deg(a - h)) / (2.0 * h)
            })
            .collect();
        BaseVolumes {
            offset_deg: offset,
            table,
            d2v,
        }
    }

    /// Writes the table at `offset` into `out`: volumes and their derivatives everywhere,
    /// `ln V` only at the samples of `ln_windows_deg` (true angles), the only ones read (the
    /// polytropic exponents), NaN elsewhere.
    pub(super) fn shifted(
        &self,
        offset: f64,
        out: &mut VolumeTable,
        ln_windows_deg: [[f64; 2]; 2],
    ) {
        let d = offset - self.offset_deg;
        // Only the exponents' windows of the last table moved into `out` hold ln V: put NaN
        // back there rather than over the whole table.
        let written = (out.ln_v.len() == out.len()).then(|| ln_windows_deg.map(|w| out.range(w)));
        out.theta0_true_deg = self.table.theta0_true_deg + d;
        out.step_deg = self.table.step_deg;
        let t = &self.table;
        let len = t.v_m3.len();
        out.v_m3.resize(len, 0.0);
        out.dv_m3_per_deg.resize(len, 0.0);
        taylor_shift(
            d,
            [&t.v_m3, &t.dv_m3_per_deg, &self.d2v],
            [&mut out.v_m3, &mut out.dv_m3_per_deg],
        );
        // First order is plenty for a straight-line fit of log p over log V.
        match written {
            Some(ranges) if out.ln_v.len() == len => {
                ranges.into_iter().for_each(|r| out.ln_v[r].fill(f64::NAN));
            }
            _ => {
                out.ln_v.clear();
                out.ln_v.resize(len, f64::NAN);
            }
        }
        for window in ln_windows_deg {
            for j in out.range(window) {
                out.ln_v[j] = t.ln_v[j] + d * t.dv_m3_per_deg[j] / t.v_m3[j];
            }
        }
    }
}

avx2_dispatch! {
    /// The volumes and their derivatives `d` deg on from `[v, dv, d2v]`, to second and first
    /// order.
    fn taylor_shift = taylor_shift_lanes(d: f64, from: [&[f64]; 3], to: [&mut [f64]; 2]) -> ()
}

#[inline(always)]
fn taylor_shift_lanes(d: f64, [v0, dv0, d2]: [&[f64]; 3], [v, dv]: [&mut [f64]; 2]) {
    for ((((v, dv), v0), dv0), d2) in v.iter_mut().zip(dv.iter_mut()).zip(v0).zip(dv0).zip(d2) {
        *v = v0 + d * (dv0 + 0.5 * d * d2);
        *dv = dv0 + d * d2;
    }
}
