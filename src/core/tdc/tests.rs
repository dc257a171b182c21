//! Tests of the TDC methods on synthetic motored traces of known offset, and of the estimator.

use super::*;
use crate::core::kinematics::Geometry;

/// A tiny deterministic random source: splitmix64 with Box-Muller normals.
pub(crate) struct Rng(u64);

impl Rng {
    pub(crate) fn new(seed: u64) -> Self {
        Rng(seed)
    }

    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    pub(crate) fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// Which wall heat-transfer correlation the generator uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum HeatTransfer {
    Woschni,
    Hohenberg,
}

/// A motored cycle integrated on a fine grid: the ground truth for the tests.
pub(crate) struct Motored {
    pub(crate) geometry: Geometry,
    /// Pressure (bar) at true angles -180 + k * FINE_DEG, k = 0..=360 / FINE_DEG.
    fine_bar: Vec<f64>,
    pub(crate) p_ivc_bar: f64,
    pub(crate) p_exh_bar: f64,
}

const FINE_DEG: f64 = 0.01;

pub(crate) fn demo_geometry() -> Geometry {
    Geometry::new(86.0, 86.0, 145.0, 0.0, 16.5).unwrap()
}

impl Motored {
    /// Integrates the closed phase from intake closing at -180 deg to 180 deg with RK4.
    ///
    /// Air with c_p(T) = 1002.5 + 275e-6 (T - 200)^2 J/(kg K), R = 287 J/(kg K), wall at
    /// 400 K, intake closing at `p_ivc_bar` and 320 K, engine speed `rpm`.
    pub(crate) fn new(p_ivc_bar: f64, rpm: f64, ht: HeatTransfer, blowby_mm2: f64) -> Self {
        let g = demo_geometry();
        let r_gas = 287.0;
        let t_wall = 400.0;
        let bore = g.bore_m();
        let cm = 2.0 * 2.0 * g.crank_radius_m() * rpm / 60.0;
        let w = 2.28 * cm;
        let v_ivc = g.volume_m3(-180.0);
        let mass = p_ivc_bar * 1e5 * v_ivc / (r_gas * 320.0);
        let deg_per_s = 6.0 * rpm;
        let cv = |t: f64| 1002.5 + 275e-6 * (t - 200.0).powi(2) - r_gas;
        let a_bb = blowby_mm2 * 1e-6;
        // State: temperature (K) and trapped mass (kg); blow-by is choked flow to the
        // crankcase, and the gas leaves with its enthalpy.
        let rhs = |th: f64, t: f64, mass: f64| {
            let v = g.volume_m3(th);
            let dv = g.dvolume_m3_per_deg(th);
            let p = mass * r_gas * t / v;
            let area = 2.0 * g.piston_area_m2() + 4.0 * v / bore;
            let h = match ht {
                HeatTransfer::Woschni => {
                    3.26 * bore.powf(-0.2) * (p / 1e3).powf(0.8) * t.powf(-0.55) * w.powf(0.8)
                }
                HeatTransfer::Hohenberg => {
                    130.0
                        * v.powf(-0.06)
                        * (p / 1e5).powf(0.8)
                        * t.powf(-0.4)
                        * (cm + 1.4).powf(0.8)
                }
            };
            let dq = -h * area * (t - t_wall) / deg_per_s;
            let dm = -a_bb * p * 0.6847 / (r_gas * t).sqrt() / deg_per_s;
            ((-p * dv + dq + r_gas * t * dm) / (mass * cv(t)), dm)
        };
        let n = (360.0 / FINE_DEG).round() as usize;
        let mut fine_bar = Vec::with_capacity(n + 1);
        let mut t = 320.0;
        let mut m = mass;
        for k in 0..=n {
            let th = -180.0 + k as f64 * FINE_DEG;
            fine_bar.push(m * r_gas * t / g.volume_m3(th) / 1e5);
            let hh = FINE_DEG;
            let k1 = rhs(th, t, m);
            let k2 = rhs(th + hh / 2.0, t + hh / 2.0 * k1.0, m + hh / 2.0 * k1.1);
            let k3 = rhs(th + hh / 2.0, t + hh / 2.0 * k2.0, m + hh / 2.0 * k2.1);
            let k4 = rhs(th + hh, t + hh * k3.0, m + hh * k3.1);
            t += hh / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0);
            m += hh / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1);
        }
        Motored {
            geometry: g,
            fine_bar,
            p_ivc_bar,
            p_exh_bar: p_ivc_bar + 0.1,
        }
    }

    /// Absolute cylinder pressure (bar) at true angle `theta_deg` (any angle, periodic).
    pub(crate) fn pressure_bar(&self, theta_deg: f64) -> f64 {
        let th = (theta_deg + 360.0).rem_euclid(720.0) - 360.0;
        if th < -180.0 {
            // Intake stroke: the cylinder is at manifold pressure.
            return self.p_ivc_bar;
        }
        let x = (th + 180.0) / FINE_DEG;
        let n = self.fine_bar.len() - 1;
        if x >= n as f64 {
            // Exhaust: blow-down from the closed-phase end to the exhaust back pressure.
            let p_end = self.fine_bar[n];
            return self.p_exh_bar + (p_end - self.p_exh_bar) * (-(th - 180.0) / 15.0).exp();
        }
        let k = x.floor() as usize;
        let f = x - k as f64;
        self.fine_bar[k] * (1.0 - f) + self.fine_bar[k + 1] * f
    }

    /// True angle (deg) of the pressure maximum on the fine grid, refined by a parabola.
    pub(crate) fn peak_true_deg(&self) -> f64 {
        let (k, _) = self
            .fine_bar
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap();
        let (a, b, c) = (self.fine_bar[k - 1], self.fine_bar[k], self.fine_bar[k + 1]);
        let dx = 0.5 * (a - c) / (a - 2.0 * b + c);
        -180.0 + (k as f64 + dx) * FINE_DEG
    }

    /// One recorded cycle on the grid -360 + j * step (j = 0..=720 / step), as a sensor
    /// with TDC offset `offset_deg` (theta_true = theta_recorded + offset) sees it: the
    /// absolute pressure minus `sensor_offset_bar`, plus white noise of `noise_bar`.
    pub(crate) fn record(
        &self,
        offset_deg: f64,
        step_deg: f64,
        sensor_offset_bar: f64,
        noise_bar: f64,
        rng: &mut Rng,
    ) -> Vec<f64> {
        let n = (720.0 / step_deg).round() as usize;
        let mut out: Vec<f64> = (0..=n)
            .map(|j| {
                let th = -360.0 + j as f64 * step_deg + offset_deg;
                self.pressure_bar(th) - sensor_offset_bar + noise_bar * rng.normal()
            })
            .collect();
        // The closing sample repeats the first one.
        out[n] = out[0];
        out
    }
}

fn trace(p: &[f64]) -> CycleTrace<'_> {
    CycleTrace {
        theta0_deg: -360.0,
        step_deg: 0.5,
        pressure_bar: p,
    }
}

const OFFSET: f64 = 0.93;

#[test]
fn generator_is_realistic() {
    let m = standard();
    let pmax = m.pressure_bar(m.peak_true_deg());
    let loss = -m.peak_true_deg();
    eprintln!("pmax {pmax:.2} bar, loss angle {loss:.4} deg");
    assert!((85.0..115.0).contains(&pmax), "{pmax}");
    assert!((0.3..1.5).contains(&loss), "{loss}");
}

/// The standard test engine: 2000 rpm, Woschni heat transfer and 1 mm^2 of blow-by,
/// which gives a loss angle of about 0.5 deg at about 98 bar peak pressure.
fn standard() -> Motored {
    Motored::new(2.2, 2000.0, HeatTransfer::Woschni, 1.0)
}

/// Mean and sample standard deviation.
pub(crate) fn stats(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let v = x.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / (n - 1.0);
    (m, v.sqrt())
}

/// Per-cycle errors of `method` (estimate minus `truth`) over `cycles` noisy cycles.
fn errors(
    m: &Motored,
    cycles: usize,
    seed: u64,
    truth: f64,
    method: impl Fn(&CycleTrace) -> Result<f64, TdcRefusal>,
) -> Vec<f64> {
    let mut rng = Rng::new(seed);
    (0..cycles)
        .map(|_| {
            let p = m.record(OFFSET, 0.5, 0.8, 0.05, &mut rng);
            method(&trace(&p)).expect("estimate") - truth
        })
        .collect()
}

#[test]
fn peak_angle_is_unbiased_and_precise() {
    let m = standard();
    let peak_true = m.peak_true_deg();
    let mut rng = Rng::new(1);
    let clean = m.record(OFFSET, 0.5, 0.0, 0.0, &mut rng);
    let bias = peak_angle_deg(&trace(&clean)).unwrap() + OFFSET - peak_true;
    eprintln!("peak bias on the clean trace: {bias:.5} deg");
    assert!(bias.abs() < 0.005, "{bias}");
    let e = errors(&m, 200, 2, peak_true - OFFSET, peak_angle_deg);
    let (mean, std) = stats(&e);
    eprintln!("peak over 200 noisy cycles: mean error {mean:.5} deg, std {std:.5} deg");
    assert!(mean.abs() < 0.005, "{mean}");
    assert!(std < 0.02, "{std}");
}

#[test]
fn peak_search_wraps_around_the_cycle_window() {
    // The same cycle recorded with a window starting at recorded 0 deg: the samples
    // before TDC sit at the end of the window.
    let m = standard();
    let mut rng = Rng::new(3);
    let p = m.record(OFFSET, 0.5, 0.0, 0.0, &mut rng);
    let a = peak_angle_deg(&trace(&p)).unwrap();
    let mut q: Vec<f64> = p[720..1440].iter().chain(&p[0..720]).copied().collect();
    q.push(q[0]);
    let t = CycleTrace {
        theta0_deg: 0.0,
        step_deg: 0.5,
        pressure_bar: &q,
    };
    let b = peak_angle_deg(&t).unwrap();
    assert!((a - b).abs() < 1e-9, "{a} {b}");
    let g = m.geometry;
    let fa = model_fit_offset_deg(&trace(&p), &g, 0.0).unwrap();
    let fb = model_fit_offset_deg(&t, &g, 0.0).unwrap();
    assert!((fa - fb).abs() < 1e-9, "{fa} {fb}");
}

#[test]
fn loss_angle_method_finds_the_offset() {
    let m = standard();
    let loss = -m.peak_true_deg();
    let e = errors(&m, 100, 4, OFFSET, |t| loss_angle_offset_deg(t, loss));
    let (mean, std) = stats(&e);
    eprintln!("loss angle {loss:.4} deg: mean error {mean:.5} deg, per-cycle std {std:.5} deg");
    let tol = 0.02;
    assert!(mean.abs() < tol, "{mean}");
    // A deliberate 0.2 deg mistake in the truth would be caught by this tolerance.
    assert!((mean - 0.2).abs() > tol);
    // So would a loss angle that is 0.2 deg wrong.
    let e = errors(&m, 100, 4, OFFSET, |t| loss_angle_offset_deg(t, loss + 0.2));
    assert!(stats(&e).0.abs() > tol);
}

#[test]
fn model_fit_finds_the_offset_without_a_loss_angle() {
    let cases = [
        ("Woschni, blow-by 1 mm^2", standard(), 0.1),
        (
            "Woschni, no blow-by",
            Motored::new(2.2, 2000.0, HeatTransfer::Woschni, 0.0),
            0.02,
        ),
        (
            "Hohenberg, blow-by 0.5 mm^2, 1000 rpm",
            Motored::new(2.2, 1000.0, HeatTransfer::Hohenberg, 0.5),
            0.1,
        ),
    ];
    for (name, m, tol) in cases {
        let g = m.geometry;
        let e = errors(&m, 100, 5, OFFSET, |t| model_fit_offset_deg(t, &g, 0.0));
        let (mean, std) = stats(&e);
        eprintln!(
            "model fit, {name} (loss angle {:.3} deg): mean error {mean:.5} deg, per-cycle std {std:.5} deg",
            -m.peak_true_deg()
        );
        assert!(mean.abs() < tol, "{name}: {mean}");
        assert!(
            (mean - 0.2).abs() > tol,
            "{name}: a 0.2 deg shift must be caught"
        );
    }
}

#[test]
fn model_fit_does_not_depend_much_on_the_prior() {
    let m = standard();
    let g = m.geometry;
    let mut rng = Rng::new(6);
    let p = m.record(OFFSET, 0.5, 0.8, 0.05, &mut rng);
    let base = model_fit_offset_deg(&trace(&p), &g, OFFSET).unwrap();
    for prior in [-1.5, 0.0, 2.5] {
        let x = model_fit_offset_deg(&trace(&p), &g, prior).unwrap();
        assert!((x - base).abs() < 0.05, "prior {prior}: {x} vs {base}");
    }
    // A prior far from the truth puts the optimum at the edge of the search: no answer.
    assert_eq!(
        model_fit_offset_deg(&trace(&p), &g, OFFSET + 6.0),
        Err(TdcRefusal::FitAtEdge)
    );
}

#[test]
fn bad_input_is_refused() {
    let g = demo_geometry();
    let m = standard();
    let mut rng = Rng::new(8);
    let good = m.record(OFFSET, 0.5, 0.0, 0.05, &mut rng);
    let mut cases: Vec<Vec<f64>> = vec![
        vec![],
        vec![1.0],
        vec![1.0; 1441],
        vec![f64::NAN; 1441],
        vec![f64::INFINITY; 1441],
        vec![0.0; 1441],
    ];
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut p = good.clone();
        p[720] = bad;
        cases.push(p);
    }
    for p in &cases {
        let t = trace(p);
        assert!(peak_angle_deg(&t).is_err());
        assert!(loss_angle_offset_deg(&t, 0.5).is_err());
        assert!(model_fit_offset_deg(&t, &g, 0.0).is_err());
    }
    // A decreasing ramp has no interior maximum.
    let ramp: Vec<f64> = (0..1441).map(|j| 100.0 - j as f64 * 0.01).collect();
    assert_eq!(peak_angle_deg(&trace(&ramp)), Err(TdcRefusal::PeakAtEdge));
    // The reasons name the fault.
    assert_eq!(peak_angle_deg(&trace(&cases[2])), Err(TdcRefusal::NoPeak));
    assert_eq!(
        peak_angle_deg(&trace(&cases[3])),
        Err(TdcRefusal::NonFinite)
    );
    assert_eq!(
        peak_angle_deg(&trace(&cases[0])),
        Err(TdcRefusal::TooFewSamples)
    );
    // Bad grids and arguments.
    for (t0, step) in [
        (f64::NAN, 0.5),
        (-360.0, 0.0),
        (-360.0, -0.5),
        (-360.0, f64::INFINITY),
    ] {
        let t = CycleTrace {
            theta0_deg: t0,
            step_deg: step,
            pressure_bar: &good,
        };
        assert_eq!(peak_angle_deg(&t), Err(TdcRefusal::BadGrid));
        assert_eq!(model_fit_offset_deg(&t, &g, 0.0), Err(TdcRefusal::BadGrid));
    }
    assert_eq!(
        loss_angle_offset_deg(&trace(&good), f64::NAN),
        Err(TdcRefusal::BadArgument)
    );
    assert_eq!(
        model_fit_offset_deg(&trace(&good), &g, f64::NAN),
        Err(TdcRefusal::BadArgument)
    );
    // The good trace itself works.
    assert!(peak_angle_deg(&trace(&good)).is_ok());
}

#[test]
fn estimator_rolls_and_counts_refusals() {
    let cycle = |x: f64| {
        Ok(TdcCycle {
            offset_deg: x,
            loss_angle_deg: 0.5 * x,
        })
    };
    let mut est = TdcEstimator::new(3);
    assert_eq!(est.estimate(), None);
    est.push(Err(TdcRefusal::NoPeak));
    est.push(cycle(f64::NAN));
    est.push(Err(TdcRefusal::NoPeak));
    assert_eq!(est.estimate(), None);
    est.push(cycle(1.0));
    let e = est.estimate().unwrap();
    assert_eq!((e.offset_deg, e.std_deg, e.cycles), (1.0, 0.0, 1));
    assert_eq!((e.loss_angle_deg, e.loss_angle_std_deg), (0.5, 0.0));
    for x in [2.0, 3.0, 4.0] {
        est.push(cycle(x));
    }
    est.push(Err(TdcRefusal::FitAtEdge));
    let e = est.estimate().unwrap();
    assert_eq!(e.cycles, 3);
    assert!((e.offset_deg - 3.0).abs() < 1e-12);
    assert!((e.std_deg - 1.0).abs() < 1e-12);
    assert!((e.loss_angle_deg - 1.5).abs() < 1e-12);
    assert!((e.loss_angle_std_deg - 0.5).abs() < 1e-12);
    // U = 2 sqrt(sys^2 + std^2 / n): with sys 0.1 and n 3, std 1 and std 0.5.
    let u = e.expanded_uncertainty_deg(0.1);
    assert!(
        (u - 2.0 * (0.01f64 + 1.0 / 3.0).sqrt()).abs() < 1e-12,
        "{u}"
    );
    let u_loss = e.loss_angle_expanded_uncertainty_deg(0.1);
    assert!(
        (u_loss - 2.0 * (0.01f64 + 0.25 / 3.0).sqrt()).abs() < 1e-12,
        "{u_loss}"
    );
    let r = est.refusals();
    assert_eq!(r.get(TdcRefusal::NoPeak), 2);
    assert_eq!(r.get(TdcRefusal::NonFinite), 1);
    assert_eq!(r.get(TdcRefusal::FitAtEdge), 1);
    assert_eq!(r.total(), 4);
    assert_eq!(est.accepted(), 4);
    assert_eq!(r.nonzero().count(), 3);
    est.clear();
    assert_eq!((est.refusals().total(), est.accepted()), (0, 0));
    assert_eq!(TdcEstimator::new(0).window, 1);
}
