//! The core on hand-made streams with a 1 kHz slow torque: gaps, a channel that stops, and the
//! adapter's hardware timestamps.
//!
//! One cylinder, 720 ppr with two edges a pulse, 2000 rpm: cycle `c`'s window (recorded
//! -360 to 360 deg) spans [30 + 60 c, 90 + 60 c) ms. The torque pulsates (-12 N m mean, 5 N m
//! at 4 periods a cycle) and each sample is the mean over its 1 ms, as a measuring amplifier
//! sends it.

use std::f64::consts::PI;
use std::path::Path;

use super::common::core_results;
use frictiond::config::{Config, DbcSource};
use frictiond::record::{
    mark, CanFrame, EncoderBlock, Record, SampleBlock, SampleClock, ScalarSample,
};
use frictiond::result::{CycleResult, Flag, IntervalSource};

const TOML: &str = r#"
[engine]
cylinders = 1
bore_mm = 86.0
stroke_mm = 86.0
conrod_mm = 145.0
compression_ratio = 16.5

[encoder]
ppr = 720

[[channels]]
name = "p_cyl1"
kind = "cylinder_pressure"
cylinder = 1
unit = "bar"

[[channels]]
name = "torque"
kind = "torque"
unit = "nm"

[friction]
torque_channel = "torque"
"#;

/// A flange torque message with a 1 ms `GenMsgCycleTime`, 0.001 N m a bit.
const DBC: &str = r#"VERSION ""

NS_ :
    BA_DEF_
    BA_
    BA_DEF_DEF_

BS_:

BU_: RIG

BO_ 256 FLANGE_TORQUE: 4 RIG
 SG_ Torque : 0|32@1- (0.001,0) [-5000|5000] "N m" RIG

BA_DEF_ BO_ "GenMsgCycleTime" INT 0 3600000;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 256 1;
"#;

const STEP_DEG: f64 = 0.5;
const RPM: f64 = 2000.0;
const PERIOD_NS: i64 = 1_000_000;
const CYCLES: u64 = 8;

fn config() -> Config {
    Config::from_toml_str(TOML, Path::new("test.toml"), &[]).unwrap()
}

fn config_with_dbc() -> Config {
    let dbc = [DbcSource {
        name: "t.dbc".into(),
        origin: "t.dbc".into(),
        text: DBC.into(),
    }];
    let sets = [
        "can.dbc_files=[\"t.dbc\"]".to_string(),
        "can.signals=[{message=\"FLANGE_TORQUE\", signal=\"Torque\", channel=\"torque\"}]"
            .to_string(),
    ];
    Config::from_toml_str_with_dbc(TOML, Path::new("test.toml"), &sets, &dbc).unwrap()
}

fn edge_time(e: u64) -> i64 {
    (e as f64 * STEP_DEG / 360.0 / (RPM / 60.0) * 1e9).round() as i64
}

fn pressure(theta_deg: f64) -> f64 {
    let a = (theta_deg + 360.0).rem_euclid(720.0) - 360.0;
    1.0 + 60.0 * (-(a / 25.0).powi(2)).exp()
}

/// The torque's mean over `(a, b]` (ns).
fn torque_mean(a: i64, b: i64) -> f64 {
    let w = 2.0 * PI / 15e6;
    let (a, b) = (a as f64, b as f64);
    -12.0 + 5.0 * ((w * a).cos() - (w * b).cos()) / (w * (b - a))
}

/// How the torque samples are sent.
#[derive(Clone, Copy, PartialEq)]
enum Send {
    Scalar,
    /// CAN frames whose kernel time is late by a varying delay, with or without the
    /// hardware timestamp.
    Can {
        hw: bool,
        delay_ns: i64,
    },
}

/// The stream: revolutions of encoder edges and pressure, each followed by the torque samples
/// whose time falls in it, except `drop` (sample numbers) and those after `stop_after`.
fn stream(drop: &[i64], stop_after: Option<i64>, send: Send) -> Vec<Record> {
    let total = (CYCLES + 1) * 1440 + 720;
    let mut out = Vec::new();
    let mut k = 1i64;
    for (b, first) in (0..total).step_by(720).enumerate() {
        let edges: Vec<u64> = (first..(first + 720).min(total)).collect();
        let t_ns: Vec<i64> = edges.iter().map(|&e| edge_time(e)).collect();
        let marks = edges
            .iter()
            .map(|&e| {
                (if e % 720 == 0 { mark::INDEX } else { 0 })
                    | (if e % 1440 == 0 { mark::CAM } else { 0 })
            })
            .collect();
        let data: Vec<f32> = edges
            .iter()
            .map(|&e| pressure(-720.0 + e as f64 * STEP_DEG) as f32)
            .collect();
        out.push(Record::Encoder(EncoderBlock {
            first_edge: first,
            t_ns: t_ns.clone(),
            marks,
        }));
        out.push(Record::Samples(SampleBlock {
            seq: b as u64,
            clock: SampleClock::Angle { first_edge: first },
            channels: vec![0],
            samples_per_channel: edges.len(),
            data,
        }));
        // The torque reaches past the last edge so that the last cycle has its next sample.
        let last = t_ns[t_ns.len() - 1]
            + if first + 720 >= total {
                10 * PERIOD_NS
            } else {
                0
            };
        while k * PERIOD_NS <= last {
            let t = k * PERIOD_NS;
            let v = torque_mean(t - PERIOD_NS, t);
            let keep = !drop.contains(&k) && stop_after.is_none_or(|s| k <= s);
            if keep {
                out.push(match send {
                    Send::Scalar => Record::Scalar(ScalarSample {
                        t_ns: t,
                        channel: 1,
                        value: v,
                    }),
                    Send::Can { hw, delay_ns } => {
                        let raw = (v / 0.001).round() as i32;
                        Record::Can(CanFrame {
                            interface: "can0".into(),
                            id: 256,
                            flags: 0,
                            data: raw.to_le_bytes().to_vec(),
                            // A late emitter: every third frame waits.
                            t_ns: t + if k % 3 == 0 { delay_ns } else { 0 },
                            hw_t_ns: hw.then_some(t),
                        })
                    }
                });
            }
            k += 1;
        }
    }
    out
}

fn torque_coverage(r: &CycleResult) -> &frictiond::result::SlowCoverage {
    r.slow.iter().find(|c| c.channel == "torque").unwrap()
}

#[test]
fn a_whole_stream_is_valid_with_gaps_of_one_interval() {
    let out = core_results(&config(), &stream(&[], None, Send::Scalar));
    assert!(out.len() as u64 >= CYCLES, "{} cycles", out.len());
    for r in &out {
        assert!(r.valid, "cycle {}: {:?}", r.cycle, r.flags);
        let c = torque_coverage(r);
        // 60 samples a cycle; one fewer where the window's start lies a rounding after one.
        assert!((59..=60).contains(&c.samples), "cycle {}: {c:?}", r.cycle);
        assert!(c.max_gap_intervals.unwrap() <= 1.0 + 1e-9, "{c:?}");
        assert_eq!(c.interval_source, Some(IntervalSource::Learned));
        assert_eq!(c.nominal_interval_ms, Some(1.0));
        assert!(!c.held && !c.slow_gap);
        assert!(r.fmep_u_bar.unwrap() > 0.0);
    }
}

#[test]
fn a_gap_of_five_intervals_flags_its_cycle() {
    // Samples 238 to 241 lost: 237 to 242 ms is a gap of 5 intervals in cycle 3.
    let whole = core_results(&config(), &stream(&[], None, Send::Scalar));
    let out = core_results(
        &config(),
        &stream(&[238, 239, 240, 241], None, Send::Scalar),
    );
    assert_eq!(out.len(), whole.len());
    for r in &out {
        let c = torque_coverage(r);
        if r.cycle == 3 {
            assert!(!r.valid);
            assert!(r.flags.contains(&Flag::SlowGap), "{:?}", r.flags);
            assert!((c.max_gap_intervals.unwrap() - 5.0).abs() < 1e-9, "{c:?}");
            assert!(c.slow_gap && !c.held);
            assert_eq!(c.samples + 4, torque_coverage(&whole[3]).samples);
        } else {
            assert!(r.valid, "cycle {}: {:?}", r.cycle, r.flags);
        }
    }
}

#[test]
fn a_gap_of_two_intervals_stays_valid_with_a_larger_uncertainty() {
    let whole = core_results(&config(), &stream(&[], None, Send::Scalar));
    let out = core_results(&config(), &stream(&[240], None, Send::Scalar));
    let r = &out[3];
    assert!(r.valid, "{:?}", r.flags);
    let c = torque_coverage(r);
    assert!((c.max_gap_intervals.unwrap() - 2.0).abs() < 1e-9, "{c:?}");
    assert!(!c.slow_gap);
    assert!(
        r.fmep_u_bar.unwrap() > whole[3].fmep_u_bar.unwrap(),
        "{:?} vs {:?}",
        r.fmep_u_bar,
        whole[3].fmep_u_bar
    );
}

#[test]
fn a_channel_that_stops_is_held_and_flagged() {
    // The last sample at 268 ms, in cycle 3's window [210, 270) ms: a gap of 2 intervals
    // at its end, and the value held over it.
    let out = core_results(&config(), &stream(&[], Some(268), Send::Scalar));
    for r in &out {
        let c = torque_coverage(r);
        if r.cycle == 3 {
            assert!(c.max_gap_intervals.unwrap() <= 2.0 + 1e-9, "{c:?}");
        }
        if r.cycle < 3 {
            assert!(r.valid, "cycle {}: {:?}", r.cycle, r.flags);
        } else {
            assert!(!r.valid, "cycle {}", r.cycle);
            assert!(r.flags.contains(&Flag::SlowGap), "{:?}", r.flags);
            assert!(c.held && c.slow_gap, "cycle {}: {c:?}", r.cycle);
            // The held value is still reported, as before; the flag says what it is.
            assert!(r.torque_nm.is_some());
        }
    }
}

#[test]
fn the_hardware_timestamp_is_preferred_over_the_kernel_time() {
    let config = config_with_dbc();
    let late = Send::Can {
        hw: false,
        delay_ns: 700_000,
    };
    let stamped = Send::Can {
        hw: true,
        delay_ns: 700_000,
    };
    let on_time = Send::Can {
        hw: false,
        delay_ns: 0,
    };
    let truth = core_results(&config, &stream(&[], None, on_time));
    let with_hw = core_results(&config, &stream(&[], None, stamped));
    let without = core_results(&config, &stream(&[], None, late));
    assert_eq!(truth.len(), with_hw.len());
    for (a, b) in truth.iter().zip(&with_hw) {
        assert!(a.valid && b.valid, "{:?} {:?}", a.flags, b.flags);
        assert_eq!(a.torque_nm, b.torque_nm, "cycle {}", a.cycle);
        assert_eq!(
            torque_coverage(b).interval_source,
            Some(IntervalSource::Dbc)
        );
    }
    // Without the hardware time the late frames move the samples (and the mean).
    assert!(truth
        .iter()
        .zip(&without)
        .any(|(a, b)| a.torque_nm != b.torque_nm));
}
