//! CAN in the core: the DBC text travels with the config, frames decode in the core's first
//! stage, bad frames are counted and noticed, the simulated rig over CAN gives the scalar
//! path's results within the DBC's quantization, and the scalar watermark makes the results
//! independent of how slow samples interleave with sample blocks.

use std::f64::consts::PI;
use std::path::Path;

use frictiond::can_codec::error_class::CanErrorKind;
use frictiond::config::{Config, DbcSource};
use frictiond::core::{Core, Counters, Notice};
use frictiond::record::{can_flag, CanFrame, Record};
use frictiond::result::{CycleResult, Flag};
use frictiond::sim::can_out::ScalarToCan;
use frictiond::sim::Simulator;

const DEMO: &str = include_str!("../../config/demo.toml");
const DBC: &str = include_str!("../../config/frictiond.dbc");

fn dbc() -> Vec<DbcSource> {
    vec![DbcSource {
        name: "frictiond.dbc".into(),
        origin: "config/frictiond.dbc".into(),
        text: DBC.into(),
    }]
}

/// The simulated flange sends its torque over CAN (the demo's flange is on the fast DAQ).
const OVER_CAN: &str = "sim.torque_over_can=true";

fn config(sets: &[&str]) -> Config {
    let sets: Vec<String> = [OVER_CAN]
        .iter()
        .chain(sets)
        .map(|s| s.to_string())
        .collect();
    Config::from_toml_str_with_dbc(DEMO, Path::new("demo.toml"), &sets, &dbc()).unwrap()
}

/// The simulated rig's records of `cycles` cycles (slow channels as scalar samples).
fn sim_records(config: &Config, cycles: usize) -> Vec<Record> {
    let mut sim = Simulator::new(&config.core, &config.sim).unwrap();
    let mut out = Vec::new();
    for _ in 0..cycles {
        sim.next_cycle(&mut out);
    }
    out
}

fn run(config: &Config, records: &[Record]) -> (Vec<CycleResult>, Counters, Vec<Notice>) {
    let mut core = Core::new(&config.core).unwrap();
    let mut out = Vec::new();
    let mut notices = Vec::new();
    for r in records {
        core.push(r, &mut out);
        notices.extend(core.drain_notices());
    }
    core.finish(&mut out);
    notices.extend(core.drain_notices());
    (out, core.counters(), notices)
}

fn json(results: &[CycleResult]) -> Vec<String> {
    results
        .iter()
        .map(|r| serde_json::to_string(r).unwrap())
        .collect()
}

fn to_can(config: &Config, records: &[Record]) -> Vec<Record> {
    let mut c = ScalarToCan::new(config.core.signal_map.as_deref().unwrap());
    let mut v = records.to_vec();
    c.convert_records(&mut v, "vcan0");
    v
}

/// The time of a slow record (a scalar sample or a CAN frame) and its channel key.
fn slow_of(r: &Record) -> Option<(i64, u32)> {
    match r {
        Record::Scalar(s) => Some((s.t_ns, u32::from(s.channel))),
        Record::Can(f) => Some((f.t_ns, 0x1_0000 | f.id)),
        _ => None,
    }
}

/// Moves every slow record later in the sequence, past the encoder blocks whose first edge
/// time is at most its time plus a delay of 0 to `max_delay_ns` (a pseudo-random jitter,
/// kept monotone per channel, as frames of one identifier arrive in order). Returns the new
/// order and how many slow records moved past at least one block.
fn delay_slow(records: &[Record], max_delay_ns: i64) -> (Vec<Record>, usize) {
    let mut x: u64 = 0x2545_F491_4F6C_DD1D;
    let mut deadline_of = std::collections::BTreeMap::<u32, i64>::new();
    // For every record, the index of the record it is placed before (records.len(): at the
    // end); blocks stay in place.
    let mut target = vec![0usize; records.len()];
    let block_times: Vec<(usize, i64)> = records
        .iter()
        .enumerate()
        .filter_map(|(i, r)| match r {
            Record::Encoder(b) => b.t_ns.first().map(|&t| (i, t)),
            _ => None,
        })
        .collect();
    let mut moved = 0;
    for (i, r) in records.iter().enumerate() {
        let Some((t, key)) = slow_of(r) else {
            target[i] = i;
            continue;
        };
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let jitter = (x % (max_delay_ns as u64 + 1)) as i64;
        let d = deadline_of.entry(key).or_insert(i64::MIN);
        *d = (*d).max(t + jitter);
        let deadline = *d;
        let j = block_times
            .iter()
            .find(|&&(bi, bt)| bi > i && bt > deadline)
            .map_or(records.len(), |&(bi, _)| bi);
        if block_times.iter().any(|&(bi, _)| bi > i && bi < j) {
            moved += 1;
        }
        target[i] = j;
    }
    // Slow records go just before their target, in their original order; the others stay.
    let mut out = Vec::with_capacity(records.len());
    let mut waiting: Vec<(usize, usize)> = Vec::new();
    for (i, r) in records.iter().enumerate() {
        if slow_of(r).is_some() {
            waiting.push((target[i], i));
            continue;
        }
        waiting.sort_by_key(|&(t, k)| (t, k));
        while let Some(&(t, k)) = waiting.first() {
            if t > i {
                break;
            }
            out.push(records[k].clone());
            waiting.remove(0);
        }
        out.push(r.clone());
    }
    waiting.sort_by_key(|&(t, k)| (t, k));
    out.extend(waiting.into_iter().map(|(_, k)| records[k].clone()));
    assert_eq!(out.len(), records.len());
    (out, moved)
}

fn assert_same(a: &[String], b: &[String], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: cycle counts");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(x, y, "{what}: cycle {i} differs");
    }
}

#[test]
fn delayed_scalars_give_byte_identical_results() {
    // The scalar path: the config without DBC texts leaves the slow channels as scalars.
    {
        let sets = vec![OVER_CAN.to_string()];
        let config = Config::from_toml_str(DEMO, Path::new("demo.toml"), &sets).unwrap();
        assert!(config.core.signal_map.is_none());
        let records = sim_records(&config, 40);
        let (in_order, _, _) = run(&config, &records);
        assert!(in_order.len() >= 38, "{} cycles", in_order.len());
        assert!(in_order.iter().filter(|r| r.valid).count() >= 30);
        let slow = records.iter().filter(|r| slow_of(r).is_some()).count();
        // The wait holds as long as a delay plus the span of one encoder block (a
        // revolution, 30 ms at 2000 rpm) and the gap to a channel's next sample (up to 100 ms
        // for the 10 Hz temperatures) stays within cycle.scalar_wait_ms (250 ms).
        for delay_ms in [30, 80] {
            let (delayed, moved) = delay_slow(&records, delay_ms * 1_000_000);
            assert!(moved > slow / 3, "{moved} of {slow} moved");
            let (late, counters, _) = run(&config, &delayed);
            assert_same(&json(&in_order), &json(&late), "late scalars");
            // The 10 Hz temperatures often deliver their next sample only after the wait:
            // those cycles are released by the wait running out, with every sample in.
            eprintln!(
                "{delay_ms} ms: {moved} of {slow} scalars moved past a block; {} of {} cycles released by the wait running out",
                counters.scalar_wait_timeouts,
                late.len()
            );
        }

        // Without the wait, the in-order records give the same results, and the 80 ms late
        // ones other results: the check has teeth. (A cycle completes when the revolution
        // holding the end of the last cylinder's window is committed, at the next index
        // pulse: 60 ms of record time after the cycle's end at 2000 rpm, so the 30 ms late
        // scalars are in by then even without the wait.)
        let mut sets = sets.clone();
        sets.push("cycle.scalar_wait_ms=0".into());
        let no_wait = Config::from_toml_str(DEMO, Path::new("demo.toml"), &sets).unwrap();
        let (unheld_in_order, _, _) = run(&no_wait, &records);
        assert_same(
            &json(&unheld_in_order),
            &json(&in_order),
            "in order, no wait",
        );
        let (unheld, _, _) = run(&no_wait, &delay_slow(&records, 80_000_000).0);
        let differ = json(&unheld)
            .iter()
            .zip(json(&in_order))
            .filter(|(a, b)| **a != *b)
            .count();
        eprintln!(
            "80 ms late without the wait: {differ} of {} cycles differ",
            in_order.len()
        );
        assert!(differ > 0);
    }
}

#[test]
fn delayed_can_frames_give_byte_identical_results() {
    let config = config(&[]);
    let frames = to_can(&config, &sim_records(&config, 30));
    let (in_order, c, _) = run(&config, &frames);
    assert!(c.can.decoded > 0);
    let (delayed, moved) = delay_slow(&frames, 30_000_000);
    assert!(moved > 0);
    let (late, _, _) = run(&config, &delayed);
    assert_same(&json(&in_order), &json(&late), "30 ms late CAN frames");
}

#[test]
fn the_rig_over_can_matches_the_scalar_path_within_the_dbc_quantization() {
    let config = config(&[]);
    let records = sim_records(&config, 60);
    let frames = to_can(&config, &records);
    let n_frames = frames
        .iter()
        .filter(|r| matches!(r, Record::Can(_)))
        .count();
    // Every slow sample of the demo config is CAN-mapped: none stays a scalar; oil and
    // coolant temperature of one tick share a TEMPERATURES frame, the two main-bearing shells
    // a TEMP_MUX frame.
    assert!(!frames.iter().any(|r| matches!(r, Record::Scalar(_))));
    let scalars = records
        .iter()
        .filter(|r| matches!(r, Record::Scalar(_)))
        .count();
    let temps = frames
        .iter()
        .filter(|r| matches!(r, Record::Can(f) if f.id == 0x200 || f.id == 0x300))
        .count();
    assert!(temps > 0);
    assert_eq!(n_frames + temps, scalars);

    let (a, _, _) = run(&config, &records);
    let (b, c, notices) = run(&config, &frames);
    assert_eq!(c.can_frames, n_frames as u64);
    assert_eq!(c.can.decoded, n_frames as u64);
    assert_eq!(c.can.samples, scalars as u64);
    let bad = c.can.unknown_id
        + c.can.wrong_length
        + c.can.mux_without_signals
        + c.can.out_of_range
        + c.can.error_frames
        + c.can.rtr
        + c.can.undecoded;
    assert_eq!(bad, 0, "{:?}", c.can);
    assert!(notices.is_empty(), "{notices:?}");

    // Torque: 0.001 N m per bit, rounded to nearest, so each sample and every mean of
    // samples is within half a bit; temperatures 0.01 C per bit, the main-bearing shells 0.1 C,
    // the oil pressure 0.001 bar. BMEP and FMEP are linear in the torque: 4 pi dT / Vd_total.
    let torque_tol = 0.0005 + 1e-9;
    let temp_tol = 0.005 + 1e-9;
    let shell_tol = 0.05 + 1e-9;
    let oil_tol = 0.0005 + 1e-9;
    let vd = config.core.engine.displacement_total_m3();
    let mep_tol = 4.0 * PI * torque_tol / vd * 1e-5;
    assert_eq!(a.len(), b.len());
    let (mut dt_max, mut dtemp_max, mut dmep_max) = (0.0f64, 0.0f64, 0.0f64);
    let (mut dshell_max, mut doil_max) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.cycle, y.cycle);
        assert_eq!(x.valid, y.valid);
        assert_eq!(x.flags, y.flags);
        assert_eq!(x.imep_net_bar, y.imep_net_bar);
        assert_eq!(x.cylinders, y.cylinders);
        let (Some(tx), Some(ty)) = (x.torque_nm, y.torque_nm) else {
            assert_eq!(x.torque_nm, y.torque_nm);
            continue;
        };
        dt_max = dt_max.max((tx - ty).abs());
        for m in [
            (x.bmep_bar, y.bmep_bar),
            (x.fmep_bar, y.fmep_bar),
            (
                x.friction_torque_nm.map(|t| t * 4.0 * PI / vd * 1e-5),
                y.friction_torque_nm.map(|t| t * 4.0 * PI / vd * 1e-5),
            ),
        ] {
            dmep_max = dmep_max.max((m.0.unwrap() - m.1.unwrap()).abs());
        }
        assert_eq!(x.temperatures_c.len(), 4);
        for (k, v) in &x.temperatures_c {
            let d = (v - y.temperatures_c[k]).abs();
            if k.starts_with("main_bearing") {
                dshell_max = dshell_max.max(d);
            } else {
                dtemp_max = dtemp_max.max(d);
            }
        }
        doil_max = doil_max.max((x.oil_pressure_bar.unwrap() - y.oil_pressure_bar.unwrap()).abs());
    }
    eprintln!(
        "CAN vs scalar: torque {dt_max:.2e} N m (tolerance {torque_tol:.1e}), temperature {dtemp_max:.2e} C (tolerance {temp_tol:.1e}), BMEP/FMEP {dmep_max:.2e} bar (tolerance {mep_tol:.2e})"
    );
    assert!(dt_max > 0.0, "the quantization is visible");
    assert!(dt_max <= torque_tol);
    assert!(dtemp_max <= temp_tol);
    assert!(dshell_max <= shell_tol, "shells {dshell_max}");
    assert!(doil_max <= oil_tol, "oil pressure {doil_max}");
    assert!(dmep_max <= mep_tol * (1.0 + 1e-9));
}

fn frame_at(config: &Config, message: &str, values: &[(&str, f64)], t_ns: i64) -> CanFrame {
    let mut f = config
        .core
        .signal_map
        .as_deref()
        .unwrap()
        .encode(message, values)
        .unwrap();
    f.t_ns = t_ns;
    f.interface = "vcan0".into();
    f
}

#[test]
fn bad_frames_are_counted_noticed_and_flag_only_their_cycle() {
    let config = config(&[]);
    let frames = to_can(&config, &sim_records(&config, 20));
    let (clean, _, _) = run(&config, &frames);
    let k = 8;
    let t_mid = (clean[k].t_end_ns + clean[k - 1].t_end_ns) / 2;
    let pos = frames
        .iter()
        .position(|r| matches!(r, Record::Can(f) if f.t_ns > t_mid))
        .unwrap();
    let unknown = CanFrame {
        interface: "vcan0".into(),
        id: 0x7F1,
        flags: 0,
        data: vec![1, 2],
        t_ns: t_mid,
        hw_t_ns: None,
    };
    let mut short = frame_at(&config, "FLANGE_TORQUE", &[("Torque", -30.0)], t_mid);
    short.data.truncate(2);
    let error = |id: u32, d1: u8| CanFrame {
        interface: "vcan0".into(),
        id,
        flags: can_flag::ERROR,
        data: vec![0, d1, 0, 0, 0, 0, 0, 0],
        t_ns: t_mid,
        hw_t_ns: None,
    };
    let extra = vec![
        unknown.clone(),
        unknown,
        short,
        frame_at(&config, "FLANGE_TORQUE", &[("Torque", 6000.0)], t_mid),
        error(0x04, 0x10),
        error(0x40, 0),
        error(0x100, 0),
    ];
    let mut bad = frames.clone();
    for (i, f) in extra.into_iter().enumerate() {
        bad.insert(pos + i, Record::Can(f));
    }
    let (out, c, notices) = run(&config, &bad);
    assert_eq!(c.can.unknown_id, 2);
    assert_eq!(c.can.wrong_length, 1);
    assert_eq!(c.can.out_of_range, 1);
    assert_eq!(c.can.error_frames, 3);
    assert_eq!(c.can.error_passive, 1);
    assert_eq!(c.can.bus_off, 1);
    let expected = [
        Notice::UnknownCanId {
            interface: "vcan0".into(),
            id: 0x7F1,
            extended: false,
            t_ns: t_mid,
        },
        Notice::CanErrorState {
            interface: "vcan0".into(),
            state: CanErrorKind::Passive,
            t_ns: t_mid,
        },
        Notice::CanErrorState {
            interface: "vcan0".into(),
            state: CanErrorKind::BusOff,
            t_ns: t_mid,
        },
        Notice::CanErrorState {
            interface: "vcan0".into(),
            state: CanErrorKind::Active,
            t_ns: t_mid,
        },
    ];
    assert_eq!(notices, expected);
    // The out-of-range torque falls in cycle k only: it is flagged and invalid, the others
    // are as before.
    assert_eq!(out.len(), clean.len());
    for (i, (x, y)) in clean.iter().zip(&out).enumerate() {
        if i == k {
            assert!(!y.valid);
            assert!(y.flags.contains(&Flag::OutOfRange), "{:?}", y.flags);
        } else {
            assert_eq!(x.flags, y.flags, "cycle {i}");
            assert_eq!(x.torque_nm, y.torque_nm, "cycle {i}");
        }
    }
}

#[test]
fn frames_without_dbc_texts_are_counted_not_decoded() {
    let with = config(&[]);
    let frames = to_can(&with, &sim_records(&with, 6));
    let without = Config::from_toml_str(DEMO, Path::new("demo.toml"), &[OVER_CAN.into()]).unwrap();
    let (out, c, _) = run(&without, &frames);
    assert!(c.can.undecoded > 0);
    assert_eq!(c.can.decoded, 0);
    assert!(out.iter().all(|r| r.flags.contains(&Flag::TorqueMissing)));
}

#[test]
fn dbc_problems_name_the_file_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("rig.toml");
    std::fs::write(&cfg, DEMO).unwrap();
    // The DBC file is read relative to the config file.
    let e = Config::load(&cfg, &[]).unwrap_err().to_string();
    assert!(
        e.contains(&format!("{}", dir.path().join("frictiond.dbc").display())),
        "{e}"
    );
    assert!(e.contains("cannot read"), "{e}");
    std::fs::write(dir.path().join("frictiond.dbc"), DBC).unwrap();
    let c = Config::load(&cfg, &[]).unwrap();
    assert_eq!(c.dbc.len(), 1);
    assert_eq!(c.dbc[0].name, "frictiond.dbc");
    assert_eq!(c.core.signal_map.as_ref().unwrap().mapped_signals(), 6);

    std::fs::write(
        dir.path().join("frictiond.dbc"),
        DBC.replace("BO_ 640 ENGINE_SPEED", "BO_ x ENGINE_SPEED"),
    )
    .unwrap();
    let e = Config::load(&cfg, &[]).unwrap_err().to_string();
    let line = DBC.lines().position(|l| l.starts_with("BO_ 640")).unwrap() + 1;
    assert!(
        e.contains(&format!(
            "can.dbc_files[0]: {}:{line}:5: expected message_id",
            dir.path().join("frictiond.dbc").display()
        )),
        "{e}"
    );

    // An unmapped signal name, through the explicit texts.
    let text = DEMO.replace("signal = \"CoolantOut\"", "signal = \"CoolantIn\"");
    let e = Config::from_toml_str_with_dbc(&text, Path::new("rig.toml"), &[], &dbc())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("can.signals[2].signal = \"CoolantIn\": message TEMPERATURES has no signal of that name"),
        "{e}"
    );
    let e = Config::from_toml_str_with_dbc(DEMO, Path::new("rig.toml"), &[], &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("can.dbc_files[0] = \"frictiond.dbc\": no text of this DBC file was supplied"),
        "{e}"
    );
    let e = Config::from_toml_str(
        DEMO,
        Path::new("rig.toml"),
        &["cycle.scalar_wait_ms=-1".into()],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("cycle.scalar_wait_ms = -1"), "{e}");
}
