//! Throughput of the pipeline core, stage by stage: `cargo bench --bench core`.
//!
//! The simulator produces a few hundred cycles of a four-cylinder engine at 0.5 deg (records
//! in memory); the core then processes them on one thread under configurations that switch on
//! one stage after the other. The difference between two lines is the cost of the stage.
//! The numbers are pressure samples (cylinders x samples per cycle) per second.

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
        let mut out = Vec::with_capacity(1024);
        let t = Instant::now();
        for r in records {
            core.push(r, &mut out);
        }
        core.finish(&mut out);
        let dt = t.elapsed().as_secs_f64();
        cycles = out.len();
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
    let mut sim = Simulator::new(&base.core, &base.sim).expect("simulator");
    let mut records = Vec::new();
    let t = Instant::now();
    for _ in 0..cycles {
        sim.next_cycle(&mut records);
    }
    println!(
        "simulator: {cycles} cycles of 4 x 1440 samples in {:.1} ms ({:.0} cycles/s)",
        t.elapsed().as_secs_f64() * 1e3,
        cycles as f64 / t.elapsed().as_secs_f64()
    );
    let stages: [(&str, &[&str]); 6] = [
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
    for (name, sets) in stages.into_iter().take(only) {
        let c = config(sets);
        let reps = if sets.contains(&"tdc.method=\"model_fit\"") {
            1
        } else {
            5
        };
        let (rate, n) = measure(&c, &records, reps);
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
}
