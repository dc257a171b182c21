//! `frictiond calibrate-tdc`: a calibration only from cycles that gave an estimate, the
//! refusals counted by reason, exit code 1 when a cylinder has none.

use std::path::{Path, PathBuf};
use std::process::Output;

use crate::common;

use common::frictiond;

/// A wide trace file (the Yanmar config's layout: -180 to 539.8 deg in 0.2 deg steps, one
/// column per cycle) with `cycles` cycles, cycle `c` at angle `a` being `p(c, a)`, in a
/// temporary folder removed with the returned guard.
fn wide_file(cycles: usize, p: impl Fn(usize, f64) -> f64) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let mut text = String::new();
    for j in 0..3600 {
        let a = -180.0 + 0.2 * j as f64;
        text.push_str(&format!("{a:.6}"));
        for c in 0..cycles {
            text.push_str(&format!("\t{:.6}", p(c, a)));
        }
        text.push('\n');
    }
    let path = dir.path().join("trace.txt");
    std::fs::write(&path, text).unwrap();
    (dir, path)
}

/// A motored-like bump of 40 bar over 1 bar, peaking at `peak_deg`.
fn bump(peak_deg: f64) -> impl Fn(f64) -> f64 {
    move |a: f64| {
        let x = (a - peak_deg) / 25.0;
        1.0 + 40.0 / (1.0 + x * x)
    }
}

fn calibrate(path: &Path) -> (Output, String) {
    let out = frictiond(&[
        "calibrate-tdc",
        "--config",
        "config/yanmar-l100v.toml",
        "--csv",
        path.to_str().unwrap(),
        "--method",
        "model-fit",
    ]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out, text)
}

fn assert_refused(text: &str, out: &Output, reason: &str) {
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(text.contains(reason), "no `{reason}` in:\n{text}");
    // Every cycle was refused: none gave an estimate.
    assert!(
        text.contains("no calibration: 0 of 20 cycles gave an estimate"),
        "{text}"
    );
    assert!(
        !text.contains("offset_deg = ["),
        "config lines printed:\n{text}"
    );
    assert!(!text.contains("offset +"), "an offset printed:\n{text}");
    assert!(!text.contains("offset -"), "an offset printed:\n{text}");
}

#[test]
fn no_compression_peak_is_refused_with_its_reason() {
    let (_dir, path) = wide_file(20, |_, _| 1.0);
    let (out, text) = calibrate(&path);
    assert_refused(&text, &out, "20 no_peak");
}

#[test]
fn a_peak_outside_the_search_range_is_refused_with_its_reason() {
    let late = bump(45.0);
    let (_dir, path) = wide_file(20, |_, a| late(a));
    let (out, text) = calibrate(&path);
    assert_refused(&text, &out, "20 peak_at_search_edge");
}

#[test]
fn too_few_estimates_are_refused() {
    // Five good cycles and fifteen flat ones: fewer than the calibration needs.
    let good = bump(-0.5);
    let (_dir, path) = wide_file(20, |c, a| if c < 5 { good(a) } else { 1.0 });
    let (out, text) = calibrate(&path);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(text.contains("15 no_peak"), "{text}");
    assert!(text.contains("at least 10 are needed"), "{text}");
    assert!(!text.contains("offset_deg = ["), "{text}");
}

/// `calibrate-tdc --method model-fit` on the demo rig's simulator, with `extra` arguments.
fn demo_model_fit(extra: &[&str]) -> Output {
    let mut args = vec![
        "calibrate-tdc",
        "--config",
        "config/demo.toml",
        "--method",
        "model-fit",
        "--set",
        "tdc.offset_deg=0",
    ];
    args.extend_from_slice(extra);
    frictiond(&args)
}

#[test]
fn model_fit_prints_the_offset_the_implied_loss_angle_and_their_uncertainty() {
    let out = demo_model_fit(&["--cycles", "40"]);
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(text.matches("loss angle +").count(), 4, "{text}");
    assert_eq!(text.matches(" U ").count(), 8, "{text}");
    assert!(text.contains("offset_deg = ["), "{text}");
    let loss: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("loss_angle_deg = "))
        .unwrap_or_else(|| panic!("no loss angle line in {text}"))
        .parse()
        .unwrap();
    // The demo rig's loss angle at 2000 rpm is about 0.5 deg.
    assert!((0.3..0.8).contains(&loss), "{loss}");
}

#[test]
fn a_model_fit_beyond_its_bound_is_refused_and_says_why() {
    // Five times the demo's heat transfer puts the implied loss angle near 1.2 deg, where the
    // stated U exceeds the 0.3 deg the model fit is checked to.
    let out = demo_model_fit(&["--set", "sim.heat_transfer_factor=5", "--cycles", "20"]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(out.status.code(), Some(1), "{text}");
    // The estimate and its U are shown, the calibration is not given.
    assert_eq!(text.matches("no calibration: U 0.").count(), 4, "{text}");
    assert!(
        text.contains("is above the 0.3 deg the model fit is checked to"),
        "{text}"
    );
    assert!(text.contains("use a TDC probe"), "{text}");
    assert!(!text.contains("offset_deg = ["), "{text}");
}
