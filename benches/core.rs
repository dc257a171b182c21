//! Throughput of the pipeline core, stage by stage: `cargo bench --bench core`.
//!
//! The simulator produces a few hundred cycles of a four-cylinder engine at 0.5 deg (records
//! in memory); the core then processes them on one thread under configurations that switch on
//! one stage after the other. The difference between two lines is the cost of the stage. The
//! combustion stage runs on a fired engine's records, against the line before it on those.
//! The numbers are pressure samples (cylinders x samples per cycle) per second. Last, two
//! floors on the same samples in the same run: one pass that reads every sample of the
//! records once, and the zero-phase Butterworth kernel alone over each cycle's four windows.

use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

use frictiond::config::Config;
use frictiond::core::Core;
use frictiond::record::Record;
use frictiond::sim::Simulator;

const DEMO: &str = include_str!("../config/demo.toml");

fn config(sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::from_toml_str(DEMO, Path::new("demo.toml"), &sets).expect("bench config")
}

/// Best of `reps` runs of the core over `records`: pressure samples per second.
fn measure(config: &Config, records: &[Record], reps: usize) -> (f64, usize) {
    let mut best = f64::INFINITY;
    let mut cycles = 0;
    for _ in 0..reps {
        let mut core = Core::new(&config.core).expect("core");
        // As in the daemon, each result is handed on (here: dropped) as soon as the core
        // gives it out; results kept for the whole run would make the bench time first-touch
        // page faults of fresh memory, which a running core does not meet.
        let mut out = Vec::with_capacity(16);
        let mut n = 0;
        let t = Instant::now();
        for r in records {
            core.push(r, &mut out);
            n += out.len();
            black_box(&out);
            out.clear();
            black_box(core.drain_traces().count() + core.drain_points().count());
        }
        core.finish(&mut out);
        let dt = t.elapsed().as_secs_f64();
        cycles = n + out.len();
        if std::env::var("FRICTIOND_BENCH_VERBOSE").is_ok() {
            eprintln!("    counters: {:?}", core.counters());
        }
        black_box(&out);
        best = best.min(dt);
    }
    let samples = cycles as f64 * config.core.engine.cylinders as f64 * 1440.0;
    (samples / best, cycles)
}

fn main() {
    let cycles = std::env::var("FRICTIOND_BENCH_CYCLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(400u64);
    let base = config(&[]);
    let records = simulate(&base, cycles);
    // The combustion stage is timed on a fired engine's records (the simulator's Wiebe burns
    // and misfires), where it finds the burn angles, against the line before it on the same
    // records.
    let mut fired: Option<Vec<Record>> = None;
    let stages: [(&str, &[&str]); 7] = [
        (
            "angle domain + cycle assembly + IMEP/FMEP/stats (no filter, static TDC, no pegging)",
            &["filter.pressure.order=0", "pegging.method=\"none\""],
        ),
        ("+ manifold pegging", &["filter.pressure.order=0"]),
        ("+ 4th-order zero-phase Butterworth (4 kHz)", &[]),
        (
            "+ TDC loss-angle method (rolling)",
            &["tdc.method=\"loss_angle\""],
        ),
        (
            "+ combustion: heat release, burn angles, misfire (a fired engine)",
            &["tdc.method=\"loss_angle\"", "engine.fired=true"],
        ),
        (
            "  (the Butterworth line with a 2 kHz cutoff: longer look-ahead)",
            &["filter.pressure.cutoff_hz=2000.0"],
        ),
        (
            "  (everything on, with the TDC model fit on every cycle instead of the loss angle)",
            &["tdc.method=\"model_fit\""],
        ),
    ];
    println!("core, one thread, best of 5 (pressure samples per second):");
    let mut previous: Option<f64> = None;
    // FRICTIOND_BENCH_STAGES=k runs only the first k configurations (for profiling).
    let only = std::env::var("FRICTIOND_BENCH_STAGES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(stages.len());
    // FRICTIOND_BENCH_ONLY=k runs only the k-th configuration (from 1), for a profile of one.
    let one: Option<usize> = std::env::var("FRICTIOND_BENCH_ONLY")
        .ok()
        .and_then(|v| v.parse().ok());
    for (i, (name, sets)) in stages.into_iter().enumerate().take(only) {
        if one.is_some_and(|k| k != i + 1) {
            continue;
        }
        let c = config(sets);
        let reps = if sets.contains(&"tdc.method=\"model_fit\"") {
            1
        } else {
            5
        };
        let on_fired = sets.contains(&"engine.fired=true");
        let input = if on_fired {
            let fired =
                fired.get_or_insert_with(|| simulate(&config(&["engine.fired=true"]), cycles));
            // The line before, on the fired records: the same core without the stage.
            let motored: Vec<&str> = sets
                .iter()
                .copied()
                .filter(|s| *s != "engine.fired=true")
                .collect();
            previous = Some(measure(&config(&motored), fired, reps).0);
            &*fired
        } else {
            &records
        };
        let (rate, n) = measure(&c, input, reps);
        let per_cycle_us = 1e6 * 4.0 * 1440.0 / rate;
        let stage = match previous {
            Some(p) if !name.starts_with("  ") => {
                format!(
                    "  stage cost {:+.1} us/cycle",
                    per_cycle_us - 1e6 * 5760.0 / p
                )
            }
            _ => String::new(),
        };
        println!(
            "  {:<88} {:>7.1} M samples/s  {:>7.1} us/cycle ({n} cycles){stage}",
            name,
            rate / 1e6,
            per_cycle_us
        );
        if !name.starts_with("  ") {
            previous = Some(rate);
        }
    }
    floors(&base, &records, cycles);
}

/// `cycles` cycles of the simulator under `config`, as records in memory.
fn simulate(config: &Config, cycles: u64) -> Vec<Record> {
    let mut sim = Simulator::new(&config.core, &config.sim).expect("simulator");
    let mut records = Vec::new();
    let t = Instant::now();
    for _ in 0..cycles {
        sim.next_cycle(&mut records);
    }
    let fired = if config.core.combustion.is_some() {
        "fired"
    } else {
        "motored"
    };
    println!(
        "simulator ({fired}): {cycles} cycles of 4 x 1440 samples in {:.1} ms ({:.0} cycles/s)",
        t.elapsed().as_secs_f64() * 1e3,
        cycles as f64 / t.elapsed().as_secs_f64()
    );
    records
}

/// The floors the core's figures stand beside: reading every sample of the records once, and
/// the filter kernel alone on the windows the core filters (four cylinders interleaved).
fn floors(config: &Config, records: &[Record], cycles: u64) {
    let pressure_samples = cycles as f64 * 4.0 * 1440.0;
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        let mut sum = 0.0f32;
        for r in records {
            if let Record::Samples(b) = r {
                sum += b.data.iter().sum::<f32>();
            }
        }
        black_box(sum);
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!(
        "  floor: one pass reading every sample of the records                                  {:>7.1} M samples/s",
        pressure_samples / best / 1e6
    );
    // Each cylinder's pressure as one trace, cut into the windows of a cycle plus the
    // filter's look-ahead on both sides, as the core gathers them.
    let pressure: Vec<u16> = (0..config.core.channels.len() as u16)
        .filter(|&c| {
            config.core.channels[c as usize].kind
                == frictiond::core::spec::ChannelKind::CylinderPressure
        })
        .collect();
    let mut traces: Vec<Vec<f64>> = vec![Vec::new(); pressure.len()];
    for r in records {
        if let Record::Samples(b) = r {
            for (k, ch) in b.channels.iter().enumerate() {
                if let Some(i) = pressure.iter().position(|p| p == ch) {
                    traces[i].extend(b.channel(k).iter().map(|&x| x as f64));
                }
            }
        }
    }
    let sos = frictiond::core::butterworth::design_lowpass_for_speed(4, 4000.0, 720, 2000.0)
        .expect("the bench filter");
    let margin = sos.settle_len(1e-12).min(1440);
    let n = 1441 + 2 * margin;
    let windows = (traces[0].len().saturating_sub(n)) / 1440;
    let mut outs: [Vec<f64>; 4] = std::array::from_fn(|_| vec![0.0; 1441]);
    let mut scratch = Vec::new();
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        for w in 0..windows {
            let lo = w * 1440;
            let ins: [&[f64]; 4] = std::array::from_fn(|i| &traces[i][lo..lo + n]);
            sos.filtfilt_window_multi::<4>(
                ins,
                margin,
                outs.each_mut().map(|v| v.as_mut_slice()),
                &mut scratch,
            )
            .expect("windows of one length");
        }
        black_box(&outs);
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!(
        "  floor: the 4th-order zero-phase kernel alone on each cycle's four windows (look-ahead 2 x {margin}) {:>7.1} M samples/s",
        windows as f64 * 4.0 * 1440.0 / best / 1e6
    );
}
