//! The live daemon on a real kernel SocketCAN, in a qemu guest (`tests/vcan/guest.sh`; this
//! machine's own kernel refuses `AF_CAN`): `frictiond run` on vcan0 with the iceoryx2 source,
//! fed a demo recording by `replay --to-can vcan0 --to-shm`, and once by can-utils'
//! `canplayer` from a candump log; then error frames and vcan0 going down and up.
//!
//! What must hold:
//! - byte for byte: each live run's recording replays to exactly its live results (log order
//!   is processing order, across the real kernel path);
//! - against a direct `replay` of the fed recording: the same cycles, and every value that
//!   comes from the shared-memory blocks (pressure, speed, IMEP, pmax, TDC, pegging) bit for
//!   bit, with block timestamps shifted by one constant;
//! - every recorded CAN frame arrived, unchanged and in order (id, flags, payload).
//!
//! Values from CAN signals (torque, BMEP, FMEP, temperatures) are time means over the cycle,
//! and a live frame carries the receiving kernel's timestamp: the time it was *sent* here, by
//! a sender in an emulated (TCG) guest that falls behind by milliseconds. Those values are
//! therefore exactly what the frames' arrival times give (the byte-for-byte replay of the
//! guest's own recording shows it), not the recorded ones; the test prints how far each
//! frame's time moved and how far the torque moved with it.
//!
//! The test fails (never skips) when the guest cannot boot or vcan is missing.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;

use frictiond::record::Record;
use frictiond::recording::reader::Item;
use serde_json::Value;

use common::{bin, replay_results};

/// The cargo target folder (the guest sees it through its 9p share; not under /tmp, which is
/// a tmpfs in the guest).
fn target_dir() -> PathBuf {
    Path::new(bin())
        .parent()
        .and_then(Path::parent)
        .unwrap()
        .to_path_buf()
}

fn results(text: &[u8]) -> Vec<Value> {
    std::str::from_utf8(text)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Fields that come from the shared-memory blocks alone.
const DAQ_FIELDS: [&str; 4] = ["speed_rpm", "imep_net_bar", "imep_gross_bar", "pmep_bar"];
const DAQ_CYLINDER_FIELDS: [&str; 8] = [
    "imep_net_bar",
    "imep_gross_bar",
    "pmep_bar",
    "pmax_bar",
    "pmax_deg",
    "n_comp",
    "tdc_offset_deg",
    "peg_offset_bar",
];

/// Compares a live run with the direct replay; returns the median and the largest difference
/// of the cycle-mean torque, and the constant shift of the block timestamps.
fn compare(name: &str, live: &[Value], direct: &[Value]) -> (f64, f64, i64) {
    assert_eq!(live.len(), direct.len(), "{name}: number of cycles");
    let shift = live[0]["t_end_ns"].as_i64().unwrap() - direct[0]["t_end_ns"].as_i64().unwrap();
    let mut torque = Vec::new();
    for (l, d) in live.iter().zip(direct) {
        let c = &d["cycle"];
        assert_eq!(l["cycle"], *c, "{name}");
        let t = l["t_end_ns"].as_i64().unwrap() - d["t_end_ns"].as_i64().unwrap();
        assert_eq!(
            t, shift,
            "{name} cycle {c}: block timestamps shifted by one constant"
        );
        for f in DAQ_FIELDS {
            assert_eq!(l[f], d[f], "{name} cycle {c}: {f}");
        }
        for (lc, dc) in l["cylinders"]
            .as_array()
            .unwrap()
            .iter()
            .zip(d["cylinders"].as_array().unwrap())
        {
            for f in DAQ_CYLINDER_FIELDS {
                assert_eq!(
                    lc[f], dc[f],
                    "{name} cycle {c} cylinder {}: {f}",
                    dc["cylinder"]
                );
            }
        }
        if let (Some(a), Some(b)) = (l["torque_nm"].as_f64(), d["torque_nm"].as_f64()) {
            torque.push((a - b).abs());
        }
    }
    torque.sort_by(f64::total_cmp);
    let median = torque.get(torque.len() / 2).copied().unwrap_or(f64::NAN);
    (median, torque.last().copied().unwrap_or(f64::NAN), shift)
}

/// A CAN frame's content (id, flags, payload) and its timestamp.
type Frame = ((u32, u8, Vec<u8>), i64);

/// The CAN frames of a recording in file order.
fn can_frames(file: &Path) -> Vec<Frame> {
    frictiond::recording::reader::Reader::open(file)
        .filter_map(|item| match item.unwrap() {
            Item::Raw {
                record: Record::Can(f),
                ..
            } => Some(((f.id, f.flags, f.data), f.t_ns)),
            _ => None,
        })
        .collect()
}

/// How far the live frames' times moved from the recorded ones plus `shift` (ms): p50, p99
/// and max.
fn moved_ms(recorded: &[Frame], live: &[Frame], shift: i64) -> (f64, f64, f64) {
    let mut d: Vec<f64> = recorded
        .iter()
        .zip(live)
        .map(|(r, l)| (l.1 - r.1 - shift) as f64 * 1e-6)
        .collect();
    d.sort_by(f64::total_cmp);
    let at = |q: f64| d[((d.len() - 1) as f64 * q) as usize];
    (at(0.5), at(0.99), d[d.len() - 1])
}

fn summary(out: &Path, name: &str) -> Value {
    let path = out.join(format!("{name}.summary.json"));
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

#[test]
fn the_daemon_on_a_real_vcan_reproduces_a_direct_replay() {
    let work = target_dir().join("vcan-daemon");
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).unwrap();
    let repo = env!("CARGO_MANIFEST_DIR");

    // A demo recording (made here, over the in-process CAN bus) is what the guest replays.
    let rec_dir = work.join("rec");
    let out = Command::new(bin())
        .current_dir(repo)
        .args(["demo", "--duration-s", "6", "--record-dir"])
        .arg(&rec_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let recording = rec_dir.join("demo-0001.mcap");

    let guest_out = work.join("out");
    std::fs::create_dir_all(&guest_out).unwrap();
    let status = Command::new("bash")
        .current_dir(repo)
        .arg("tests/vcan/guest.sh")
        .arg("tests/vcan/daemon.sh")
        .arg(&recording)
        .arg(Path::new(repo).join("config/demo.toml"))
        .env("CARGO_TARGET_DIR", target_dir())
        .env("VCAN_GUEST_OUT", &guest_out)
        .status()
        .unwrap();
    assert!(
        status.success(),
        "the guest scenario failed ({status}); see {}",
        guest_out.join("guest.log").display()
    );

    let direct = results(&replay_results(&recording));
    assert!(direct.len() >= 90, "{} cycles", direct.len());
    let recorded_frames = can_frames(&recording);
    assert!(
        recorded_frames.len() > 5000,
        "{} CAN frames",
        recorded_frames.len()
    );
    let dumped = std::fs::read_to_string(guest_out.join("vcan0.candump")).unwrap();
    assert_eq!(
        dumped.lines().count(),
        recorded_frames.len(),
        "candump saw every re-emitted frame"
    );
    for name in ["live1", "live2"] {
        let live_text = std::fs::read(guest_out.join(format!("{name}.jsonl"))).unwrap();
        // Byte for byte: the live run's own recording replays to its live results.
        let own = guest_out.join(name).join("frictiond-0001.mcap");
        assert!(
            replay_results(&own) == live_text,
            "{name}: the replay of the guest's recording differs from its live results"
        );
        let s = summary(&guest_out, name);
        assert_eq!(s["dropped"], 0, "{name}: {s}");
        assert_eq!(s["shm"]["seq_gaps"], 0, "{name}: {s}");
        assert_eq!(s["logger"]["overflow"], 0, "{name}: {s}");
        let stop_ms: u64 = std::fs::read_to_string(guest_out.join(format!("{name}.stop_ms")))
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        println!("{name}: stopped {stop_ms} ms after SIGTERM (TCG guest)");

        let (median, worst, shift) = compare(name, &results(&live_text), &direct);
        // Every frame arrived, unchanged, in order.
        let live_frames = can_frames(&own);
        assert_eq!(
            live_frames.len(),
            recorded_frames.len(),
            "{name}: CAN frames"
        );
        for (i, (l, r)) in live_frames.iter().zip(&recorded_frames).enumerate() {
            assert_eq!(l.0, r.0, "{name}: CAN frame {i}");
        }
        let (p50, p99, max) = moved_ms(&recorded_frames, &live_frames, shift);
        println!(
            "{name}: {} CAN frames arrived unchanged and in order; their times moved by p50 {p50:.2} ms, p99 {p99:.2} ms, max {max:.2} ms against the recording; the cycle-mean torque moved with them by median {median:.3} N m, max {worst:.3} N m",
            live_frames.len()
        );
    }

    // The results of live1 went out on vcanfd0 as the RESULTS_* frames of the shipped DBC:
    // every frame there is one that the results encoder makes of a live result.
    let config =
        frictiond::config::Config::load(&Path::new(repo).join("config/demo.toml"), &[]).unwrap();
    let encoder = config.result_frames().unwrap();
    let live1: Vec<frictiond::result::CycleResult> =
        std::fs::read_to_string(guest_out.join("live1.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
    let mut expected = std::collections::HashSet::new();
    let mut frames = Vec::new();
    for r in &live1 {
        frames.clear();
        encoder.frames(r, &mut frames);
        expected.extend(frames.iter().map(|f| (f.id, f.data.clone())));
    }
    let sent = frictiond::sources::candump::read_file(&guest_out.join("results.candump")).unwrap();
    let mep = sent.iter().filter(|f| f.id == 0x500).count();
    println!(
        "results to CAN: {} frames on vcanfd0, {mep} RESULTS_MEP for {} cycles",
        sent.len(),
        live1.len()
    );
    assert!(
        mep * 2 >= live1.len(),
        "{mep} RESULTS_MEP frames for {} cycles",
        live1.len()
    );
    for f in &sent {
        assert!(
            expected.contains(&(f.id, f.data.clone())),
            "{:#x} {:02x?} is no frame of a live result",
            f.id,
            f.data
        );
    }

    // Error frames and the interface going down and up, counted by the CAN source.
    let s = summary(&guest_out, "faults");
    let can = &s["can"][0];
    assert_eq!(can["interface"], "vcan0", "{s}");
    let counters = &can["counters"];
    assert!(counters["error_frames"].as_u64() >= Some(2), "{s}");
    assert!(counters["bus_off"].as_u64() >= Some(1), "{s}");
    assert!(counters["error_passive"].as_u64() >= Some(1), "{s}");
    assert!(counters["link_down"].as_u64() >= Some(1), "{s}");
    assert!(counters["link_up"].as_u64() >= Some(1), "{s}");
    assert!(counters["frames"].as_u64() >= Some(3), "{s}");
}
