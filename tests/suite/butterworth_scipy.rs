//! Checks the Butterworth design and filters against reference vectors made with scipy.
//!
//! The reference file lives outside the crate, next to the worktrees, at
//! `../shared/reference/butterworth/scipy_butter_cases.json`; the test fails loudly if it is
//! missing rather than passing vacuously.

use frictiond::core::butterworth::{butter, BandType, Sos};
use serde::Deserialize;

const CASES_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/reference/butterworth/scipy_butter_cases.json"
);

/// Number of frequencies in (0, pi) at which the transfer functions are compared.
const N_FREQ: usize = 512;

#[derive(Deserialize)]
struct File {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    order: u32,
    wn: f64,
    btype: String,
    sos: Vec<[f64; 6]>,
    x: Vec<f64>,
    sosfilt: Vec<f64>,
    sosfiltfilt: Vec<f64>,
}

impl Case {
    fn label(&self) -> String {
        format!("order {} wn {} {}", self.order, self.wn, self.btype)
    }

    fn design(&self) -> Sos {
        let band = match self.btype.as_str() {
            "low" => BandType::LowPass,
            "high" => BandType::HighPass,
            other => panic!("unknown btype {other:?} in {}", self.label()),
        };
        butter(self.order, self.wn, band)
            .unwrap_or_else(|e| panic!("design failed for {}: {e}", self.label()))
    }
}

fn load_cases() -> Vec<Case> {
    let text = std::fs::read_to_string(CASES_PATH)
        .unwrap_or_else(|e| panic!("scipy reference file {CASES_PATH} is missing: {e}"));
    let file: File = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("scipy reference file {CASES_PATH} is malformed: {e}"));
    assert!(
        !file.cases.is_empty(),
        "scipy reference file {CASES_PATH} has no cases"
    );
    for case in &file.cases {
        let n = case.x.len();
        assert!(n > 0, "{}: empty input", case.label());
        assert_eq!(case.sosfilt.len(), n, "{}: sosfilt length", case.label());
        assert_eq!(
            case.sosfiltfilt.len(),
            n,
            "{}: sosfiltfilt length",
            case.label()
        );
    }
    file.cases
}

/// The cascaded transfer function of raw sections at `w`, evaluated independently of the
/// library so that scipy's sections need no library type.
fn cascade_response(sections: &[[f64; 6]], w: f64) -> (f64, f64) {
    let (mut hr, mut hi) = (1.0_f64, 0.0_f64);
    for c in sections {
        // Polynomials in e^{-jw}, evaluated term by term.
        let (c1, s1) = (w.cos(), -w.sin());
        let (c2, s2) = ((2.0 * w).cos(), -(2.0 * w).sin());
        let (nr, ni) = (c[0] + c[1] * c1 + c[2] * c2, c[1] * s1 + c[2] * s2);
        let (dr, di) = (c[3] + c[4] * c1 + c[5] * c2, c[4] * s1 + c[5] * s2);
        let d = dr * dr + di * di;
        let (qr, qi) = ((nr * dr + ni * di) / d, (ni * dr - nr * di) / d);
        (hr, hi) = (hr * qr - hi * qi, hr * qi + hi * qr);
    }
    (hr, hi)
}

fn frequencies() -> impl Iterator<Item = f64> {
    (0..N_FREQ).map(|k| std::f64::consts::PI * (k as f64 + 0.5) / N_FREQ as f64)
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q).abs())
        .fold(0.0, f64::max)
}

#[test]
fn transfer_function_matches_scipy() {
    let mut worst = 0.0_f64;
    for case in load_cases() {
        let sos = case.design();
        let mut case_worst = 0.0_f64;
        for w in frequencies() {
            let (mr, mi) = sos.response(w);
            let (sr, si) = cascade_response(&case.sos, w);
            let rel = (mr - sr).hypot(mi - si) / sr.hypot(si);
            case_worst = case_worst.max(rel);
            // The library's evaluator must agree with the independent one on its own sections.
            let (lr, li) = cascade_response(sos.sections(), w);
            let self_rel = (mr - lr).hypot(mi - li) / lr.hypot(li);
            assert!(
                self_rel <= 1e-12,
                "{}: response() disagrees with direct evaluation at w = {w}: {self_rel:e}",
                case.label()
            );
        }
        println!(
            "{}: transfer function max relative error {case_worst:.3e}",
            case.label()
        );
        assert!(
            case_worst <= 1e-9,
            "{}: transfer function differs from scipy by {case_worst:e} relative",
            case.label()
        );
        worst = worst.max(case_worst);
    }
    println!("transfer function: worst relative error {worst:.3e}");
}

#[test]
fn sections_follow_scipy_layout() {
    for case in load_cases() {
        let sos = case.design();
        assert_eq!(
            sos.sections().len(),
            case.sos.len(),
            "{}: section count",
            case.label()
        );
        assert_eq!(sos.order(), case.order as usize, "{}: order", case.label());
        for row in sos.sections() {
            assert_eq!(row[3], 1.0, "{}: a0 must be 1", case.label());
        }
        let first_order = sos
            .sections()
            .iter()
            .filter(|r| r[2] == 0.0 && r[5] == 0.0)
            .count();
        assert_eq!(
            first_order,
            (case.order % 2) as usize,
            "{}: first-order sections",
            case.label()
        );
    }
}

#[test]
fn sosfilt_matches_scipy() {
    let mut worst = 0.0_f64;
    for case in load_cases() {
        let y = case.design().sosfilt(&case.x);
        let err = max_abs_diff(&y, &case.sosfilt);
        println!("{}: sosfilt max abs error {err:.3e}", case.label());
        assert!(
            err <= 1e-9,
            "{}: sosfilt differs from scipy by {err:e}",
            case.label()
        );
        worst = worst.max(err);
    }
    println!("sosfilt: worst abs error {worst:.3e}");
}

#[test]
fn sosfiltfilt_matches_scipy_over_the_whole_vector() {
    let mut worst = 0.0_f64;
    for case in load_cases() {
        let sos = case.design();
        let y = sos
            .sosfiltfilt(&case.x)
            .unwrap_or_else(|e| panic!("{}: {e}", case.label()));
        let err = max_abs_diff(&y, &case.sosfiltfilt);
        println!("{}: sosfiltfilt max abs error {err:.3e}", case.label());
        // The brief asks for 1e-6; padding exactly like scipy allows a far tighter bound.
        assert!(
            err <= 1e-9,
            "{}: sosfiltfilt differs from scipy by {err:e}",
            case.label()
        );
        worst = worst.max(err);
    }
    println!("sosfiltfilt: worst abs error {worst:.3e}");
}

#[test]
fn sosfilt_zi_is_the_steady_state() {
    // A constant input started in zi * value must come out as DC gain * value from the first
    // sample on; this is the defining property of scipy's sosfilt_zi.
    for case in load_cases() {
        let sos = case.design();
        let zi = sos.sosfilt_zi();
        assert_eq!(zi.len(), sos.sections().len());
        let value = 1.7;
        let dc_gain = sos.response(0.0).0;
        let mut z: Vec<[f64; 2]> = zi.iter().map(|s| [s[0] * value, s[1] * value]).collect();
        for _ in 0..50 {
            let mut v = value;
            for (c, zs) in sos.sections().iter().zip(z.iter_mut()) {
                let y = c[0] * v + zs[0];
                zs[0] = c[1] * v - c[4] * y + zs[1];
                zs[1] = c[2] * v - c[5] * y;
                v = y;
            }
            assert!(
                (v - dc_gain * value).abs() <= 1e-12,
                "{}: not in steady state: {v} vs {}",
                case.label(),
                dc_gain * value
            );
        }
    }
}
