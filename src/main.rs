//! The `frictiond` binary: command-line parsing and the I/O edge around the library.
//!
//! Exit codes: 0 success, 1 runtime failure, 2 bad invocation or invalid config/input.

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use clap::{Parser, Subcommand, ValueEnum};

use frictiond::config::{Config, TdcMethod};
use frictiond::core::Core;
use frictiond::record::Record;
use frictiond::result::CycleResult;
use frictiond::sim::Simulator;
use frictiond::sinks::{console, jsonl::JsonlSink};
use frictiond::sources::{csv, traces};

/// The embedded default config of `frictiond demo`.
const DEMO_CONFIG: &str = include_str!("../config/demo.toml");

#[derive(Parser)]
#[command(
    name = "frictiond",
    version,
    about = "Online friction (FMEP) analysis for motored engine test rigs"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone)]
struct ConfigArgs {
    /// The config file (TOML).
    #[arg(long, short)]
    config: PathBuf,
    /// Overrides one config key for this run, e.g. `--set tdc.offset_deg=0.4` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

#[derive(Clone, Copy, ValueEnum)]
enum LayoutArg {
    Wide,
    Long,
}

#[derive(Clone, Copy, ValueEnum)]
enum TdcMethodArg {
    LossAngle,
    ModelFit,
}

#[derive(Subcommand)]
enum Command {
    /// The embedded default: a simulated pressurized-motored rig feeds the core in real time.
    Demo {
        /// Use this config instead of the embedded demo config.
        #[arg(long, short)]
        config: Option<PathBuf>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Stop after this many seconds of simulated time (default: until Ctrl-C).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Run as fast as possible instead of at real time.
        #[arg(long)]
        fast: bool,
    },
    /// Checks a config and prints every problem with its key path; exit 0 when valid.
    Validate {
        #[command(flatten)]
        cfg: ConfigArgs,
    },
    /// Per-cycle results from angle-resolved CSV traces.
    Analyze {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// The trace file.
        #[arg(long)]
        csv: PathBuf,
        /// File layout (default: csv.layout of the config, else wide).
        #[arg(long, value_enum)]
        layout: Option<LayoutArg>,
        /// Engine speed when the file has no time base (default: csv.speed_rpm).
        #[arg(long)]
        speed_rpm: Option<f64>,
        /// Constant flange torque when the file has no torque column (default: csv.torque_nm).
        #[arg(long)]
        torque_nm: Option<f64>,
        /// Where the JSON Lines results go: a file, or `-` for stdout (the default).
        #[arg(long, default_value = "-")]
        results: String,
    },
    /// Determines the TDC offset of every cylinder from motored cycles and prints the config
    /// lines to use.
    CalibrateTdc {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// Motored traces (CSV); without it, the config's simulator provides the cycles.
        #[arg(long)]
        csv: Option<PathBuf>,
        #[arg(long, value_enum)]
        layout: Option<LayoutArg>,
        #[arg(long)]
        speed_rpm: Option<f64>,
        /// The method: the loss-angle method (needs tdc.loss_angle_deg) or the model fit.
        #[arg(long, value_enum, default_value = "model-fit")]
        method: TdcMethodArg,
        /// Simulated cycles when no CSV is given.
        #[arg(long, default_value_t = 200)]
        cycles: u64,
    },
}

/// An error with its exit code.
struct Failure {
    code: u8,
    error: anyhow::Error,
}

fn usage(error: impl Into<anyhow::Error>) -> Failure {
    Failure {
        code: 2,
        error: error.into(),
    }
}

fn runtime(error: impl Into<anyhow::Error>) -> Failure {
    Failure {
        code: 1,
        error: error.into(),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("error: {:#}", f.error);
            ExitCode::from(f.code)
        }
    }
}

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Demo {
            config,
            sets,
            duration_s,
            fast,
        } => {
            let config = match config {
                Some(path) => Config::load(&path, &sets).map_err(usage)?,
                None => {
                    Config::from_toml_str(DEMO_CONFIG, Path::new("<embedded demo.toml>"), &sets)
                        .map_err(usage)?
                }
            };
            demo(&config, duration_s, fast)
        }
        Command::Validate { cfg } => {
            let config = Config::load(&cfg.config, &cfg.sets).map_err(usage)?;
            let e = &config.engine;
            println!(
                "{}: valid ({} cylinders, {:.1} cm3 each, {:.3} l total, {} channels, {} edges/rev)",
                cfg.config.display(),
                e.cylinders,
                e.geometry.displacement_m3() * 1e6,
                e.displacement_total_m3() * 1e3,
                config.channels.len(),
                config.encoder.edges_per_rev
            );
            Ok(())
        }
        Command::Analyze {
            cfg,
            csv,
            layout,
            speed_rpm,
            torque_nm,
            results,
        } => analyze(&cfg, &csv, layout, speed_rpm, torque_nm, &results),
        Command::CalibrateTdc {
            cfg,
            csv,
            layout,
            speed_rpm,
            method,
            cycles,
        } => calibrate_tdc(&cfg, csv.as_deref(), layout, speed_rpm, method, cycles),
    }
}

/// Loads a trace file and the config adapted to it (encoder resolution and marks).
fn load_traces(
    cfg: &ConfigArgs,
    path: &Path,
    layout: Option<LayoutArg>,
    extra_sets: &[String],
) -> Result<(Config, csv::Traces), Failure> {
    let base = Config::load(&cfg.config, &cfg.sets).map_err(usage)?;
    let layout = match layout {
        Some(LayoutArg::Wide) => csv::Layout::Wide,
        Some(LayoutArg::Long) => csv::Layout::Long,
        None => match base.raw.csv.layout.as_deref() {
            Some("long") => csv::Layout::Long,
            _ => csv::Layout::Wide,
        },
    };
    let traces = csv::read_file(path, layout).map_err(usage)?;
    // The file decides the encoder; the user's own --set still win.
    let mut sets = traces::encoder_overrides(&traces);
    sets.extend_from_slice(extra_sets);
    sets.extend(cfg.sets.iter().cloned());
    let config = Config::load(&cfg.config, &sets).map_err(usage)?;
    Ok((config, traces))
}

fn analyze(
    cfg: &ConfigArgs,
    path: &Path,
    layout: Option<LayoutArg>,
    speed_rpm: Option<f64>,
    torque_nm: Option<f64>,
    results_to: &str,
) -> Result<(), Failure> {
    let started = Instant::now();
    let (config, traces) = load_traces(cfg, path, layout, &[])?;
    let speed = speed_rpm.or(config.raw.csv.speed_rpm).ok_or_else(|| {
        usage(anyhow!(
            "{}: the file has no time base: give --speed-rpm or csv.speed_rpm",
            path.display()
        ))
    })?;
    let torque = torque_nm.or(config.raw.csv.torque_nm);
    let (records, mapping) = traces::to_records(&traces, &config, speed, torque).map_err(usage)?;
    if !mapping.ignored.is_empty() {
        eprintln!(
            "note: {}: columns without a channel of that name are ignored: {}",
            path.display(),
            mapping.ignored.join(", ")
        );
    }
    let mut core = Core::new(&config).map_err(usage)?;
    let mut results = Vec::new();
    for r in &records {
        core.push(r, &mut results);
    }
    core.finish(&mut results);
    write_results(results_to, &results)?;
    let samples: usize = traces
        .cycles
        .iter()
        .map(|c| c.data.len() * traces.angles_deg.len())
        .sum();
    eprint!("{}: {}", path.display(), console::summary(&results));
    if let Some(line) = console::counters_line(&core.counters()) {
        eprintln!("  {line}");
    }
    eprintln!(
        "  {} samples in {:.1} ms",
        samples,
        started.elapsed().as_secs_f64() * 1e3
    );
    Ok(())
}

fn write_results(to: &str, results: &[CycleResult]) -> Result<(), Failure> {
    let write_all = |w: &mut dyn Write| -> io::Result<()> {
        let mut sink = JsonlSink::new(w);
        for r in results {
            sink.write(r)?;
        }
        sink.flush()
    };
    if to == "-" {
        let stdout = io::stdout();
        let mut lock = io::BufWriter::new(stdout.lock());
        match write_all(&mut lock) {
            Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Ok(()),
            other => other.map_err(runtime),
        }
    } else {
        let file = std::fs::File::create(to)
            .with_context(|| format!("{to}: cannot create the results file"))
            .map_err(runtime)?;
        write_all(&mut io::BufWriter::new(file))
            .with_context(|| format!("{to}: cannot write"))
            .map_err(runtime)
    }
}

fn calibrate_tdc(
    cfg: &ConfigArgs,
    csv_path: Option<&Path>,
    layout: Option<LayoutArg>,
    speed_rpm: Option<f64>,
    method: TdcMethodArg,
    cycles: u64,
) -> Result<(), Failure> {
    let method_name = match method {
        TdcMethodArg::LossAngle => "loss_angle",
        TdcMethodArg::ModelFit => "model_fit",
    };
    // Run the automatic method over the whole data with a window that holds every cycle.
    let sets = vec![
        format!("tdc.method=\"{method_name}\""),
        "tdc.window_cycles=100000".to_string(),
    ];
    let (config, records) = match csv_path {
        Some(path) => {
            let (config, traces) = load_traces(cfg, path, layout, &sets)?;
            let speed = speed_rpm
                .or(config.raw.csv.speed_rpm)
                .ok_or_else(|| usage(anyhow!("give --speed-rpm or csv.speed_rpm")))?;
            let (records, _) = traces::to_records(&traces, &config, speed, None).map_err(usage)?;
            (config, records)
        }
        None => {
            let mut all = cfg.sets.clone();
            all.extend(sets);
            let config = Config::load(&cfg.config, &all).map_err(usage)?;
            let mut sim = Simulator::new(&config).map_err(usage)?;
            let mut records = Vec::new();
            for _ in 0..cycles {
                sim.next_cycle(&mut records);
            }
            (config, records)
        }
    };
    debug_assert!(config.tdc.method != TdcMethod::Static);
    let mut core = Core::new(&config).map_err(usage)?;
    let mut results = Vec::new();
    for r in &records {
        core.push(r, &mut results);
    }
    core.finish(&mut results);
    let last = results
        .last()
        .ok_or_else(|| runtime(anyhow!("no complete cycle in the data")))?;
    println!(
        "TDC by {method_name} over {} cycles{}:",
        results.len(),
        if method_name == "loss_angle" {
            format!(" (loss angle {} deg)", config.tdc.loss_angle_deg)
        } else {
            String::new()
        }
    );
    let mut offsets = Vec::new();
    for c in &last.cylinders {
        println!(
            "  cylinder {}: offset {:+.3} deg (std {:.3} deg per cycle, standard error {:.4} deg), dIMEPn/dtheta {} bar/deg",
            c.cylinder,
            c.tdc_offset_deg,
            c.tdc_offset_std_deg,
            c.tdc_offset_std_deg / (results.len().max(1) as f64).sqrt(),
            c.tdc_sensitivity_bar_per_deg
                .map_or("-".into(), |s| format!("{s:.3}"))
        );
        offsets.push(format!("{:.3}", c.tdc_offset_deg));
    }
    println!(
        "\nconfig lines:\n[tdc]\nmethod = \"static\"\noffset_deg = [{}]",
        offsets.join(", ")
    );
    Ok(())
}

fn demo(config: &Config, duration_s: Option<f64>, fast: bool) -> Result<(), Failure> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("cannot install the Ctrl-C handler")
            .map_err(runtime)?;
    }
    let mut sim = Simulator::new(config).map_err(usage)?;
    let mut core = Core::new(config).map_err(usage)?;
    eprintln!(
        "frictiond demo: simulated {}-cylinder rig, {:.3} l, in-process (shared memory and CAN come with the live daemon); Ctrl-C ends with a summary",
        config.engine.cylinders,
        config.engine.displacement_total_m3() * 1e3
    );
    let wall0 = Instant::now();
    let mut last_print = Instant::now() - Duration::from_secs(2);
    let mut records: Vec<Record> = Vec::new();
    let mut out = Vec::new();
    let mut all: Vec<CycleResult> = Vec::new();
    let mut t0_ns: Option<i64> = None;
    while !stop.load(Ordering::SeqCst) {
        records.clear();
        let truth = sim.next_cycle(&mut records);
        for r in &records {
            core.push(r, &mut out);
        }
        let t0 = *t0_ns.get_or_insert(truth.t_end_ns);
        let sim_s = (truth.t_end_ns - t0) as f64 * 1e-9;
        if !fast {
            let ahead = sim_s - wall0.elapsed().as_secs_f64();
            if ahead > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(ahead));
            }
        }
        for r in out.drain(..) {
            let due = if fast {
                r.cycle % 50 == 0
            } else {
                last_print.elapsed() >= Duration::from_secs(1)
            };
            if due {
                println!("{}", console::cycle_line(&r));
                last_print = Instant::now();
            }
            all.push(r);
        }
        if duration_s.is_some_and(|d| sim_s >= d) {
            break;
        }
    }
    core.finish(&mut all);
    io::stdout().flush().map_err(runtime)?;
    eprint!("\nfrictiond demo summary: {}", console::summary(&all));
    if let Some(line) = console::counters_line(&core.counters()) {
        eprintln!("  {line}");
    }
    Ok(())
}
