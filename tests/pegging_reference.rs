//! Pegging on the independent motored reference (see `reference/motored.rs`), each cycle
//! recorded with its own known sensor offset: the bias each method leaves, per case.

#[path = "reference/mod.rs"]
mod reference;

use frictiond::config::Pegging;
use frictiond::core::pegging::{self, LEAST_SQUARES_BIAS_BOUND_BAR, POLYTROPIC_BIAS_BOUND_BAR};
use frictiond::core::trace::{CycleTrace, VolumeTable};
use reference::cases::{self, mean_std};

#[test]
fn pegging_bias_on_the_independent_reference() {
    let ls = Pegging::LeastSquares {
        window_deg: [-130.0, -80.0],
    };
    let poly = Pegging::Polytropic {
        angles_deg: [-100.0, -60.0],
        n: 1.35,
    };
    let mut ls_means = Vec::new();
    let mut worst = (0.0f64, 0.0f64);
    for (i, case) in cases::grid().iter().enumerate() {
        let g = case.geometry();
        let recs = cases::record(case, 200 + i as u64);
        let n = recs[0].pressure_bar.len();
        // The true TDC: this checks pegging alone.
        let vol = VolumeTable::new(&g, -360.0 + case.tdc_offset_deg, case.step_deg, n);
        let errors = |method: &Pegging| -> Vec<f64> {
            recs.iter()
                .map(|r| {
                    let t = CycleTrace {
                        theta0_deg: -360.0,
                        step_deg: case.step_deg,
                        pressure_bar: &r.pressure_bar,
                    };
                    let c = pegging::peg_offset_bar(method, &t, &vol, None).expect("pegged");
                    c - r.sensor_offset_bar
                })
                .collect()
        };
        let (m_ls, s_ls) = mean_std(&errors(&ls));
        let (m_p, s_p) = mean_std(&errors(&poly));
        eprintln!(
            "{i:2} {}: least squares {:+6.1} mbar (std {:4.1}), polytropic n = 1.35 {:+6.1} mbar (std {:4.1})",
            case.label(),
            m_ls * 1e3,
            s_ls * 1e3,
            m_p * 1e3,
            s_p * 1e3
        );
        ls_means.push(m_ls);
        worst = (worst.0.max(m_ls.abs()), worst.1.max(m_p.abs()));
    }
    let mean = ls_means.iter().sum::<f64>() / ls_means.len() as f64;
    eprintln!(
        "least squares: mean bias {:+.1} mbar over the cases, worst {:.1} mbar; polytropic worst {:.1} mbar",
        mean * 1e3,
        worst.0 * 1e3,
        worst.1 * 1e3
    );
    // The documented bounds hold, and are not loose by more than a factor of two.
    assert!(worst.0 <= LEAST_SQUARES_BIAS_BOUND_BAR, "{}", worst.0);
    assert!(worst.0 > 0.5 * LEAST_SQUARES_BIAS_BOUND_BAR, "{}", worst.0);
    assert!(worst.1 <= POLYTROPIC_BIAS_BOUND_BAR, "{}", worst.1);
    assert!(worst.1 > 0.5 * POLYTROPIC_BIAS_BOUND_BAR, "{}", worst.1);
}
