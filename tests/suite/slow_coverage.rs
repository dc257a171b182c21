//! The slow-channel coverage and the per-cycle FMEP uncertainty against the simulator's truth:
//! the demo rig with its 1 kHz flange torque as slow samples, in process.
//!
//! The truth's torque is the angle mean of the noise-free flange torque over the nominal
//! edges of cylinder 1's window (the simulator's own integral, not the core's time mean of
//! 1 ms box means), so the comparison sees the core's edge cut, its gaps and the noise.

use std::path::Path;

use super::common::core_results;
use frictiond::config::{Config, DbcSource};
use frictiond::record::Record;
use frictiond::result::{CycleResult, Flag};
use frictiond::sim::{CycleTruth, Simulator};

const DEMO: &str = include_str!("../../config/demo.toml");
const DBC: &str = include_str!("../../config/frictiond.dbc");

fn config(sets: &[&str]) -> Config {
    let dbc = [DbcSource {
        name: "frictiond.dbc".into(),
        origin: "config/frictiond.dbc".into(),
        text: DBC.into(),
    }];
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::from_toml_str_with_dbc(DEMO, Path::new("demo.toml"), &sets, &dbc).unwrap()
}

fn simulate(config: &Config, cycles: usize) -> (Vec<Record>, Vec<CycleTruth>) {
    let mut sim = Simulator::new(&config.core, &config.sim).unwrap();
    let (mut records, mut truths) = (Vec::new(), Vec::new());
    for _ in 0..cycles {
        truths.push(sim.next_cycle(&mut records));
    }
    (records, truths)
}

/// Pairs each result with the truth of the same cycle (by the time of its last edge).
fn paired<'a>(
    results: &'a [CycleResult],
    truths: &'a [CycleTruth],
) -> Vec<(&'a CycleResult, &'a CycleTruth)> {
    results
        .iter()
        .filter_map(|r| {
            let t = truths.iter().find(|t| t.t_end_ns == r.t_end_ns)?;
            Some((r, t))
        })
        .collect()
}

#[test]
fn a_healthy_stream_stays_valid_and_its_uncertainty_covers_the_error() {
    let config = config(&["sim.torque_over_can=true"]);
    let (records, truths) = simulate(&config, 300);
    let out = core_results(&config, &records);
    let pairs = paired(&out, &truths);
    assert!(
        pairs.len() >= 295,
        "{} of {} paired",
        pairs.len(),
        out.len()
    );
    let valid: Vec<_> = pairs.iter().filter(|(r, _)| r.valid).collect();
    let fraction = valid.len() as f64 / pairs.len() as f64;
    let gaps = out
        .iter()
        .filter(|r| r.flags.contains(&Flag::SlowGap))
        .count();
    let errors: Vec<(f64, f64)> = valid
        .iter()
        .map(|(r, t)| {
            (
                (r.fmep_bar.unwrap() - t.fmep_bar).abs(),
                r.fmep_u_bar.unwrap(),
            )
        })
        .collect();
    let covered = errors.iter().filter(|(e, u)| e <= &(2.0 * u)).count();
    let worst = errors.iter().map(|e| e.0).fold(0.0, f64::max);
    let mut us: Vec<f64> = errors.iter().map(|e| e.1).collect();
    us.sort_by(f64::total_cmp);
    let rms = (errors.iter().map(|e| e.0 * e.0).sum::<f64>() / errors.len() as f64).sqrt();
    println!(
        "{} cycles, valid fraction {fraction:.4}, slow_gap {gaps}; |FMEP - truth| rms {rms:.4} bar, \
         worst {worst:.4} bar; fmep_u_bar median {:.4} bar, max {:.4} bar; \
         |error| <= 2 u in {covered} of {} valid cycles",
        pairs.len(),
        us[us.len() / 2],
        us[us.len() - 1],
        errors.len()
    );
    // The first cycle may start before the torque has a sample before it; every other one
    // is backed.
    assert!(fraction >= 0.99, "valid fraction {fraction}");
    assert!(
        gaps <= 1,
        "{gaps} cycles flagged slow_gap on a healthy stream"
    );
    assert!(
        covered as f64 >= 0.95 * errors.len() as f64,
        "2 u covers {covered} of {}",
        errors.len()
    );
    // Not a blanket: the typical stated uncertainty stays within a few times the error.
    assert!(
        us[us.len() / 2] <= 4.0 * rms,
        "median u {} vs rms {rms}",
        us[us.len() / 2]
    );
}

#[test]
fn the_torque_part_of_the_uncertainty_covers_the_torque_error() {
    // Without the TDC term the stated uncertainty is the torque's placement and the flange
    // class: it must cover the cycle-mean torque's error on its own.
    let config = config(&["sim.torque_over_can=true", "tdc.uncertainty_deg=0.0"]);
    let (records, truths) = simulate(&config, 300);
    let out = core_results(&config, &records);
    let nm_per_bar = frictiond::core::friction::fmep_to_torque_nm(
        1.0,
        config.core.engine.displacement_total_m3(),
    );
    let errors: Vec<(f64, f64)> = paired(&out, &truths)
        .iter()
        .filter(|(r, _)| r.valid)
        .map(|(r, t)| {
            let e = (r.torque_nm.unwrap() - t.torque_nm).abs() / nm_per_bar;
            (e, r.fmep_u_bar.unwrap())
        })
        .collect();
    let covered = errors.iter().filter(|(e, u)| e <= &(2.0 * u)).count();
    let rms = (errors.iter().map(|e| e.0 * e.0).sum::<f64>() / errors.len() as f64).sqrt();
    let mut us: Vec<f64> = errors.iter().map(|e| e.1).collect();
    us.sort_by(f64::total_cmp);
    println!(
        "torque error rms {rms:.4} bar; u without TDC median {:.4} bar; |error| <= 2 u in \
         {covered} of {}",
        us[us.len() / 2],
        errors.len()
    );
    assert!(
        covered as f64 >= 0.95 * errors.len() as f64,
        "2 u covers {covered} of {}",
        errors.len()
    );
}

#[test]
fn lost_torque_frames_flag_their_cycles_and_nothing_else() {
    let config = config(&["sim.torque_over_can=true"]);
    let (mut records, truths) = simulate(&config, 60);
    // Drop the torque samples of 8 ms in the middle of the cycle 30's window.
    let t = &truths[30];
    let mid = t.t_end_ns - 30_000_000;
    let torque = config
        .core
        .channels
        .iter()
        .position(|c| c.name == "torque")
        .unwrap() as u16;
    records.retain(|r| match r {
        Record::Scalar(s) => !(s.channel == torque && (mid..mid + 8_000_000).contains(&s.t_ns)),
        _ => true,
    });
    let out = core_results(&config, &records);
    let hit: Vec<&CycleResult> = out
        .iter()
        .filter(|r| r.flags.contains(&Flag::SlowGap))
        .collect();
    assert_eq!(
        hit.len(),
        1,
        "{:?}",
        hit.iter().map(|r| r.cycle).collect::<Vec<_>>()
    );
    let r = hit[0];
    assert_eq!(r.t_end_ns, t.t_end_ns);
    assert!(!r.valid);
    let c = r.slow.iter().find(|c| c.channel == "torque").unwrap();
    assert!(c.slow_gap && c.max_gap_intervals.unwrap() >= 8.0, "{c:?}");
    assert!(r.slow.iter().filter(|c| c.slow_gap).count() == 1);
}
