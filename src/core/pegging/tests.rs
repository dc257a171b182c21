//! Tests of the pegging methods on traces of known offset, and of their refusals.

use super::*;
use crate::core::tdc::tests::{stats, HeatTransfer, Motored, Rng};
use crate::core::trace::VolumeTable;

/// The offset alone.
fn peg_offset_bar(
    method: &Pegging,
    trace: &CycleTrace,
    vol: &VolumeTable,
    reference: Option<&[f64]>,
) -> Result<f64, PegError> {
    peg(method, trace, &vol.view(), reference).map(|p| p.offset_bar)
}

const OFFSET: f64 = 0.93;
const SENSOR: f64 = -1.234;

fn engine() -> Motored {
    Motored::new(2.2, 2000.0, HeatTransfer::Woschni, 1.0)
}

fn table(m: &Motored) -> VolumeTable {
    VolumeTable::new(&m.geometry, -360.0 + OFFSET, 0.5, 1441)
}

fn trace(p: &[f64]) -> CycleTrace<'_> {
    CycleTrace {
        theta0_deg: -360.0,
        step_deg: 0.5,
        pressure_bar: p,
    }
}

/// The absolute pressure at the samples plus noise: a reference sensor.
fn absolute(m: &Motored, noise_bar: f64, rng: &mut Rng) -> Vec<f64> {
    m.record(OFFSET, 0.5, 0.0, noise_bar, rng)
}

/// One noisy cycle of the standard engine, its volume table and a noise-free reference.
fn noisy_cycle_and_reference() -> (Vec<f64>, VolumeTable, Vec<f64>) {
    let m = engine();
    let mut rng = Rng::new(5);
    let p = m.record(OFFSET, 0.5, SENSOR, 0.05, &mut rng);
    let reference = absolute(&m, 0.0, &mut rng);
    (p, table(&m), reference)
}

/// Mean and standard deviation of the pegging error (estimate - truth) over cycles.
fn peg_errors(
    m: &Motored,
    method: &Pegging,
    cycles: usize,
    with_reference: impl Fn(&mut Rng) -> Option<Vec<f64>>,
) -> (f64, f64) {
    let vol = table(m);
    let mut rng = Rng::new(11);
    let e: Vec<f64> = (0..cycles)
        .map(|_| {
            let p = m.record(OFFSET, 0.5, SENSOR, 0.05, &mut rng);
            let r = with_reference(&mut rng);
            peg_offset_bar(method, &trace(&p), &vol, r.as_deref()).unwrap() - SENSOR
        })
        .collect();
    stats(&e)
}

#[test]
fn manifold_and_reference_find_the_sensor_offset() {
    let m = engine();
    let p_ivc = m.p_ivc_bar;
    let manifold = |rng: &mut Rng| Some((0..1441).map(|_| p_ivc + 0.05 * rng.normal()).collect());
    let method = Pegging::Manifold {
        window_deg: [-200.0, -180.0],
    };
    let (mean, std) = peg_errors(&m, &method, 100, manifold);
    eprintln!(
        "manifold: mean error {:.2} mbar, per-cycle std {:.2} mbar",
        mean * 1e3,
        std * 1e3
    );
    assert!(mean.abs() < 0.005, "{mean}");
    let method = Pegging::Reference {
        window_deg: [115.0, 125.0],
        channels: vec![0],
    };
    let (mean, std) = peg_errors(&m, &method, 100, |rng| Some(absolute(&m, 0.05, rng)));
    eprintln!(
        "reference: mean error {:.2} mbar, per-cycle std {:.2} mbar",
        mean * 1e3,
        std * 1e3
    );
    assert!(mean.abs() < 0.005, "{mean}");
    // Noise-free, the mean difference is exact.
    let mut rng = Rng::new(1);
    let p = m.record(OFFSET, 0.5, SENSOR, 0.0, &mut rng);
    let r = absolute(&m, 0.0, &mut rng);
    let c = peg_offset_bar(&method, &trace(&p), &table(&m), Some(&r)).unwrap();
    assert!((c - SENSOR).abs() < 1e-9, "{c}");
}

/// The effective exponent between two true angles of the noise-free absolute trace.
fn true_n(m: &Motored, a: f64, b: f64) -> f64 {
    let g = m.geometry;
    (m.pressure_bar(a) / m.pressure_bar(b)).ln() / (g.volume_m3(b) / g.volume_m3(a)).ln()
}

#[test]
fn polytropic_with_the_true_exponent_finds_the_sensor_offset() {
    let m = engine();
    let angles = [-100.0, -60.0];
    let n = true_n(&m, angles[0], angles[1]);
    let method = Pegging::Polytropic {
        angles_deg: angles,
        n: Some(n),
    };
    let mut rng = Rng::new(2);
    let p = m.record(OFFSET, 0.5, SENSOR, 0.0, &mut rng);
    let c = peg_offset_bar(&method, &trace(&p), &table(&m), None).unwrap();
    eprintln!(
        "polytropic n = {n:.4}: noise-free error {:.3} mbar",
        (c - SENSOR) * 1e3
    );
    assert!((c - SENSOR).abs() < 0.001, "{c}");
    // Two single samples carry the noise: average many cycles.
    let (mean, std) = peg_errors(&m, &method, 4000, |_| None);
    eprintln!(
        "polytropic: mean error {:.2} mbar over 4000 cycles, per-cycle std {:.1} mbar",
        mean * 1e3,
        std * 1e3
    );
    assert!(mean.abs() < 0.005, "{mean}");
    // A wrong exponent shows up as a wrong offset.
    let wrong = Pegging::Polytropic {
        angles_deg: angles,
        n: Some(n + 0.03),
    };
    let c = peg_offset_bar(&wrong, &trace(&p), &table(&m), None).unwrap();
    assert!((c - SENSOR).abs() > 0.02, "{c}");
}

#[test]
fn polytropic_with_the_isentropic_exponent_is_exact_on_an_isentropic_trace() {
    let m = engine();
    let vol = table(&m);
    let exact = isentropic_trace(&vol, CHARGE_T_BDC_K, 2.2);
    let shifted: Vec<f64> = exact.iter().map(|p| p - SENSOR).collect();
    let method = Pegging::Polytropic {
        angles_deg: [-100.0, -60.0],
        n: None,
    };
    let pg = peg(&method, &trace(&shifted), &vol.view(), None).unwrap();
    eprintln!(
        "polytropic, isentropic exponent: noise-free error {:.4} mbar",
        (pg.offset_bar - SENSOR) * 1e3
    );
    assert!((pg.offset_bar - SENSOR).abs() < 2e-4, "{pg:?}");
    assert_eq!(pg.u_bar, Some(POLYTROPIC_U_BAR));
    // A given exponent states no uncertainty.
    let given = Pegging::Polytropic {
        angles_deg: [-100.0, -60.0],
        n: Some(1.38),
    };
    assert_eq!(
        peg(&given, &trace(&shifted), &vol.view(), None)
            .unwrap()
            .u_bar,
        None
    );
}

/// The isentrope of air through (V_BDC, t_bdc_k), solved independently of the method's
/// integrator: bisection on the entropy function phi(T) = integral of c_v / T dT, which
/// is closed-form for the c_p polynomial.
fn isentropic_trace(vol: &VolumeTable, t_bdc_k: f64, p_bdc_bar: f64) -> Vec<f64> {
    let [a0, a1, a2, a3] = CP_AIR;
    let phi = |t: f64| {
        let x = t * 1e-3;
        (a0 - R_AIR) * t.ln() + a1 * x + a2 * x * x / 2.0 + a3 * x * x * x / 3.0
    };
    let v_bdc = vol.v_m3.iter().copied().fold(f64::MIN, f64::max);
    vol.v_m3
        .iter()
        .map(|&v| {
            let target = phi(t_bdc_k) - R_AIR * (v / v_bdc).ln();
            let (mut lo, mut hi) = (100.0, 3000.0);
            for _ in 0..100 {
                let mid = 0.5 * (lo + hi);
                if phi(mid) < target {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            p_bdc_bar * (0.5 * (lo + hi) / t_bdc_k) * (v_bdc / v)
        })
        .collect()
}

#[test]
fn least_squares_finds_the_sensor_offset_on_an_isentropic_trace() {
    // A compression along the isentrope of air: the model holds, the fit must be exact.
    let m = engine();
    let vol = table(&m);
    let method = Pegging::LeastSquares {
        window_deg: [-130.0, -60.0],
    };
    let exact = isentropic_trace(&vol, CHARGE_T_BDC_K, 2.2);
    let shifted: Vec<f64> = exact.iter().map(|p| p - SENSOR).collect();
    let c = peg_offset_bar(&method, &trace(&shifted), &vol, None).unwrap();
    eprintln!(
        "least squares, isentropic trace: noise-free error {:.4} mbar",
        (c - SENSOR) * 1e3
    );
    assert!((c - SENSOR).abs() < 1e-4, "{c}");
    let mut rng = Rng::new(3);
    let (e, se): (Vec<f64>, Vec<f64>) = (0..100)
        .map(|_| {
            let p: Vec<f64> = exact
                .iter()
                .map(|p| p - SENSOR + 0.05 * rng.normal())
                .collect();
            let pg = peg(&method, &trace(&p), &vol.view(), None).unwrap();
            let u = pg.u_bar.unwrap();
            // The fit's standard error, taken back out of the combined uncertainty.
            let se = (u * u - LEAST_SQUARES_U_BAR * LEAST_SQUARES_U_BAR)
                .max(0.0)
                .sqrt();
            (pg.offset_bar - SENSOR, se)
        })
        .unzip();
    let (mean, std) = stats(&e);
    let (se_mean, _) = stats(&se);
    eprintln!(
        "least squares, isentropic trace: mean error {:.2} mbar, per-cycle std {:.1} mbar, \
         stated standard error {:.1} mbar",
        mean * 1e3,
        std * 1e3,
        se_mean * 1e3
    );
    assert!(mean.abs() < 0.01, "{mean}");
    // The stated standard error is the scatter the fit shows.
    assert!((se_mean / std - 1.0).abs() < 0.3, "{se_mean} {std}");
    // A charge 40 K colder or warmer than assumed moves the offset by about 15 mbar.
    for t_bdc in [CHARGE_T_BDC_K - 40.0, CHARGE_T_BDC_K + 40.0] {
        let p: Vec<f64> = isentropic_trace(&vol, t_bdc, 2.2)
            .iter()
            .map(|p| p - SENSOR)
            .collect();
        let c = peg_offset_bar(&method, &trace(&p), &vol, None).unwrap();
        eprintln!(
            "least squares, isentrope from {t_bdc} K: error {:.2} mbar",
            (c - SENSOR) * 1e3
        );
        assert!((c - SENSOR).abs() < 0.02, "{t_bdc} {c}");
    }
}

#[test]
fn least_squares_bias_on_a_realistic_trace_is_bounded() {
    // With heat transfer and blow-by the compression is not isentropic; on the window
    // after intake closing the wall first heats, then cools the charge, and the bias stays
    // well inside the stated systematic uncertainty on this (Woschni) model too. This pins
    // its size.
    let m = engine();
    let method = Pegging::LeastSquares {
        window_deg: [-130.0, -60.0],
    };
    let mut rng = Rng::new(3);
    let p = m.record(OFFSET, 0.5, SENSOR, 0.0, &mut rng);
    let c = peg_offset_bar(&method, &trace(&p), &table(&m), None).unwrap();
    eprintln!(
        "least squares, realistic trace: noise-free error {:.2} mbar",
        (c - SENSOR) * 1e3
    );
    assert!((c - SENSOR).abs() < 0.02, "{c}");
    let (mean, std) = peg_errors(&m, &method, 100, |_| None);
    eprintln!(
        "least squares, realistic trace: mean error {:.2} mbar, per-cycle std {:.1} mbar",
        mean * 1e3,
        std * 1e3
    );
    assert!(mean.abs() < 0.02, "{mean}");
}

#[test]
fn fixed_and_none() {
    let m = engine();
    let mut rng = Rng::new(4);
    let p = m.record(OFFSET, 0.5, SENSOR, 0.0, &mut rng);
    let vol = table(&m);
    let c = peg_offset_bar(
        &Pegging::Fixed {
            bar: m.p_ivc_bar,
            deg: -270.0,
        },
        &trace(&p),
        &vol,
        None,
    )
    .unwrap();
    assert!((c - SENSOR).abs() < 1e-9, "{c}");
    assert_eq!(
        peg_offset_bar(&Pegging::None, &trace(&p), &vol, None),
        Ok(0.0)
    );
}

/// Eleven volumes falling from 1.1 to 1.0, so that their ratio is exactly 1.1.
fn falling_volumes() -> Vec<f64> {
    (0..11)
        .map(|j| if j == 10 { 1.0 } else { 1.1 - 0.01 * j as f64 })
        .collect()
}

/// A table of the given volumes, 1 deg apart from -100 deg.
fn table_of(v: &[f64]) -> VolumeTable {
    VolumeTable {
        theta0_true_deg: -100.0,
        step_deg: 1.0,
        v_m3: v.to_vec(),
        dv_m3_per_deg: vec![0.0; v.len()],
        ln_v: v.iter().map(|x| x.ln()).collect(),
    }
}

/// Least squares checks its window's volumes: finite and positive, strictly falling or
/// strictly rising, and changing by at least [`LEAST_SQUARES_MIN_VOLUME_RATIO`] (exactly
/// that ratio is enough). On a table of 11 volumes 1 deg apart, given here.
#[test]
fn least_squares_checks_the_volumes_of_its_window() {
    // The pressure of an isentrope-like compression over the volumes `clean`.
    let fit = |v: &[f64], clean: &[f64]| {
        let p: Vec<f64> = clean.iter().map(|x| 2.0 * x.powf(-1.4) - 0.5).collect();
        least_squares(
            &p,
            &table_of(v).view(),
            [-100.0, -100.0 + (v.len() - 1) as f64],
        )
    };
    let reason = |r: Result<(f64, f64), PegError>| match r {
        Err(PegError::FitFailed { reason, .. }) => reason,
        other => panic!("{other:?}"),
    };
    let falling = falling_volumes();
    assert_eq!(falling[0] / falling[10], LEAST_SQUARES_MIN_VOLUME_RATIO);
    let rising: Vec<f64> = falling.iter().rev().copied().collect();
    assert!(fit(&falling, &falling).is_ok());
    assert!(fit(&rising, &rising).is_ok());
    let monotonic = "the volume must change monotonically by at least 10 % over the window";
    for clean in [&falling, &rising] {
        let mut v = clean.clone();
        v[5] = v[4];
        assert_eq!(reason(fit(&v, clean)), monotonic, "{v:?}");
    }
    let small: Vec<f64> = falling.iter().map(|v| 1.0 + (v - 1.0) / 2.0).collect();
    assert_eq!(reason(fit(&small, &small)), monotonic);
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let mut v = falling.clone();
        v[3] = bad;
        assert_eq!(
            reason(fit(&v, &falling)),
            "non-positive volume in the window",
            "{bad}"
        );
    }
}

/// Least squares states the intercept's standard error of ordinary least squares: here
/// recomputed from the normal equations, s^2 [(X'X)^-1]_00 with s^2 = RSS / (m - 2), on
/// an 11-sample window whose pressure is a line in the isentrope's regressor plus a
/// known scatter.
#[test]
fn least_squares_states_the_standard_error_of_its_offset() {
    let v = falling_volumes();
    // The regressor: the isentrope's T / T_first times V_first / V.
    let mut t = CHARGE_T_BDC_K;
    let x: Vec<f64> = (0..v.len())
        .map(|j| {
            if j > 0 {
                t = isentrope_step(t, (v[j] / v[j - 1]).ln());
            }
            t / CHARGE_T_BDC_K * v[0] / v[j]
        })
        .collect();
    let p: Vec<f64> = x
        .iter()
        .enumerate()
        .map(|(j, xj)| 2.0 * xj - 0.5 + 0.01 * (7.0 * j as f64).sin())
        .collect();
    let (offset, se) = least_squares(&p, &table_of(&v).view(), [-100.0, -90.0]).unwrap();
    let m = x.len() as f64;
    let sx: f64 = x.iter().sum();
    let sxx: f64 = x.iter().map(|a| a * a).sum();
    let sy: f64 = p.iter().sum();
    let sxy: f64 = x.iter().zip(&p).map(|(a, b)| a * b).sum();
    let det = m * sxx - sx * sx;
    let b = (sxx * sy - sx * sxy) / det;
    let k = (m * sxy - sx * sy) / det;
    let rss: f64 = x.iter().zip(&p).map(|(a, y)| (y - b - k * a).powi(2)).sum();
    let se_ref = (rss / (m - 2.0) * sxx / det).sqrt();
    assert!((offset + b).abs() < 1e-9, "{offset} vs {}", -b);
    assert!((se - se_ref).abs() < 1e-6 * se_ref, "{se} vs {se_ref}");
}

/// The isentrope's temperature keeps the entropy of air constant: with c_p a cubic in T,
/// s(T) = (a0 - R) ln T + a1 x + a2 x^2 / 2 + a3 x^3 / 3 (x = T / 1000 K) in closed form,
/// and s(T1) - s(T0) = -R ln(V1 / V0), here over a compression of 18:1 and back.
#[test]
fn the_isentrope_keeps_the_entropy() {
    let [a0, a1, a2, a3] = CP_AIR;
    let s = |t: f64| {
        let x = t * 1e-3;
        (a0 - R_AIR) * t.ln() + x * (a1 + x * (a2 / 2.0 + x * a3 / 3.0))
    };
    let t0 = 330.0;
    for du in [-(18.0f64.ln()), -0.01, 0.5] {
        let t1 = isentrope_step(t0, du);
        let ds = s(t1) - s(t0);
        assert!((ds + R_AIR * du).abs() < 1e-6, "du {du}: T {t1}, ds {ds}");
    }
    // Compressed 18:1 from 330 K: about 950 K (the exponent falls from 1.40).
    let t1 = isentrope_step(t0, -(18.0f64.ln()));
    assert!((900.0..1000.0).contains(&t1), "{t1}");
    assert!((isentrope_step(t1, 18.0f64.ln()) - t0).abs() < 1e-6);
}

/// The pressure and volume at an exact angle: linear in p, cubic Hermite in V (within
/// 1e-9 of the exact volume between samples 0.5 deg apart), to both ends of the table and
/// not beyond, on tables of one and two samples too; a non-finite neighbour is named.
#[test]
fn at_angle_interpolates_to_the_ends_of_the_table_and_no_further() {
    let m = engine();
    let (g, vol) = (m.geometry, table(&m));
    let n = vol.len();
    let ramp: Vec<f64> = (0..n).map(|j| j as f64).collect();
    let (first, last) = (vol.angle_deg(0), vol.angle_deg(n - 1));
    for (deg, x) in [
        (first, 0.0),
        (last, (n - 1) as f64),
        (vol.angle_deg(10) + 0.125, 10.25),
        (vol.angle_deg(700) + 0.4, 700.8),
    ] {
        let (p, v) = at_angle(&ramp, &vol.view(), deg).unwrap();
        assert!((p - x).abs() < 1e-9, "{deg}: p {p} vs {x}");
        let exact = g.volume_m3(deg);
        assert!((v - exact).abs() < 1e-9 * exact, "{deg}: V {v} vs {exact}");
    }
    for deg in [first - 0.01, last + 0.01, last + 0.5, f64::NAN] {
        assert!(
            matches!(
                at_angle(&ramp, &vol.view(), deg),
                Err(PegError::AngleOutside { .. })
            ),
            "{deg}"
        );
    }
    // The sample after the angle is not finite: the error names it.
    let mut holed = ramp.clone();
    holed[11] = f64::NAN;
    assert!(matches!(
        at_angle(&holed, &vol.view(), vol.angle_deg(10) + 0.25),
        Err(PegError::NonFinite { index: 11, .. })
    ));
    // One sample: its own values at its angle. Two: interpolated between them.
    let one = VolumeTable::new(&g, -100.0, 0.5, 1);
    assert_eq!(
        at_angle(&[2.0], &one.view(), -100.0),
        Ok((2.0, one.v_m3[0]))
    );
    let two = VolumeTable::new(&g, -100.0, 0.5, 2);
    let (p, v) = at_angle(&[2.0, 4.0], &two.view(), -99.75).unwrap();
    assert!((p - 3.0).abs() < 1e-12, "{p}");
    assert!((v - g.volume_m3(-99.75)).abs() < 1e-9 * v, "{v}");
}

/// A window may reach the trace's ends, within 1e-9 of a step, and no further; a window
/// of no width is refused, and one that holds exactly the one sample the manifold method
/// needs is not.
#[test]
fn windows_reach_the_ends_of_the_trace_and_no_further() {
    let (p, vol, reference) = noisy_cycle_and_reference();
    let t = trace(&p);
    let (first, last) = (vol.angle_deg(0), vol.angle_deg(vol.len() - 1));
    let tol = 1e-9 * 0.5;
    let manifold = |w: [f64; 2]| {
        peg_offset_bar(
            &Pegging::Manifold { window_deg: w },
            &t,
            &vol,
            Some(&reference),
        )
    };
    for w in [
        [first, first + 10.0],
        [last - 10.0, last],
        [first - tol, first + 10.0],
        [last - 10.0, last + tol],
    ] {
        assert!(manifold(w).is_ok(), "{w:?}");
    }
    // Beyond by twice the tolerance, 1e-9 deg (a tolerance of 1e-9 / step would allow it).
    for w in [
        [first - 2.0 * tol, first + 10.0],
        [last - 10.0, last + 2.0 * tol],
    ] {
        assert!(
            matches!(manifold(w), Err(PegError::WindowOutside { .. })),
            "{w:?}"
        );
    }
    assert!(matches!(
        manifold([-100.0, -100.0]),
        Err(PegError::BadWindow { .. })
    ));
    // One sample is enough for the manifold, and its offset is that sample's difference.
    let j = 500;
    let a = vol.angle_deg(j);
    assert_eq!(manifold([a - 0.1, a + 0.1]), Ok(reference[j] - p[j]));
    // Least squares needs five samples (and a change of volume that five samples at
    // 0.5 deg do not make, so only the refusal of four is checked here).
    let j0 = vol.range([-100.0, -60.0]).start;
    let w = [vol.angle_deg(j0), vol.angle_deg(j0 + 3)];
    assert!(matches!(
        peg(
            &Pegging::LeastSquares { window_deg: w },
            &t,
            &vol.view(),
            None
        ),
        Err(PegError::TooFewSamples {
            samples: 4,
            needed: 5,
            ..
        })
    ));
}

#[test]
fn bad_input_gives_errors() {
    let (p, vol, good_ref) = noisy_cycle_and_reference();
    let t = trace(&p);
    let manifold = |w: [f64; 2]| Pegging::Manifold { window_deg: w };
    let err =
        |method: &Pegging, r: Option<&[f64]>| peg_offset_bar(method, &t, &vol, r).unwrap_err();

    // Empty and inverted windows, windows outside the trace.
    assert!(matches!(
        err(&manifold([-180.2, -180.1]), Some(&good_ref)),
        PegError::TooFewSamples { samples: 0, .. }
    ));
    assert!(matches!(
        err(&manifold([-170.0, -190.0]), Some(&good_ref)),
        PegError::BadWindow { .. }
    ));
    assert!(matches!(
        err(&manifold([f64::NAN, 0.0]), Some(&good_ref)),
        PegError::BadWindow { .. }
    ));
    assert!(matches!(
        err(&manifold([400.0, 410.0]), Some(&good_ref)),
        PegError::WindowOutside { .. }
    ));
    assert!(matches!(
        err(&manifold([-370.0, -350.0]), Some(&good_ref)),
        PegError::WindowOutside { .. }
    ));
    // Missing, short and non-finite references.
    assert!(matches!(
        err(&manifold([-190.0, -170.0]), None),
        PegError::ReferenceMissing { .. }
    ));
    assert!(matches!(
        err(&manifold([-190.0, -170.0]), Some(&good_ref[..100])),
        PegError::ReferenceLength { .. }
    ));
    let mut nan_ref = good_ref.clone();
    nan_ref[vol.range([-190.0, -170.0]).start + 3] = f64::NAN;
    assert!(matches!(
        err(&manifold([-190.0, -170.0]), Some(&nan_ref)),
        PegError::NonFinite {
            channel: "manifold",
            ..
        }
    ));
    // Non-finite cylinder pressure in the window.
    let mut q = p.clone();
    let i = vol.range([-100.0, -99.0]).start;
    q[i] = f64::INFINITY;
    let tq = trace(&q);
    for method in [
        Pegging::Polytropic {
            angles_deg: [-100.0, -60.0],
            n: Some(1.35),
        },
        Pegging::LeastSquares {
            window_deg: [-120.0, -50.0],
        },
    ] {
        assert!(
            matches!(
                peg_offset_bar(&method, &tq, &vol, None),
                Err(PegError::NonFinite { .. })
            ),
            "{method:?}"
        );
    }
}

#[test]
fn bad_exponents_angles_and_layouts_give_errors() {
    let (p, vol, good_ref) = noisy_cycle_and_reference();
    let t = trace(&p);
    let manifold = |w: [f64; 2]| Pegging::Manifold { window_deg: w };
    let err =
        |method: &Pegging, r: Option<&[f64]>| peg_offset_bar(method, &t, &vol, r).unwrap_err();

    // Bad exponents (not finite, or not positive: zero too) and angles.
    for n in [f64::NAN, f64::INFINITY, 0.0, -1.3] {
        assert!(
            matches!(
                err(
                    &Pegging::Polytropic {
                        angles_deg: [-100.0, -60.0],
                        n: Some(n)
                    },
                    None
                ),
                PegError::BadExponent { .. }
            ),
            "n = {n}"
        );
    }
    assert!(matches!(
        err(
            &Pegging::Polytropic {
                angles_deg: [-100.0, 100.0],
                n: Some(1.3)
            },
            None
        ),
        PegError::EqualVolumes { .. }
    ));
    assert!(matches!(
        err(
            &Pegging::Polytropic {
                angles_deg: [-400.0, -60.0],
                n: Some(1.3)
            },
            None
        ),
        PegError::AngleOutside { .. }
    ));
    assert!(matches!(
        err(
            &Pegging::Fixed {
                bar: 1.0,
                deg: 500.0
            },
            None
        ),
        PegError::AngleOutside { .. }
    ));
    assert!(matches!(
        err(
            &Pegging::Fixed {
                bar: f64::NAN,
                deg: 0.0
            },
            None
        ),
        PegError::BadFixed { .. }
    ));
    // A layout that does not match the table, and an empty trace.
    let short = trace(&p[..100]);
    assert!(matches!(
        peg_offset_bar(&Pegging::None, &short, &vol, None),
        Err(PegError::LayoutMismatch { .. })
    ));
    let empty = trace(&[]);
    let empty_vol = VolumeTable::new(&engine().geometry, 0.0, 0.5, 0);
    assert!(matches!(
        peg_offset_bar(&manifold([-190.0, -170.0]), &empty, &empty_vol, Some(&[])),
        Err(PegError::LayoutMismatch { .. })
    ));
    // A flat trace cannot be fitted: no panic, an error.
    let flat = vec![1.0; 1441];
    assert!(peg_offset_bar(
        &Pegging::LeastSquares {
            window_deg: [-120.0, -50.0]
        },
        &trace(&flat),
        &vol,
        None
    )
    .is_err());
    // A window around BDC, where the volume hardly changes, is refused.
    assert!(matches!(
        peg_offset_bar(
            &Pegging::LeastSquares {
                window_deg: [-190.0, -170.0]
            },
            &t,
            &vol,
            None
        ),
        Err(PegError::FitFailed { .. })
    ));
    // Errors print with their values.
    let text = err(&manifold([400.0, 410.0]), Some(&good_ref)).to_string();
    assert!(text.contains("400") && text.contains("410"), "{text}");
    // A trace of the table's length but another step does not fit it, however close the
    // steps (the tolerance is relative: 1e-9 of the step).
    let unpegged = Pegging::None;
    for step in [0.6, 0.5 + 1e-9] {
        let other = CycleTrace {
            step_deg: step,
            ..t
        };
        assert!(matches!(
            peg(&unpegged, &other, &vol.view(), None),
            Err(PegError::LayoutMismatch { .. })
        ));
    }
    let same = CycleTrace {
        step_deg: 0.5 + 1e-10,
        ..t
    };
    assert!(peg(&unpegged, &same, &vol.view(), None).is_ok());
}
