//! The `frictiond` binary: command-line parsing and the I/O edge around the library.
//!
//! Exit codes: 0 success, 1 runtime failure, 2 bad invocation or invalid config/input.

use std::io::{self, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use clap::{Parser, Subcommand, ValueEnum};

use frictiond::config::{Config, TdcMethod};
use frictiond::core::Core;
use frictiond::live;
use frictiond::record::Record;
use frictiond::recording::writer::{Metadata, Recorder};
use frictiond::result::CycleResult;
use frictiond::sim::Simulator;
use frictiond::sinks::{console, jsonl::JsonlSink};
use frictiond::sources::{csv, traces};

/// The embedded default config of `frictiond demo`.
const DEMO_CONFIG: &str = include_str!("../config/demo.toml");
/// The DBC file the embedded demo config names.
const DEMO_DBC: &str = include_str!("../config/frictiond.dbc");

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

/// What a trace file may lack, for `analyze`, `import` and `calibrate-tdc`.
#[derive(clap::Args, Clone, Copy)]
struct TraceArgs {
    /// File layout (default: csv.layout of the config, else wide).
    #[arg(long, value_enum)]
    layout: Option<LayoutArg>,
    /// Engine speed when the file has no time base (default: csv.speed_rpm).
    #[arg(long)]
    speed_rpm: Option<f64>,
    /// Constant flange torque when the file has no torque column (default: csv.torque_nm).
    #[arg(long)]
    torque_nm: Option<f64>,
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
        /// Record raw records and results into MCAP files in this folder.
        #[arg(long, default_value = "recordings")]
        record_dir: PathBuf,
        /// Do not record.
        #[arg(long)]
        no_record: bool,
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
        #[command(flatten)]
        trace: TraceArgs,
        /// Where the JSON Lines results go: a file, or `-` for stdout (the default).
        #[arg(long, default_value = "-")]
        results: String,
    },
    /// Re-processes recordings through the same core (several files: one campaign, in order).
    Replay {
        /// The recordings (MCAP).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Process with this config (the same rig) instead of the recording's own.
        #[arg(long, short)]
        config: Option<PathBuf>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Where the JSON Lines results go: a file, or `-` for stdout.
        #[arg(long)]
        results: Option<String>,
        /// Write the raw records and the new results into a new recording.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Pace at this multiple of the recorded speed (1.0 = as recorded); default: as fast
        /// as possible.
        #[arg(long)]
        rate: Option<f64>,
    },
    /// Converts CSV traces or a candump log into an MCAP recording.
    Import {
        /// The config of the rig (for CSV: geometry, channels; written into the recording).
        #[command(flatten)]
        cfg: ConfigArgs,
        /// CSV traces (wide or long).
        #[arg(long, conflicts_with = "candump")]
        csv: Option<PathBuf>,
        /// A `candump -l` log.
        #[arg(long)]
        candump: Option<PathBuf>,
        #[command(flatten)]
        trace: TraceArgs,
        /// The recording to write.
        #[arg(long, short)]
        out: PathBuf,
    },
    /// Writes a readable, indexed file of everything recoverable from a damaged recording.
    Recover {
        input: PathBuf,
        #[arg(long, short)]
        out: PathBuf,
    },
    /// Determines the TDC offset of every cylinder from motored cycles and prints the config
    /// lines to use.
    CalibrateTdc {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// Motored traces (CSV); without it, the config's simulator provides the cycles.
        #[arg(long)]
        csv: Option<PathBuf>,
        #[command(flatten)]
        trace: TraceArgs,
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
            eprintln!("error: {}", message_of(&f.error));
            ExitCode::from(f.code)
        }
    }
}

/// An error and its causes in one line, each cause once (many of our errors already name
/// their source in their own message).
fn message_of(error: &anyhow::Error) -> String {
    let mut text = error.to_string();
    for cause in error.chain().skip(1) {
        let c = cause.to_string();
        if !text.contains(&c) {
            text.push_str(": ");
            text.push_str(&c);
        }
    }
    text
}

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Demo {
            config,
            sets,
            duration_s,
            fast,
            record_dir,
            no_record,
        } => {
            let (name, text, config) = match &config {
                Some(path) => (
                    path.display().to_string(),
                    std::fs::read_to_string(path)
                        .with_context(|| format!("{}: cannot read", path.display()))
                        .map_err(usage)?,
                    Config::load(path, &sets).map_err(usage)?,
                ),
                None => {
                    let dbc = [frictiond::config::DbcSource {
                        name: "frictiond.dbc".into(),
                        origin: "frictiond.dbc".into(),
                        text: DEMO_DBC.into(),
                    }];
                    let config = Config::from_toml_str_with_dbc(
                        DEMO_CONFIG,
                        Path::new("demo.toml"),
                        &sets,
                        &dbc,
                    )
                    .map_err(usage)?;
                    ("demo.toml".to_string(), DEMO_CONFIG.to_string(), config)
                }
            };
            let record = (!no_record).then_some(record_dir);
            demo(&config, (&name, &text), duration_s, fast, record)
        }
        Command::Replay {
            files,
            config,
            sets,
            results,
            out,
            rate,
        } => replay(
            &files,
            config.as_deref(),
            &sets,
            results.as_deref(),
            out,
            rate,
        ),
        Command::Import {
            cfg,
            csv,
            candump,
            trace,
            out,
        } => import(&cfg, csv.as_deref(), candump.as_deref(), &trace, &out),
        Command::Recover { input, out } => {
            let report = frictiond::recording::recover::recover(&input, &out).map_err(runtime)?;
            eprintln!("{}: {report:?}", out.display());
            Ok(())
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
            if let Some(map) = &config.signal_map {
                println!(
                    "  can: {} signal(s) mapped from {} DBC file(s)",
                    map.mapped_signals(),
                    config.dbc.len()
                );
            }
            Ok(())
        }
        Command::Analyze {
            cfg,
            csv,
            trace,
            results,
        } => analyze(&cfg, &csv, &trace, &results),
        Command::CalibrateTdc {
            cfg,
            csv,
            trace,
            method,
            cycles,
        } => calibrate_tdc(&cfg, csv.as_deref(), &trace, method, cycles),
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

/// Loads a trace file as records: the config adapted to the file, and the speed and torque
/// the file lacks from the flags or the config's `[csv]` table.
fn load_trace_records(
    cfg: &ConfigArgs,
    path: &Path,
    trace: &TraceArgs,
    extra_sets: &[String],
) -> Result<(Config, csv::Traces, Vec<Record>, traces::Mapping), Failure> {
    let (config, traces) = load_traces(cfg, path, trace.layout, extra_sets)?;
    let speed = trace
        .speed_rpm
        .or(config.raw.csv.speed_rpm)
        .ok_or_else(|| {
            usage(anyhow!(
                "{}: the file has no time base: give --speed-rpm or csv.speed_rpm",
                path.display()
            ))
        })?;
    let torque = trace.torque_nm.or(config.raw.csv.torque_nm);
    let (records, mapping) = traces::to_records(&traces, &config, speed, torque).map_err(usage)?;
    Ok((config, traces, records, mapping))
}

fn analyze(
    cfg: &ConfigArgs,
    path: &Path,
    trace: &TraceArgs,
    results_to: &str,
) -> Result<(), Failure> {
    let started = Instant::now();
    let (config, traces, records, mapping) = load_trace_records(cfg, path, trace, &[])?;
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
    trace: &TraceArgs,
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
            let (config, _, records, _) = load_trace_records(cfg, path, trace, &sets)?;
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

fn demo(
    config: &Config,
    (config_name, config_text): (&str, &str),
    duration_s: Option<f64>,
    fast: bool,
    record_dir: Option<PathBuf>,
) -> Result<(), Failure> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("cannot install the Ctrl-C handler")
            .map_err(runtime)?;
    }
    let record = record_dir.map(|dir| live::RecordTo {
        dir,
        prefix: "demo".into(),
        options: config.recorder_options(),
        queue_capacity: 4096,
        attachments: vec![(
            config_name.to_string(),
            "application/toml".into(),
            config_text.as_bytes().to_vec(),
        )],
    });
    eprintln!(
        "frictiond demo: simulated {}-cylinder rig, {:.3} l, in process (shared memory and CAN come with the live daemon); {}; Ctrl-C ends with a summary",
        config.engine.cylinders,
        config.engine.displacement_total_m3() * 1e3,
        match &record {
            Some(r) => format!("recording into {}/", r.dir.display()),
            None => "not recording".into(),
        }
    );
    let options = live::LiveOptions {
        realtime: !fast,
        duration_s,
        record,
    };
    let mut all = console::RunSummary::default();
    let mut last_print = Instant::now() - Duration::from_secs(2);
    let stop_on_pipe = stop.clone();
    let summary = live::run_simulated(config, &options, &stop, |r| {
        let due = if fast {
            r.cycle % 50 == 0
        } else {
            last_print.elapsed() >= Duration::from_secs(1)
        };
        if due {
            // A closed stdout (`frictiond demo | head`) ends the run cleanly.
            if writeln!(io::stdout(), "{}", console::cycle_line(r)).is_err() {
                stop_on_pipe.store(true, Ordering::SeqCst);
            }
            last_print = Instant::now();
        }
        all.add(r);
    })
    .map_err(runtime)?;
    let _ = io::stdout().flush();
    eprint!("\nfrictiond demo summary: {}", all.render());
    if let Some(line) = console::counters_line(&summary.counters) {
        eprintln!("  {line}");
    }
    for n in &summary.notices {
        eprintln!("  {n}");
    }
    if let Some(l) = &summary.logger {
        eprintln!("  {}", console::logger_line(l));
    }
    Ok(())
}

fn replay(
    files: &[PathBuf],
    config_file: Option<&Path>,
    sets: &[String],
    results_to: Option<&str>,
    out: Option<PathBuf>,
    rate: Option<f64>,
) -> Result<(), Failure> {
    let started = Instant::now();
    if let Some(o) = out.as_ref().filter(|o| o.exists()) {
        return Err(usage(anyhow!(
            "{}: exists; a recording is never overwritten, choose another name",
            o.display()
        )));
    }
    let config = frictiond::replay::replay_config(files, config_file, sets).map_err(usage)?;
    let options = frictiond::replay::ReplayOptions { rate, out };
    let mut sink: Option<JsonlSink<Box<dyn Write>>> = match results_to {
        None => None,
        Some("-") => Some(JsonlSink::new(Box::new(io::BufWriter::new(io::stdout())))),
        Some(path) => Some(JsonlSink::new(Box::new(io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("{path}: cannot create the results file"))
                .map_err(runtime)?,
        )))),
    };
    let mut write_error: Option<io::Error> = None;
    let mut all = console::RunSummary::default();
    let progress = io::stderr().is_terminal();
    let summary = frictiond::replay::replay(
        files,
        &config,
        &options,
        |r| {
            if let Some(s) = &mut sink {
                if write_error.is_none() {
                    if let Err(e) = s.write(r) {
                        write_error = Some(e);
                    }
                }
            }
            all.add(r);
        },
        |p| {
            if progress {
                let dt = started.elapsed().as_secs_f64().max(1e-9);
                eprint!(
                    "\r  {:.1} s of record time, {} cycles, {:.0} cycles/s   ",
                    p.record_s,
                    p.cycles,
                    p.cycles as f64 / dt
                );
            }
        },
    )
    .map_err(runtime)?;
    if progress {
        eprintln!();
    }
    if let Some(s) = &mut sink {
        if let Err(e) = s.flush() {
            write_error.get_or_insert(e);
        }
    }
    if let Some(e) = write_error {
        if e.kind() != io::ErrorKind::BrokenPipe {
            return Err(runtime(anyhow!("cannot write the results: {e}")));
        }
    }
    let secs = started.elapsed().as_secs_f64();
    eprint!("replay: {}", all.render());
    eprintln!(
        "  {} records, {} pressure samples in {:.2} s ({:.1} M samples/s)",
        summary.records,
        summary.pressure_samples,
        secs,
        summary.pressure_samples as f64 / secs / 1e6
    );
    if let Some(line) = console::counters_line(&summary.counters) {
        eprintln!("  {line}");
    }
    for s in &summary.skipped {
        eprintln!("  skipped: {s}");
    }
    for f in &summary.out_files {
        eprintln!("  wrote {}", f.display());
    }
    match summary.stopped_by {
        Some(e) => Err(runtime(anyhow!("{e}"))),
        None => Ok(()),
    }
}

fn import(
    cfg: &ConfigArgs,
    csv_path: Option<&Path>,
    candump_path: Option<&Path>,
    trace: &TraceArgs,
    out: &Path,
) -> Result<(), Failure> {
    let (config, records) = match (csv_path, candump_path) {
        (Some(path), None) => {
            let (config, _, records, _) = load_trace_records(cfg, path, trace, &[])?;
            (config, records)
        }
        (None, Some(path)) => {
            let config = Config::load(&cfg.config, &cfg.sets).map_err(usage)?;
            let frames = frictiond::sources::candump::read_file(path).map_err(usage)?;
            (config, frames.into_iter().map(Record::Can).collect())
        }
        _ => return Err(usage(anyhow!("give exactly one of --csv and --candump"))),
    };
    if out.exists() {
        return Err(usage(anyhow!(
            "{}: exists; a recording is never overwritten, choose another name",
            out.display()
        )));
    }
    let mut recorder = Recorder::create_at(
        out,
        &config.recorder_options(),
        &Metadata::from_config(&config),
    )
    .map_err(runtime)?;
    for d in &config.dbc {
        recorder
            .attach(&d.name, live::DBC_MEDIA_TYPE, d.text.as_bytes())
            .map_err(runtime)?;
    }
    let mut sequencer = frictiond::sequencer::Sequencer::new();
    let n = records.len();
    for r in records {
        let s = sequencer.assign(r);
        recorder.write_raw(s.seq, &s.record).map_err(runtime)?;
    }
    let (_, written) = recorder.finish_as(out).map_err(runtime)?;
    for f in &written {
        eprintln!("wrote {} ({n} records)", f.display());
    }
    Ok(())
}
