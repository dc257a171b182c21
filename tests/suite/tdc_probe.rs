//! The TDC probe method (`tdc.method = "probe"`) against the simulator's truth.
//!
//! The simulated rig (config/demo.toml) gets a capacitive TDC probe in one cylinder; its signal
//! is the simulator's own slider-crank piston position through a 1/(gap + stray) capacitance,
//! with noise and a calibration-sheet offset. The core never sees that model: it finds the
//! signal's axis of symmetry. Every number is compared with the encoder offset the simulator
//! applied.

use std::path::Path;

use frictiond::config::{Config, LoadError};
use frictiond::core::Core;
use frictiond::result::{CycleResult, Flag};
use frictiond::sim::Simulator;

const DEMO: &str = include_str!("../../config/demo.toml");

/// The simulated encoder's error (deg): the truth of every cylinder's `tdc_offset_deg`.
const ENCODER_OFFSET: f64 = 0.93;
/// The simulated probe's sheet offset (deg).
const PROBE_OFFSET: f64 = 0.15;
/// The accuracy the method must reach (deg).
const LIMIT_DEG: f64 = 0.02;

/// The demo config with a probe channel in `cylinder`.
fn text_with_probe(cylinder: u32) -> String {
    let channel = format!(
        "[[channels]]\nname = \"tdc_probe\"\nkind = \"tdc_probe\"\ncylinder = {cylinder}\nunit = \"v\"\n\n[filter.pressure]"
    );
    let text = DEMO.replacen("[filter.pressure]", &channel, 1);
    assert_ne!(text, DEMO);
    text
}

fn config(text: &str, sets: &[String]) -> Result<Config, LoadError> {
    let mut all = vec![
        format!("sim.encoder_offset_deg={ENCODER_OFFSET}"),
        format!("sim.tdc_probe_offset_deg={PROBE_OFFSET}"),
        "sim.torque_over_can=false".to_string(),
        "tdc.method=\"probe\"".to_string(),
        format!("tdc.probe_offset_deg={PROBE_OFFSET}"),
        "tdc.offset_deg=0.0".to_string(),
    ];
    all.extend_from_slice(sets);
    Config::from_toml_str(text, Path::new("demo.toml"), &all)
}

fn run(config: &Config, cycles: u64) -> Vec<CycleResult> {
    let mut sim = Simulator::new(&config.core, &config.sim).unwrap();
    let mut core = Core::new(&config.core).unwrap();
    let mut results = Vec::new();
    let mut records = Vec::new();
    for _ in 0..cycles {
        records.clear();
        let t = sim.next_cycle(&mut records);
        assert_eq!(t.tdc_offset_deg, ENCODER_OFFSET);
        for r in &records {
            core.push(r, &mut results);
        }
    }
    core.finish(&mut results);
    assert!(
        results.len() as u64 >= cycles - 2,
        "{} results",
        results.len()
    );
    results
}

/// The largest error of every cylinder's offset over the calibrated cycles, and the last
/// cycle's per-cycle standard deviation of cylinder 1's estimates.
fn worst_error(results: &[CycleResult], truth: impl Fn(u32) -> f64) -> (f64, f64) {
    let mut worst: f64 = 0.0;
    let mut calibrated = 0;
    for r in results {
        for c in &r.cylinders {
            if c.flags.contains(&Flag::TdcUncalibrated) {
                continue;
            }
            calibrated += 1;
            worst = worst.max((c.tdc_offset_deg - truth(c.cylinder)).abs());
        }
    }
    assert!(
        calibrated >= (results.len() - 10) * 4,
        "{calibrated} calibrated cylinder cycles of {}",
        results.len()
    );
    let last = results.last().unwrap();
    (worst, last.cylinders[0].tdc_offset_std_deg)
}

#[test]
fn probe_tdc_is_within_0_02_deg_over_speeds_noise_and_pin_offset() {
    let text = text_with_probe(1);
    let cases: &[(&str, &[&str])] = &[
        ("2000 rpm", &[]),
        ("1000 rpm", &["sim.speed_rpm=1000.0"]),
        ("4000 rpm", &["sim.speed_rpm=4000.0"]),
        ("2000 rpm, probe noise x4", &["sim.tdc_probe_noise_v=0.02"]),
        ("2000 rpm, pin offset 1.5 mm", &["engine.pin_offset_mm=1.5"]),
        ("2000 rpm, noise-free", &["sim.noise=false"]),
        ("2000 rpm, 0.2 deg encoder", &["encoder.ppr=1800"]),
        ("2000 rpm, time-based sampling", &["sim.sampling=\"time\""]),
    ];
    println!("case | worst |error| of every cylinder (deg) | per-cycle std of cylinder 1 (deg)");
    for (name, sets) in cases {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let cfg = config(&text, &sets).unwrap();
        let results = run(&cfg, 60);
        let (worst, std) = worst_error(&results, |_| ENCODER_OFFSET);
        println!("{name} | {worst:.4} | {std:.4}");
        assert!(worst <= LIMIT_DEG, "{name}: worst error {worst} deg");
        assert!(
            std > 0.0 || name.contains("noise-free"),
            "{name}: std {std}"
        );
    }
}

#[test]
fn cylinders_without_a_probe_follow_it_with_their_static_differences() {
    // The probe sits in cylinder 3; cylinder 2's static offset says its throw lies 0.1 deg
    // from the others, which the probe's common encoder offset keeps.
    let text = text_with_probe(3);
    let cfg = config(&text, &["tdc.offset_deg=[0.0, 0.1, 0.0, 0.0]".to_string()]).unwrap();
    let results = run(&cfg, 40);
    let (worst, _) = worst_error(&results, |k| {
        ENCODER_OFFSET + if k == 2 { 0.1 } else { 0.0 }
    });
    assert!(worst <= LIMIT_DEG, "worst error {worst} deg");
    let last = results.last().unwrap();
    let d = last.cylinders[1].tdc_offset_deg - last.cylinders[2].tdc_offset_deg;
    assert!((d - 0.1).abs() < 1e-12, "{d}");
    assert_eq!(
        last.cylinders[0].tdc_offset_deg,
        last.cylinders[2].tdc_offset_deg
    );
}

#[test]
fn the_sheet_offset_is_added_to_the_probe_tdc() {
    // A sheet read with the wrong sign misses by twice the offset, in the direction the
    // convention theta_true = theta_recorded + tdc_offset_deg gives.
    let text = text_with_probe(1);
    let cfg = config(&text, &[format!("tdc.probe_offset_deg={}", -PROBE_OFFSET)]).unwrap();
    let results = run(&cfg, 30);
    let got = results.last().unwrap().cylinders[0].tdc_offset_deg;
    let expected = ENCODER_OFFSET + 2.0 * PROBE_OFFSET;
    assert!((got - expected).abs() < LIMIT_DEG, "{got} vs {expected}");
}

#[test]
fn no_signal_leaves_the_cycles_uncalibrated() {
    // Without pistons the probe reads its base level: no cycle gives an estimate, and every
    // cylinder keeps the static offset, flagged.
    let text = text_with_probe(1);
    let cfg = config(&text, &["sim.stage=\"no_pistons\"".to_string()]).unwrap();
    let results = run(&cfg, 20);
    for r in &results {
        assert!(!r.valid);
        for c in &r.cylinders {
            assert!(c.flags.contains(&Flag::TdcUncalibrated), "{c:?}");
            assert_eq!(c.tdc_offset_deg, 0.0);
        }
    }
}

#[test]
fn probe_method_without_a_probe_channel_names_the_key() {
    let err = config(DEMO, &[]).unwrap_err();
    let LoadError::Invalid { problems, .. } = &err else {
        panic!("expected an invalid config: {err}");
    };
    let p = problems
        .0
        .iter()
        .find(|p| p.key == "tdc.method")
        .unwrap_or_else(|| panic!("no tdc.method problem in {err}"));
    assert!(p.message.contains("tdc_probe"), "{}", p.message);
    let text = err.to_string();
    assert!(text.contains("tdc.method"), "{text}");
}

#[test]
fn probe_channel_needs_a_cylinder_and_one_per_cylinder() {
    let text = text_with_probe(1).replacen("cylinder = 1\nunit = \"v\"", "unit = \"v\"", 1);
    let err = config(&text, &[]).unwrap_err().to_string();
    assert!(err.contains("channels[12].cylinder"), "{err}");
    assert!(err.contains("tdc_probe channel needs a cylinder"), "{err}");
    let twice = text_with_probe(2).replacen(
        "[filter.pressure]",
        "[[channels]]\nname = \"tdc_probe_b\"\nkind = \"tdc_probe\"\ncylinder = 2\nunit = \"v\"\n\n[filter.pressure]",
        1,
    );
    let err = config(&twice, &[]).unwrap_err().to_string();
    assert!(err.contains("cylinder 2 has 2 tdc_probe channels"), "{err}");
    let err = config(
        &text_with_probe(1),
        &["tdc.probe_offset_deg=9.0".to_string()],
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("tdc.probe_offset_deg"), "{err}");
}
