//! Pegging on the independent motored reference (see `reference/motored.rs`), each cycle
//! recorded with its own known sensor offset: the bias each method leaves, per case, at the
//! reference's wall and charge temperatures and over a range of them.

use crate::reference;

use frictiond::core::pegging::{self, LEAST_SQUARES_U_BAR};
use frictiond::core::spec::Pegging;
use frictiond::core::trace::{CycleTrace, VolumeTable};
use reference::cases::{self, mean_std, Case};
use reference::motored::Engine;

/// The default least-squares window and polytropic angles of the config.
fn least_squares() -> Pegging {
    Pegging::LeastSquares {
        window_deg: [-130.0, -60.0],
    }
}

fn polytropic(n: Option<f64>) -> Pegging {
    Pegging::Polytropic {
        angles_deg: [-100.0, -60.0],
        n,
    }
}

/// Per method: the mean error of the pegging constant over the case's cycles (bar), its
/// per-cycle standard deviation and the mean stated standard uncertainty (`None` when the
/// method states none).
fn bias(
    case: &Case,
    engine: &Engine,
    seed: u64,
    methods: &[Pegging],
) -> Vec<(f64, f64, Option<f64>)> {
    let g = case.geometry();
    let recs = cases::record_engine(case, engine, seed);
    let n = recs[0].pressure_bar.len();
    // The true TDC: this checks pegging alone.
    let vol = VolumeTable::new(&g, -360.0 + case.tdc_offset_deg, case.step_deg, n);
    methods
        .iter()
        .map(|method| {
            let (errors, u): (Vec<f64>, Vec<Option<f64>>) = recs
                .iter()
                .map(|r| {
                    let t = CycleTrace {
                        theta0_deg: -360.0,
                        step_deg: case.step_deg,
                        pressure_bar: &r.pressure_bar,
                    };
                    let pg = pegging::peg(method, &t, &vol.view(), None).expect("pegged");
                    (pg.offset_bar - r.sensor_offset_bar, pg.u_bar)
                })
                .unzip();
            let (m, s) = mean_std(&errors);
            let u = u
                .iter()
                .copied()
                .sum::<Option<f64>>()
                .map(|sum| sum / u.len() as f64);
            (m, s, u)
        })
        .collect()
}

#[test]
fn pegging_bias_on_the_independent_reference() {
    let methods = [least_squares(), polytropic(None), polytropic(Some(1.35))];
    let mut ls = Vec::new();
    let mut worst = [0.0f64; 3];
    for (i, case) in cases::grid().iter().enumerate() {
        let b = bias(case, &case.engine(), 200 + i as u64, &methods);
        let [(m_ls, s_ls, u_ls), (m_p, s_p, u_p), (m_f, s_f, u_f)] = [b[0], b[1], b[2]];
        eprintln!(
            "{i:2} {}: least squares {:+6.1} mbar (std {:4.1}, stated u {:4.1}), \
             polytropic isentropic n {:+6.1} mbar (std {:4.1}), n = 1.35 {:+6.1} mbar (std {:4.1})",
            case.label(),
            m_ls * 1e3,
            s_ls * 1e3,
            u_ls.expect("least squares states u") * 1e3,
            m_p * 1e3,
            s_p * 1e3,
            m_f * 1e3,
            s_f * 1e3
        );
        // The stated uncertainty: systematic and, for least squares, the fit's standard error.
        // The error is not larger than the noise explains: the rest of the per-cycle scatter
        // is the bias changing with each cycle's valve-closing state.
        let u_ls = u_ls.unwrap();
        let se = (u_ls * u_ls - LEAST_SQUARES_U_BAR * LEAST_SQUARES_U_BAR).sqrt();
        assert!(se < 1.5 * s_ls, "{i}: se {se} std {s_ls}");
        assert!(u_p.is_some_and(|u| u > 0.0), "{u_p:?}");
        assert_eq!(u_f, None);
        ls.push(m_ls);
        for (w, m) in worst.iter_mut().zip([m_ls, m_p, m_f]) {
            *w = w.max(m.abs());
        }
    }
    let mean = ls.iter().sum::<f64>() / ls.len() as f64;
    eprintln!(
        "least squares: mean bias {:+.1} mbar over the cases, worst {:.1} mbar; polytropic \
         worst {:.1} mbar (isentropic n), {:.1} mbar (n = 1.35)",
        mean * 1e3,
        worst[0] * 1e3,
        worst[1] * 1e3,
        worst[2] * 1e3
    );
    // Least squares: within 5 mbar averaged over the grid; no case beyond 25 mbar. A window
    // ending at -80 deg fails both (+22 mbar averaged, +87 mbar at the worst).
    assert!(mean.abs() <= 0.005, "{mean}");
    assert!(worst[0] <= 0.025, "{}", worst[0]);
    // The isentropic exponent removes most of the fixed exponent's bias.
    assert!(worst[1] < 0.5 * worst[2], "{worst:?}");
}

#[test]
fn stated_pegging_uncertainty_covers_the_bias_over_wall_and_charge_temperatures() {
    // The wall and the charge at valve closing, 40 K either side of the reference's.
    let temperatures = [
        (420.0, 330.0),
        (380.0, 330.0),
        (460.0, 330.0),
        (420.0, 310.0),
        (420.0, 350.0),
        (380.0, 350.0),
        (460.0, 310.0),
    ];
    let methods = [least_squares(), polytropic(None)];
    let mut covered = [0usize; 2];
    let mut covered_by_half = [0usize; 2];
    let mut total = 0usize;
    for &(t_wall, t_ivc) in &temperatures {
        let mut range = [(f64::MAX, f64::MIN); 2];
        for (i, case) in cases::grid().iter().enumerate() {
            let mut e = case.engine();
            e.t_wall_k = t_wall;
            e.t_ivc_k = t_ivc;
            let b = bias(case, &e, 300 + i as u64, &methods);
            total += 1;
            // The u each result states (its mean over the case's cycles), not the library's
            // constant: what an engineer reads is what must cover.
            for (k, &(m, _, u)) in b.iter().enumerate() {
                let u = u.expect("the method states u");
                covered[k] += usize::from(m.abs() <= 2.0 * u);
                covered_by_half[k] += usize::from(m.abs() <= u);
                range[k] = (range[k].0.min(m), range[k].1.max(m));
            }
        }
        eprintln!(
            "wall {t_wall} K, charge {t_ivc} K: least squares {:+.0} to {:+.0} mbar, polytropic \
             (isentropic n) {:+.0} to {:+.0} mbar",
            range[0].0 * 1e3,
            range[0].1 * 1e3,
            range[1].0 * 1e3,
            range[1].1 * 1e3
        );
    }
    eprintln!(
        "2 u covers the bias: least squares {} of {total}, polytropic {} of {total}",
        covered[0], covered[1]
    );
    // Covered, and not by a bound twice as loose as it needs to be.
    for (c, h) in covered.into_iter().zip(covered_by_half) {
        assert!(c as f64 >= 0.95 * total as f64, "{covered:?} of {total}");
        assert!(
            (h as f64) < 0.95 * total as f64,
            "{covered_by_half:?} of {total}"
        );
    }
}
