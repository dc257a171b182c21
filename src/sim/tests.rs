//! The simulator's thermodynamic solver on its own grids; the rig as a whole is tested
//! through the public API in `tests/suite/sim_rig.rs`.

use super::*;

#[test]
fn fine_grid_imep_is_converged() {
    // The test engine of `tests/suite/sim_rig.rs` at the default conditions.
    let g = Geometry::new(86.0, 86.0, 145.0, 0.0, 16.5).unwrap();
    let cond = base_conditions(&SimParams::default().effective());
    for speed in [1000.0, 3000.0] {
        let cond = Conditions {
            speed_rpm: speed,
            ..cond
        };
        let coarse = Layout::new(&g, -360.0, 0.05, 14400);
        let fine = Layout::new(&g, -360.0, 0.025, 28800);
        let a = thermo::solve(&coarse, cond, None).unwrap();
        let b = thermo::solve(&fine, cond, None).unwrap();
        eprintln!(
            "{speed}: dnet {:e} dgross {:e} dpmax_deg {:e}",
            a.imep_net_bar - b.imep_net_bar,
            a.imep_gross_bar - b.imep_gross_bar,
            a.pmax_deg - b.pmax_deg
        );
        assert!((a.imep_net_bar - b.imep_net_bar).abs() < 1e-6);
        assert!((a.imep_gross_bar - b.imep_gross_bar).abs() < 1e-6);
        assert!((a.pmax_deg - b.pmax_deg).abs() < 1e-4);
        // Trapezoid on the grid agrees with the RK4 work integral.
        let trap: f64 = (0..a.p.len() - 1)
            .map(|j| 0.5 * (a.dw[j] + a.dw[j + 1]) * 0.05)
            .sum::<f64>()
            / g.displacement_m3()
            * 1e-5;
        assert!(
            (trap - a.imep_net_bar).abs() < 1e-6,
            "{trap} {}",
            a.imep_net_bar
        );
    }
}
