//! A DAQ front end in Rust: encoder and sample blocks into `frictiond run` over iceoryx2, on the
//! library's publisher. The same as `examples/daq_frontend.py`:
//!
//! ```text
//! cargo run --release --example daq_frontend -- --csv ../shared/data/yanmar-l100v-fired-1800rpm-18nm.txt \
//!     --speed-rpm 1799.9 --torque-nm 18
//! cargo run --release --example daq_frontend -- --cycles 200     # the built-in motored signal
//! ```
//!
//! Per revolution it publishes one encoder block (edge times, index and cam marks) and one block
//! of angle-clocked samples (pressure and flange torque, one sample per edge), paced at real
//! time (`--rate 0`: as fast as the subscriber's queue allows). The edge times are those that
//! `frictiond analyze` gives the same file; a real front end takes them from its counter card.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use frictiond::record::{mark, EncoderBlock, Record, SampleBlock, SampleClock};
use frictiond::sources::shm::ShmPublisher;

struct Args {
    csv: Option<PathBuf>,
    cycles: usize,
    speed_rpm: f64,
    /// The constant flange torque; by default 18 N m with a file and -5.2 N m for the built-in
    /// motored signal, which the dynamometer drives.
    torque_nm: Option<f64>,
    pressure_channel: u16,
    torque_channel: Option<u16>,
    service: String,
    root: Option<PathBuf>,
    rate: f64,
    wait_s: f64,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        csv: None,
        cycles: 100,
        speed_rpm: 1800.0,
        torque_nm: None,
        pressure_channel: 0,
        torque_channel: Some(1),
        service: "frictiond/blocks".into(),
        root: None,
        rate: 1.0,
        wait_s: 10.0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or(format!("{flag} needs a value"));
        let bad = |v: &str| format!("{flag} {v:?}: not a number");
        match flag.as_str() {
            "--csv" => a.csv = Some(value()?.into()),
            "--cycles" => a.cycles = value()?.parse().map_err(|_| bad(&flag))?,
            "--speed-rpm" => a.speed_rpm = value()?.parse().map_err(|_| bad(&flag))?,
            "--torque-nm" => a.torque_nm = Some(value()?.parse().map_err(|_| bad(&flag))?),
            "--pressure-channel" => {
                a.pressure_channel = value()?.parse().map_err(|_| bad(&flag))?
            }
            "--torque-channel" => {
                let v: i32 = value()?.parse().map_err(|_| bad(&flag))?;
                a.torque_channel = u16::try_from(v).ok();
            }
            "--service" => a.service = value()?,
            "--root" => a.root = Some(value()?.into()),
            "--rate" => a.rate = value()?.parse().map_err(|_| bad(&flag))?,
            "--wait-s" => a.wait_s = value()?.parse().map_err(|_| bad(&flag))?,
            "-h" | "--help" => {
                return Err(
                    "usage: daq_frontend [--csv FILE | --cycles N] [--speed-rpm R] \
                    [--torque-nm T] [--pressure-channel C] [--torque-channel C|-1] \
                    [--service NAME] [--root DIR] [--rate X] [--wait-s S]"
                        .into(),
                )
            }
            other => return Err(format!("unknown argument {other:?} (try --help)")),
        }
    }
    Ok(a)
}

/// A motored cylinder's pressure (bar) over 720 deg from -180 deg, 0.5 deg apart: polytropic
/// compression and expansion of the Yanmar geometry, as the Python front end makes it.
fn motored(cycles: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
    let (bore, stroke, conrod, cr) = (0.086f64, 0.075f64, 0.118f64, 21.2f64);
    let r = stroke / 2.0;
    let area = std::f64::consts::PI / 4.0 * bore * bore;
    let vc = area * stroke / (cr - 1.0);
    let volume = |deg: f64| {
        let th = deg.to_radians();
        let x = r * th.cos() + (conrod * conrod - (r * th.sin()).powi(2)).sqrt();
        vc + area * (r + conrod - x)
    };
    let angles: Vec<f64> = (0..1440).map(|i| -180.0 + i as f64 * 0.5).collect();
    let v_bdc = volume(-180.0);
    let cycles = (0..cycles)
        .map(|k| {
            let p0 = 1.0 + 0.002 * (k as f64).sin();
            angles
                .iter()
                .map(|&a| {
                    if (-180.0..=180.0).contains(&a) {
                        p0 * (v_bdc / volume(a)).powf(1.33)
                    } else {
                        p0
                    }
                })
                .collect()
        })
        .collect();
    (angles, cycles)
}

fn main() {
    if let Err(e) = run() {
        eprintln!("daq_frontend: {e}");
        std::process::exit(2);
    }
}

fn run() -> Result<(), String> {
    let args = parse_args()?;
    let (angles, cycles) = match &args.csv {
        Some(path) => {
            let t = frictiond::sources::csv::read_file(path, frictiond::sources::csv::Layout::Wide)
                .map_err(|e| e.to_string())?;
            let cycles = t.cycles.into_iter().map(|mut c| c.data.remove(0)).collect();
            (t.angles_deg, cycles)
        }
        None => motored(args.cycles),
    };
    let torque_nm = args
        .torque_nm
        .unwrap_or(if args.csv.is_some() { 18.0 } else { -5.2 });
    let per_cycle = angles.len();
    let step = (angles[per_cycle - 1] - angles[0]) / (per_cycle - 1) as f64;
    let per_rev = (360.0 / step).round() as usize;
    if ((per_cycle as f64) * step - 720.0).abs() > 1e-6 || per_cycle % per_rev != 0 {
        return Err(format!(
            "a cycle of {per_cycle} samples of {step} deg does not cover 720 deg"
        ));
    }
    // The encoder's step as the config derives it, so that the times are those of `analyze`.
    let dt_ns = 360.0 / per_rev as f64 / 360.0 / (args.speed_rpm / 60.0) * 1e9;
    eprintln!(
        "daq_frontend: {} cycles of {per_cycle} samples ({step} deg), {} rpm; set encoder.ppr = \
         {per_rev}, encoder.index_deg = {}, encoder.cam_deg = {}, cycle.start_deg = {}",
        cycles.len(),
        args.speed_rpm,
        angles[0].rem_euclid(360.0),
        angles[0].rem_euclid(720.0),
        angles[0]
    );
    let channels: Vec<u16> = std::iter::once(args.pressure_channel)
        .chain(args.torque_channel)
        .collect();
    let largest = 64 + 4 + 4 * channels.len() * per_rev + 9 * per_rev;
    let mut publisher = ShmPublisher::with_root(&args.service, largest, args.root.as_deref())
        .map_err(|e| e.to_string())?;
    let deadline = Instant::now() + Duration::from_secs_f64(args.wait_s);
    while publisher.subscribers() == 0 {
        if Instant::now() > deadline {
            return Err(format!(
                "no subscriber on {:?} after {} s: is frictiond run up?",
                args.service, args.wait_s
            ));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let started = Instant::now();
    let (mut edge, mut seq, mut blocks) = (0u64, 0u64, 0u64);
    for cycle in &cycles {
        for rev in 0..per_cycle / per_rev {
            let lo = rev * per_rev;
            let t_ns: Vec<i64> = (0..per_rev)
                .map(|i| ((edge + i as u64) as f64 * dt_ns).round() as i64)
                .collect();
            let mut marks = vec![0u8; per_rev];
            marks[0] = mark::INDEX | if rev == 0 { mark::CAM } else { 0 };
            let last_ns = t_ns[per_rev - 1];
            let encoder = Record::Encoder(EncoderBlock {
                first_edge: edge,
                t_ns,
                marks,
            });
            let mut data: Vec<f32> = cycle[lo..lo + per_rev].iter().map(|&p| p as f32).collect();
            if args.torque_channel.is_some() {
                data.extend(std::iter::repeat_n(torque_nm as f32, per_rev));
            }
            let samples = Record::Samples(SampleBlock {
                seq,
                clock: SampleClock::Angle { first_edge: edge },
                channels: channels.clone(),
                samples_per_channel: per_rev,
                data,
            });
            for record in [&encoder, &samples] {
                publisher.publish(record).map_err(|e| e.to_string())?;
                blocks += 1;
            }
            seq += 1;
            edge += per_rev as u64;
            // Paced by the record time, so that the subscriber's queue never overflows.
            if args.rate > 0.0 {
                let due = Duration::from_secs_f64(last_ns as f64 * 1e-9 / args.rate);
                if let Some(wait) = due.checked_sub(started.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
        }
    }
    eprintln!("daq_frontend: {blocks} blocks, {edge} edges published");
    Ok(())
}
