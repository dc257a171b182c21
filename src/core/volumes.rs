//! The volume table of a cylinder's window at its TDC offset: built once at a base offset,
//! read at each cycle's offset through a Taylor step while the offset stays near the base.

use super::kinematics::Geometry;
use super::trace::{VolumeTable, Volumes};

/// Volumes of one cylinder's window at a base TDC offset, with the second derivative so that
/// a small change of the offset is applied by a Taylor step instead of a new table.
#[derive(Debug, Clone)]
pub(super) struct BaseVolumes {
    pub(super) offset_deg: f64,
    pub(super) table: VolumeTable,
    pub(super) d2v: Vec<f64>,
}

/// Offsets this far from the base are applied by the Taylor step (errors below 1e-10 of Vd in
/// the volume and 1e-6 in its derivative: IMEP within 1e-8 bar).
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

    /// The volumes at `offset`: the table itself at its own offset, else a view that applies
    /// the Taylor step where it is read.
    pub(super) fn at(&self, offset: f64) -> Volumes<'_> {
        if offset == self.offset_deg {
            self.table.view()
        } else {
            Volumes::shifted(&self.table, offset - self.offset_deg, &self.d2v)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::thermo::{self, ExponentWindows};

    fn geometry() -> Geometry {
        Geometry::new(86.0, 86.0, 145.0, 0.0, 16.5).unwrap()
    }

    #[test]
    fn a_shifted_view_reads_the_volumes_of_its_offset() {
        // The view at the base's offset plus up to the Taylor limit against a table built at
        // that offset: volumes (second order) within 1e-10 of the displacement, their
        // derivatives (first order) within 1e-6 of the largest, ln V (first order) within
        // 1e-5 (3e-6 at TDC, where it bends most; the exponents read it 40 deg and more away).
        let g = geometry();
        let vd = g.displacement_m3();
        let base = BaseVolumes::new(&g, -360.0, 0.5, 1441, 0.31);
        for d in [-TAYLOR_LIMIT_DEG, -0.013, 0.002, TAYLOR_LIMIT_DEG] {
            let view = base.at(0.31 + d);
            let exact = VolumeTable::new(&g, -360.0 + 0.31 + d, 0.5, 1441);
            assert!((view.theta0_true_deg - exact.theta0_true_deg).abs() < 1e-12);
            let dv_scale = exact
                .dv_m3_per_deg
                .iter()
                .fold(0.0f64, |m, x| m.max(x.abs()));
            for j in 0..exact.len() {
                assert!(
                    (view.v(j) - exact.v_m3[j]).abs() < 1e-10 * vd,
                    "d {d}, j {j}"
                );
                assert!((view.dv(j) - exact.dv_m3_per_deg[j]).abs() < 1e-6 * dv_scale);
                assert!((view.ln_v(j) - exact.ln_v[j]).abs() < 1e-5, "d {d}, j {j}");
            }
        }
        // At its own offset the view is the table itself.
        let own = base.at(0.31);
        assert!(own.parts().1.is_none());
        assert_eq!(own.v(700).to_bits(), base.table.v_m3[700].to_bits());
    }

    #[test]
    fn the_integrals_of_a_shifted_view_are_those_of_a_new_table() {
        // The work sums with the Taylor step taken out of them against the same sums on a
        // table built at the offset: IMEP and PMEP within 1e-8 bar; the sensitivity and the
        // exponents, which read the first-order derivatives and ln V, within 1e-6.
        let g = geometry();
        let windows = ExponentWindows {
            compression_deg: [-100.0, -40.0],
            expansion_deg: [40.0, 100.0],
        };
        let base = BaseVolumes::new(&g, -360.0, 0.5, 1441, 0.2);
        let d = 0.037;
        let exact = VolumeTable::new(&g, -360.0 + 0.2 + d, 0.5, 1441);
        // A motored-like cycle: a polytropic compression and expansion around TDC.
        let p: Vec<f64> = exact
            .v_m3
            .iter()
            .map(|v| 1.0 * (5.5e-4 / v).powf(1.33))
            .collect();
        let a = thermo::indicated(&p, &base.at(0.2 + d), &g, &windows);
        let b = thermo::indicated(&p, &exact.view(), &g, &windows);
        for (x, y, tol) in [
            (a.imep_net_bar, b.imep_net_bar, 1e-8),
            (a.imep_gross_bar, b.imep_gross_bar, 1e-8),
            (a.pmep_bar, b.pmep_bar, 1e-8),
            (a.sensitivity_bar_per_deg, b.sensitivity_bar_per_deg, 1e-6),
            (a.n_comp.unwrap(), b.n_comp.unwrap(), 1e-6),
            (a.n_exp.unwrap(), b.n_exp.unwrap(), 1e-6),
            (a.pmax_deg, b.pmax_deg, 1e-9),
        ] {
            assert!((x - y).abs() < tol, "{a:?}\n{b:?}");
        }
    }
}
