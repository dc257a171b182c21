//! The core on hand-made record streams: encoder faults, phase, resampling and bad samples.
//!
//! The trace is a smooth motored-like pressure p(theta) = 1 + 60 exp(-(theta/25)^2) bar on a
//! one-cylinder engine, 720 ppr, at 2000 rpm, so every cycle has the same known IMEP.

use std::path::Path;

use super::common::core_results;
use frictiond::config::Config;
use frictiond::core::kinematics::Geometry;
use frictiond::core::Core;
use frictiond::record::{mark, EncoderBlock, Record, SampleBlock, SampleClock, ScalarSample};
use frictiond::result::{CycleResult, Flag};

const CONFIG: &str = r#"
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
range = [-5.0, 200.0]

[[channels]]
name = "torque"
kind = "torque"
unit = "nm"

[[channels]]
name = "oil_supply"
kind = "temperature"
unit = "c"

[friction]
torque_channel = "torque"
"#;

fn config(sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::from_toml_str(CONFIG, Path::new("test.toml"), &sets).unwrap()
}

fn pressure(theta_deg: f64) -> f64 {
    // Periodic in 720 deg, centred on firing TDC.
    let a = (theta_deg + 360.0).rem_euclid(720.0) - 360.0;
    1.0 + 60.0 * (-(a / 25.0).powi(2)).exp()
}

const STEP: f64 = 0.5;
const RPM: f64 = 2000.0;
const TORQUE: f64 = -12.0;

fn edge_time(e: u64) -> i64 {
    (e as f64 * STEP / 360.0 / (RPM / 60.0) * 1e9).round() as i64
}

/// Options of the generated stream.
#[derive(Default, Clone)]
struct Gen {
    cycles: usize,
    /// Global edge positions (before removal) to drop.
    drop_edges: Vec<u64>,
    /// Global edge positions after which a spurious extra edge appears.
    extra_edges: Vec<u64>,
    /// (edge, value) samples to overwrite.
    poke: Vec<(u64, f32)>,
    no_cam: bool,
    time_based: bool,
    no_torque: bool,
}

/// Records for `cycles` engine cycles after one lead-in revolution, in blocks of one revolution.
fn generate(g: &Gen) -> Vec<Record> {
    let total = (g.cycles as u64 + 1) * 1440 + 720;
    // Recorded angle of position i: -720 + i * step (index at every 360, cam at every 720).
    let mut pos: Vec<u64> = Vec::new();
    for i in 0..total {
        if g.drop_edges.contains(&i) {
            continue;
        }
        pos.push(i);
        if g.extra_edges.contains(&i) {
            pos.push(u64::MAX - i); // marker for a spurious edge
        }
    }
    let mut out = Vec::new();
    let mut seq = 0;
    for (b, chunk) in pos.chunks(720).enumerate() {
        let first_edge = (b * 720) as u64;
        let mut t_ns = Vec::new();
        let mut marks = Vec::new();
        let mut p = Vec::new();
        for &i in chunk {
            let (t, m, angle) = if i > u64::MAX / 2 {
                let real = u64::MAX - i;
                (edge_time(real) + 1000, 0, -720.0 + real as f64 * STEP)
            } else {
                let angle = -720.0 + i as f64 * STEP;
                let mut m = 0;
                if i % 720 == 0 {
                    m |= mark::INDEX;
                }
                if i % 1440 == 0 && !g.no_cam {
                    m |= mark::CAM;
                }
                (edge_time(i), m, angle)
            };
            t_ns.push(t);
            marks.push(m);
            let mut v = pressure(angle) as f32;
            if let Some(&(_, pv)) = g.poke.iter().find(|(e, _)| *e == i) {
                v = pv;
            }
            p.push(v);
        }
        let n = chunk.len();
        out.push(Record::Encoder(EncoderBlock {
            first_edge,
            t_ns: t_ns.clone(),
            marks,
        }));
        if g.time_based {
            // 50 kHz samples over the span of this block's edges (plus a little).
            let dt = 20_000i64;
            let t0 = (t_ns[0] / dt) * dt;
            let t1 = t_ns[n - 1] + 2 * dt;
            let mut data = Vec::new();
            let mut t = t0;
            while t < t1 {
                // True angle at time t for the undisturbed encoder.
                let e = t as f64 * 1e-9 * RPM / 60.0 * 360.0 / STEP;
                data.push(pressure(-720.0 + e * STEP) as f32);
                t += dt;
            }
            let m = data.len();
            out.push(Record::Samples(SampleBlock {
                seq: b as u64,
                clock: SampleClock::Time {
                    t0_ns: t0,
                    dt_ns: dt,
                },
                channels: vec![0],
                samples_per_channel: m,
                data,
            }));
            seq += 1;
            if !g.no_torque {
                let mut d = vec![TORQUE as f32; n];
                d.truncate(n);
                out.push(Record::Samples(SampleBlock {
                    seq: b as u64,
                    clock: SampleClock::Angle { first_edge },
                    channels: vec![1],
                    samples_per_channel: n,
                    data: d,
                }));
                seq += 1;
            }
        } else {
            let mut channels = vec![0u16];
            let mut data = p;
            if !g.no_torque {
                channels.push(1);
                data.extend(std::iter::repeat_n(TORQUE as f32, n));
            }
            out.push(Record::Samples(SampleBlock {
                seq,
                clock: SampleClock::Angle { first_edge },
                channels,
                samples_per_channel: n,
                data,
            }));
            seq += 1;
        }
        out.push(Record::Scalar(ScalarSample {
            t_ns: t_ns[n - 1],
            channel: 2,
            value: 90.0,
        }));
    }
    out
}

/// IMEPn of the known trace on a fine grid.
fn truth_imep() -> (f64, f64) {
    let g = Geometry::new(86.0, 86.0, 145.0, 0.0, 16.5).unwrap();
    let fine = 0.005;
    let n = (720.0 / fine) as usize;
    let mut net = 0.0;
    let mut gross = 0.0;
    for j in 0..n {
        let a = -360.0 + j as f64 * fine;
        let b = a + fine;
        let w = 0.5 * (pressure(a) + pressure(b)) * (g.volume_m3(b) - g.volume_m3(a));
        net += w;
        if a >= -180.0 - 1e-9 && b <= 180.0 + 1e-9 {
            gross += w;
        }
    }
    (net / g.displacement_m3(), gross / g.displacement_m3())
}

#[test]
fn clean_stream_gives_valid_cycles_with_the_known_imep() {
    let out = core_results(
        &config(&[]),
        &generate(&Gen {
            cycles: 6,
            ..Gen::default()
        }),
    );
    assert!(out.len() >= 6, "{} cycles", out.len());
    let (net, gross) = truth_imep();
    for r in &out {
        assert!(r.valid, "{:?}", r.flags);
        assert!((r.speed_rpm.unwrap() - RPM).abs() < 0.01);
        assert!(
            (r.imep_net_bar.unwrap() - net).abs() < 1e-4,
            "{:?} {net}",
            r.imep_net_bar
        );
        assert!((r.imep_gross_bar.unwrap() - gross).abs() < 1e-4);
        assert!((r.torque_nm.unwrap() - TORQUE).abs() < 1e-9);
        assert!((r.pmax_bar.unwrap() - 61.0).abs() < 1e-3);
        assert!(r.cylinders[0].pmax_deg.unwrap().abs() < 1e-3);
        assert_eq!(r.temperatures_c.get("oil_supply"), Some(&90.0));
    }
    // Cycles are numbered from 0 without gaps.
    for (i, r) in out.iter().enumerate() {
        assert_eq!(r.cycle, i as u64);
    }
}

fn faulty(out: &[CycleResult]) -> Vec<u64> {
    out.iter()
        .filter(|r| r.flags.contains(&Flag::EncoderFault))
        .map(|r| r.cycle)
        .collect()
}

#[test]
fn missing_edge_flags_its_cycle_and_resynchronises() {
    // Position 720 + 1440 * 2 + 100 lies in cycle 2 (cycle k covers positions 720 + 1440 k ..).
    let g = Gen {
        cycles: 6,
        drop_edges: vec![720 + 1440 * 2 + 100],
        ..Gen::default()
    };
    let clean = core_results(
        &config(&[]),
        &generate(&Gen {
            cycles: 6,
            ..Gen::default()
        }),
    );
    let out = core_results(&config(&[]), &generate(&g));
    assert_eq!(out.len(), clean.len());
    assert_eq!(faulty(&out), vec![2]);
    assert!(!out[2].valid);
    // Before and after the fault the numbers are untouched.
    for k in [0, 1, 3, 4, 5] {
        assert!(out[k].valid);
        assert_eq!(out[k].imep_net_bar, clean[k].imep_net_bar);
    }
}

#[test]
fn extra_edge_flags_its_cycle_and_resynchronises() {
    let g = Gen {
        cycles: 6,
        extra_edges: vec![720 + 1440 * 3 + 900],
        ..Gen::default()
    };
    let out = core_results(&config(&[]), &generate(&g));
    assert_eq!(faulty(&out), vec![3]);
    assert!(out[4].valid && out[2].valid);
}

#[test]
fn nan_and_infinite_samples_flag_the_cycle_without_numbers() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let g = Gen {
            cycles: 5,
            poke: vec![(720 + 1440 + 333, bad)],
            ..Gen::default()
        };
        let out = core_results(&config(&[]), &generate(&g));
        let r = &out[1];
        assert!(!r.valid);
        assert!(r.flags.contains(&Flag::NonFinite), "{:?}", r.flags);
        assert_eq!(r.imep_net_bar, None);
        assert_eq!(r.fmep_bar, None);
        assert!(out[0].valid && out[2].valid && out[3].valid);
        // The JSON still serializes (no NaN in the output).
        serde_json::to_string(r).unwrap();
    }
}

#[test]
fn out_of_range_sample_flags_the_cycle() {
    let g = Gen {
        cycles: 4,
        poke: vec![(720 + 1440 * 2 + 10, 900.0)],
        ..Gen::default()
    };
    let out = core_results(&config(&[]), &generate(&g));
    assert!(
        out[2].flags.contains(&Flag::OutOfRange),
        "{:?}",
        out[2].flags
    );
    assert!(!out[2].valid && out[1].valid);
}

#[test]
fn phase_from_the_pressure_trace_equals_phase_from_the_cam() {
    let cam = core_results(
        &config(&[]),
        &generate(&Gen {
            cycles: 5,
            ..Gen::default()
        }),
    );
    let g = Gen {
        cycles: 5,
        no_cam: true,
        ..Gen::default()
    };
    let pressure = core_results(&config(&["encoder.phase=\"pressure\""]), &generate(&g));
    assert!(pressure.len() >= 4);
    for r in &pressure {
        assert!(r.valid);
        assert!(r.cylinders[0].pmax_deg.unwrap().abs() < 1e-3);
        assert!((r.imep_net_bar.unwrap() - cam[0].imep_net_bar.unwrap()).abs() < 1e-12);
    }
}

#[test]
fn time_based_samples_are_resampled_to_angle() {
    let g = Gen {
        cycles: 5,
        time_based: true,
        ..Gen::default()
    };
    let out = core_results(&config(&[]), &generate(&g));
    let (net, _) = truth_imep();
    assert!(out.len() >= 4);
    for r in &out {
        assert!(r.valid, "{:?}", r.flags);
        // 50 kHz at 2000 rpm is 0.24 deg per sample; linear interpolation costs a little.
        assert!(
            (r.imep_net_bar.unwrap() - net).abs() < 5e-3,
            "{:?}",
            r.imep_net_bar
        );
    }
}

#[test]
fn missing_torque_gives_null_brake_values() {
    let g = Gen {
        cycles: 3,
        no_torque: true,
        ..Gen::default()
    };
    let out = core_results(&config(&[]), &generate(&g));
    for r in &out {
        assert!(r.flags.contains(&Flag::TorqueMissing));
        assert_eq!(r.bmep_bar, None);
        assert_eq!(r.fmep_bar, None);
        assert!(r.imep_net_bar.is_some());
        let json = serde_json::to_value(r).unwrap();
        assert!(json["fmep_bar"].is_null());
    }
}

#[test]
fn malformed_blocks_are_counted_not_fatal() {
    let mut records = generate(&Gen {
        cycles: 3,
        ..Gen::default()
    });
    records.insert(
        3,
        Record::Samples(SampleBlock {
            seq: 99,
            clock: SampleClock::Angle { first_edge: 0 },
            channels: vec![0, 77],
            samples_per_channel: 10,
            data: vec![1.0; 7],
        }),
    );
    records.insert(
        5,
        Record::Encoder(EncoderBlock {
            first_edge: 5,
            t_ns: vec![1, 2, 3],
            marks: vec![0],
        }),
    );
    records.insert(
        6,
        Record::Scalar(ScalarSample {
            t_ns: 0,
            channel: 999,
            value: 1.0,
        }),
    );
    let config = config(&[]);
    let mut core = Core::new(&config.core).unwrap();
    let mut out = Vec::new();
    for r in &records {
        core.push(r, &mut out);
    }
    core.finish(&mut out);
    let c = core.counters();
    assert_eq!(c.angle.malformed_blocks, 2);
    assert_eq!(c.scalars_unknown_channel, 1);
    assert!(out.iter().filter(|r| r.valid).count() >= 2);
}

#[test]
fn frozen_encoder_time_flags_speed_and_does_not_panic() {
    let mut records = generate(&Gen {
        cycles: 3,
        ..Gen::default()
    });
    for r in &mut records {
        if let Record::Encoder(b) = r {
            for t in &mut b.t_ns {
                *t = 7;
            }
        }
    }
    let out = core_results(&config(&[]), &records);
    assert!(!out.is_empty());
    for r in &out {
        assert!(!r.valid);
        assert!(r.flags.contains(&Flag::SpeedLow));
        assert_eq!(r.speed_rpm, None);
        serde_json::to_string(r).unwrap();
    }
}

#[test]
fn arbitrary_garbage_never_panics() {
    // A deterministic stream of odd records: overlapping, reversed, empty, huge edge numbers.
    let config = config(&["encoder.phase=\"pressure\""]);
    let mut core = Core::new(&config.core).unwrap();
    let mut out = Vec::new();
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    for _ in 0..3000 {
        let r = match next() % 3 {
            0 => {
                let n = (next() % 800) as usize;
                Record::Encoder(EncoderBlock {
                    first_edge: next() % 5000,
                    t_ns: (0..n).map(|_| (next() % 1_000_000) as i64).collect(),
                    marks: (0..n).map(|_| (next() % 4) as u8).collect(),
                })
            }
            1 => {
                let n = (next() % 800) as usize;
                Record::Samples(SampleBlock {
                    seq: next() % 10,
                    clock: if next() % 2 == 0 {
                        SampleClock::Angle {
                            first_edge: next() % 5000,
                        }
                    } else {
                        SampleClock::Time {
                            t0_ns: (next() % 1000) as i64 - 500,
                            dt_ns: (next() % 5) as i64 - 1,
                        }
                    },
                    channels: vec![(next() % 3) as u16],
                    samples_per_channel: n,
                    data: (0..n).map(|_| (next() % 200) as f32 - 20.0).collect(),
                })
            }
            _ => Record::Scalar(ScalarSample {
                t_ns: (next() % 1_000_000) as i64,
                channel: (next() % 4) as u16,
                value: f64::from_bits(next()),
            }),
        };
        core.push(&r, &mut out);
    }
    core.finish(&mut out);
    for r in &out {
        serde_json::to_string(r).unwrap();
    }
}

#[test]
fn a_cutoff_in_hz_is_redesigned_when_the_speed_moves() {
    let mut records = generate(&Gen {
        cycles: 8,
        ..Gen::default()
    });
    // From position 720 + 4 * 1440 on, the engine runs 5 % faster.
    let t_switch = edge_time(720 + 4 * 1440);
    let speed_up = |t: i64| {
        if t > t_switch {
            t_switch + ((t - t_switch) as f64 / 1.05).round() as i64
        } else {
            t
        }
    };
    for r in &mut records {
        match r {
            Record::Encoder(b) => b.t_ns.iter_mut().for_each(|t| *t = speed_up(*t)),
            Record::Scalar(s) => s.t_ns = speed_up(s.t_ns),
            Record::Samples(_) | Record::Can(_) | Record::Event(_) => {}
        }
    }
    let config = config(&[
        "filter.pressure.order=4",
        "filter.pressure.cutoff_hz=3000.0",
        "filter.pressure.redesign_tolerance_pct=1.0",
    ]);
    let mut core = Core::new(&config.core).unwrap();
    let mut out = Vec::new();
    for r in &records {
        core.push(r, &mut out);
    }
    core.finish(&mut out);
    assert_eq!(core.counters().filter_redesigns, 2);
    let (net, _) = truth_imep();
    for r in &out {
        assert!(r.valid, "{:?}", r.flags);
        assert!((r.imep_net_bar.unwrap() - net).abs() < 2e-3);
    }
    assert!((out[1].speed_rpm.unwrap() - 2000.0).abs() < 0.1);
    assert!((out[6].speed_rpm.unwrap() - 2100.0).abs() < 0.1);
    // Engine orders do not depend on speed: one design for the whole run.
    let config = config_orders();
    let mut core = Core::new(&config.core).unwrap();
    for r in &records {
        core.push(r, &mut out);
    }
    assert_eq!(core.counters().filter_redesigns, 1);
}

fn config_orders() -> Config {
    config(&[
        "filter.pressure.order=4",
        "filter.pressure.cutoff_orders=90.0",
    ])
}

#[test]
fn a_lost_block_breaks_no_phase() {
    // Drop the encoder and sample blocks of one revolution (position 720 + 1440 * 2 onwards):
    // the publisher's edge numbers jump by 720. The cycles around the gap are flagged; the
    // later ones keep the right phase (pmax at TDC, the known IMEP).
    for lost_revs in [1usize, 2] {
        let records = generate(&Gen {
            cycles: 8,
            ..Gen::default()
        });
        let first_lost = 1 + 2 * 2 + 1; // the block index of the revolution to drop
        let lost: Vec<u64> = (0..lost_revs as u64)
            .map(|k| (first_lost as u64 + k) * 720)
            .collect();
        let kept: Vec<Record> = records
            .into_iter()
            .filter(|r| match r {
                Record::Encoder(b) => !lost.contains(&b.first_edge),
                Record::Samples(b) => match b.clock {
                    SampleClock::Angle { first_edge } => !lost.contains(&first_edge),
                    SampleClock::Time { .. } => true,
                },
                _ => true,
            })
            .collect();
        let out = core_results(&config(&[]), &kept);
        let (net, _) = truth_imep();
        let valid: Vec<&CycleResult> = out.iter().filter(|r| r.valid).collect();
        assert!(out.iter().any(|r| r.flags.contains(&Flag::SequenceGap)));
        assert!(
            valid.len() >= 4,
            "{lost_revs}: {} valid of {}",
            valid.len(),
            out.len()
        );
        for r in valid {
            assert!(
                r.cylinders[0].pmax_deg.unwrap().abs() < 1e-3,
                "{lost_revs} lost: cycle {} pmax at {:?}",
                r.cycle,
                r.cylinders[0].pmax_deg
            );
            assert!((r.imep_net_bar.unwrap() - net).abs() < 1e-4);
        }
    }
}

#[test]
fn a_dead_index_pulse_holds_no_memory_and_recovers() {
    // Strip the index marks from ten revolutions after the start: the core drops what it cannot
    // place, counts it, and evaluates the cycles after the index returns.
    let mut records = generate(&Gen {
        cycles: 12,
        ..Gen::default()
    });
    for r in &mut records {
        if let Record::Encoder(b) = r {
            if (4 * 720..14 * 720).contains(&b.first_edge) {
                b.marks.iter_mut().for_each(|m| *m &= !mark::INDEX);
            }
        }
    }
    let config = config(&[]);
    let mut core = Core::new(&config.core).unwrap();
    let mut out = Vec::new();
    for r in &records {
        core.push(r, &mut out);
    }
    core.finish(&mut out);
    let (net, _) = truth_imep();
    assert!(core.counters().angle.missing_index >= 1);
    let valid: Vec<&CycleResult> = out.iter().filter(|r| r.valid).collect();
    assert!(valid.len() >= 3, "{} valid", valid.len());
    for r in valid {
        assert!(r.cylinders[0].pmax_deg.unwrap().abs() < 1e-3);
        assert!((r.imep_net_bar.unwrap() - net).abs() < 1e-4);
    }
}
