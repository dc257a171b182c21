//! The `frictiond` binary: command-line parsing and the I/O edge around the library.
//!
//! Exit codes: 0 success, 1 runtime failure, 2 bad invocation or invalid config/input.

use std::io::{self, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand, ValueEnum};

use frictiond::config::turbo::TurboConfig;
use frictiond::config::{Config, TdcMethod};
use frictiond::core::{tdc, Core};
use frictiond::daemon::emit::Emitter;
use frictiond::daemon::rig::{self, RigOptions};
use frictiond::daemon::{self, Shutdown};
use frictiond::live;
use frictiond::record::Record;
use frictiond::recording::writer::{Metadata, Recorder};
use frictiond::result::CycleResult;
use frictiond::sim::bearings::BearingTable;
use frictiond::sim::Simulator;
use frictiond::sinks::can_results::{CanOut, ResultFrames};

use frictiond::sinks::{console, foxglove, http, jsonl::JsonlSink};
use frictiond::sources::can::{self, CanPort};
use frictiond::sources::shm::ShmPublisher;
use frictiond::sources::{csv, traces};
use frictiond::systemd;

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
    #[arg(long, value_parser = positive)]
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
    Probe,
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
        #[arg(long, value_parser = positive)]
        duration_s: Option<f64>,
        /// Record raw records and results into MCAP files in this folder.
        #[arg(long, default_value = "recordings")]
        record_dir: PathBuf,
        /// Do not record.
        #[arg(long)]
        no_record: bool,
        /// Also write every result as JSON Lines here (`-`: stdout, instead of the lines).
        #[arg(long)]
        results: Option<String>,
        /// Skip the transports: the simulator feeds the core in process, as fast as it can
        /// (soak tests: an hour of the rig in half a minute).
        #[arg(long)]
        fast: bool,
        /// With `--fast`: write the simulated journal-bearing friction of every schedule
        /// hold as CSV here (one row per hold; see README "Friction campaigns").
        #[arg(long, requires = "fast")]
        bearings_csv: Option<PathBuf>,
        /// Write the simulator's ground truth of every cycle as JSON Lines here (`t_end_ns` as
        /// in the results, so a result and its truth share it).
        #[arg(long, conflicts_with = "fast")]
        truth: Option<PathBuf>,
    },
    /// The simulated turbocharger bearing-friction bench of a turbo config: writes its
    /// time-stamped samples as an MCAP recording and the truth of every hold.
    TurboSim {
        /// The turbo bench config (`[turbo]`, `[turbo_sim]`).
        #[arg(long, short)]
        config: PathBuf,
        /// The recording to write (MCAP; `/raw/scalar` samples, the config as metadata).
        #[arg(long, short)]
        out: PathBuf,
        /// Write the truth of every hold as JSON Lines here.
        #[arg(long)]
        truth: Option<PathBuf>,
    },
    /// Turbocharger bearing friction: steady speed steps of bench recordings averaged into
    /// points; P_f over speed per oil temperature as CSV and pictures.
    Turbo {
        /// The bench recordings (MCAP, as `turbo-sim` writes them).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// The turbo bench config (`[turbo]`); default: the one recorded in the first file.
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Where the table goes (`-`: stdout).
        #[arg(long, default_value = "-")]
        table: String,
        /// Also write every point as JSON Lines here.
        #[arg(long)]
        points: Option<PathBuf>,
        /// Also draw P_f and M_f over speed per oil temperature into this folder (SVG + PNG).
        #[arg(long)]
        pictures: Option<PathBuf>,
    },
    /// The live daemon on the rig: sample blocks over iceoryx2 and signals over SocketCAN
    /// through the core, recorded to MCAP, until SIGTERM or SIGINT.
    Run {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// Record into this folder instead of `live.record_dir`.
        #[arg(long)]
        record_dir: Option<PathBuf>,
        /// Do not record.
        #[arg(long)]
        no_record: bool,
        /// Also write every result as JSON Lines here (`-`: stdout, instead of the lines).
        #[arg(long)]
        results: Option<String>,
        /// Write the run's counters and latency as JSON to this file at the end.
        #[arg(long)]
        summary: Option<PathBuf>,
    },
    /// A simulated rig with known ground truth: publishes pressure and encoder blocks over
    /// iceoryx2 and flange torque and thermocouples as CAN frames, at real time.
    Sim {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// The SocketCAN interface for the CAN frames (default: the first of
        /// `live.can_interfaces`); without one, only the blocks are published.
        #[arg(long)]
        can: Option<String>,
        /// Stop after this many seconds of simulated time (default: until Ctrl-C).
        #[arg(long, value_parser = positive)]
        duration_s: Option<f64>,
        /// Write the ground truth of every cycle as JSON Lines here.
        #[arg(long)]
        truth: Option<PathBuf>,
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
        /// Where the operating points go as JSON Lines (one object per point, as on
        /// `/results/operating_point`): a file, or `-` for stdout.
        #[arg(long)]
        points: Option<String>,
        /// Write the raw records and the new results into a new recording.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Pace at this multiple of the recorded speed (1.0 = as recorded); default: as fast
        /// as possible.
        #[arg(long, value_parser = positive)]
        rate: Option<f64>,
        /// Re-emit the recorded CAN frames onto this SocketCAN interface at recorded pacing
        /// (like canplayer) instead of processing the recording.
        #[arg(long, value_name = "IFACE")]
        to_can: Option<String>,
        /// Re-emit the recorded sample and encoder blocks onto the config's iceoryx2 service
        /// (`live.shm_service`) at recorded pacing, instead of processing the recording.
        #[arg(long)]
        to_shm: bool,
    },
    /// Exports recordings as flat tables (CSV or Parquet, by the file name): the per-cycle
    /// results of replaying them through the core, and the operating points.
    Export {
        /// The recordings (MCAP; several files: one campaign, in order).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Process with this config (the same rig) instead of the recording's own.
        #[arg(long, short)]
        config: Option<PathBuf>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// The per-cycle table (`.csv` or `.parquet`).
        #[arg(long)]
        cycles: Option<PathBuf>,
        /// The operating-point table (`.csv` or `.parquet`).
        #[arg(long)]
        points: Option<PathBuf>,
        /// Export the points the live run logged (`/results/operating_point`) instead of
        /// those of the replay (which equal them unless --config or --set change the
        /// processing).
        #[arg(long)]
        recorded_points: bool,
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
        /// The method: the loss-angle method (needs tdc.loss_angle_deg), the model fit, or the
        /// TDC probe (needs a tdc_probe channel and tdc.probe_offset_deg).
        #[arg(long, value_enum, default_value = "model-fit")]
        method: TdcMethodArg,
        /// Simulated cycles when no CSV is given.
        #[arg(long, default_value_t = 200)]
        cycles: u64,
    },
    /// A friction map from recordings: operating points binned over speed x load (pmax) x
    /// oil temperature per stage; `map.csv` and pictures (SVG, PNG) in the output folder.
    Map {
        /// The recordings (MCAP); consecutive files with the same config are one run.
        #[arg(required = true)]
        recordings: Vec<PathBuf>,
        /// The output folder.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        bins: MapArgs,
    },
    /// The strip-down breakdown: valve train and piston group from the maps of the full
    /// engine and stage 0 and the simulated bearing friction.
    Breakdown {
        #[command(flatten)]
        inputs: BreakdownArgs,
        /// The output folder (`breakdown.csv`, pictures).
        #[arg(long)]
        out: PathBuf,
    },
    /// One self-contained HTML report of recordings: setup, operating points, FMEP trend,
    /// pressure traces and p-V loops, the friction map and (with its inputs) the breakdown.
    Report {
        #[arg(required = true)]
        recordings: Vec<PathBuf>,
        /// The HTML file to write.
        #[arg(long)]
        out: PathBuf,
        /// Also write every picture of the report as SVG and PNG into this folder.
        #[arg(long)]
        pictures: Option<PathBuf>,
        #[command(flatten)]
        bins: MapArgs,
        #[command(flatten)]
        breakdown: OptionalBreakdownArgs,
    },
}

/// How `map` and `report` bin operating points.
#[derive(clap::Args, Clone)]
struct MapArgs {
    /// Speed levels (rpm, comma separated); default: the observed levels.
    #[arg(long, value_delimiter = ',', value_parser = positive)]
    speed_levels: Option<Vec<f64>>,
    /// Load levels by peak cylinder pressure (bar); default: the observed levels.
    #[arg(long, value_delimiter = ',', value_parser = positive)]
    pmax_levels: Option<Vec<f64>>,
    /// Oil temperature levels (C); default: the nearest multiple of --temperature-step-c.
    #[arg(long, value_delimiter = ',')]
    temperature_levels: Option<Vec<f64>>,
    /// Width of the oil temperature bins when no levels are given (C).
    #[arg(long, default_value_t = 5.0, value_parser = positive)]
    temperature_step_c: f64,
    /// The oil temperature channel (default: the first whose name contains "oil").
    #[arg(long)]
    oil_channel: Option<String>,
}

impl MapArgs {
    fn spec(&self) -> frictiond::campaign::map::MapSpec {
        frictiond::campaign::map::MapSpec {
            speed_levels_rpm: self.speed_levels.clone(),
            load_levels_bar: self.pmax_levels.clone(),
            temperature_levels_c: self.temperature_levels.clone(),
            temperature_step_c: self.temperature_step_c,
            oil_channel: self.oil_channel.clone(),
            ..Default::default()
        }
    }
}

#[derive(clap::Args, Clone)]
struct BreakdownArgs {
    /// The map (map.csv) of the complete engine.
    #[arg(long)]
    full: PathBuf,
    /// The map of stage 0 (piston group removed).
    #[arg(long)]
    stage0: PathBuf,
    /// A further stage's map, in strip-down order (repeatable).
    #[arg(long = "stage", value_name = "NAME=MAP.csv")]
    stages: Vec<String>,
    /// Simulated bearing friction of the complete engine (CSV).
    #[arg(long)]
    bearings_full: PathBuf,
    /// Simulated bearing friction of stage 0 (CSV).
    #[arg(long)]
    bearings_stage0: PathBuf,
}

#[derive(clap::Args, Clone)]
struct OptionalBreakdownArgs {
    #[arg(long)]
    full: Option<PathBuf>,
    #[arg(long)]
    stage0: Option<PathBuf>,
    #[arg(long = "stage", value_name = "NAME=MAP.csv")]
    stages: Vec<String>,
    #[arg(long)]
    bearings_full: Option<PathBuf>,
    #[arg(long)]
    bearings_stage0: Option<PathBuf>,
}

/// A value that must be finite and greater than zero: a duration, a rate, a speed, a step.
/// Other numeric options (torque, temperatures) take any sign.
fn positive(text: &str) -> Result<f64, String> {
    let v: f64 = text.trim().parse().map_err(|e| format!("{e}"))?;
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err("must be a finite number greater than 0".into())
    }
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
    let cli = parse_cli();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("error: {}", message_of(&f.error));
            ExitCode::from(f.code)
        }
    }
}

/// The command line, where the value of every option may be a negative number: a motored
/// rig's flange torque is negative, so `--torque-nm -6.8` must read as a value, not as an
/// unknown option.
fn parse_cli() -> Cli {
    fn negative_values(command: clap::Command) -> clap::Command {
        command
            .mut_args(|a| {
                let takes_values = a.get_action().takes_values();
                // A list such as `-20,0,20` is no number as a whole, so lists take any value
                // that begins with a hyphen.
                let list = a.get_value_delimiter().is_some();
                a.allow_negative_numbers(takes_values && !list)
                    .allow_hyphen_values(takes_values && list)
            })
            .mut_subcommands(negative_values)
    }
    let matches = negative_values(Cli::command()).get_matches();
    Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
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
            record_dir,
            no_record,
            results,
            fast,
            bearings_csv,
            truth,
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
            let attachment = (name.as_str(), text.as_str());
            if fast {
                demo_fast(
                    &config,
                    attachment,
                    duration_s,
                    record,
                    results.as_deref(),
                    bearings_csv.as_deref(),
                )
            } else {
                demo(
                    &config,
                    attachment,
                    duration_s,
                    record,
                    results.as_deref(),
                    truth.as_deref(),
                )
            }
        }
        Command::Run {
            cfg,
            record_dir,
            no_record,
            results,
            summary,
        } => {
            let config = Config::load(&cfg.config, &cfg.sets).map_err(usage)?;
            let dir = record_dir.unwrap_or_else(|| PathBuf::from(&config.raw.live.record_dir));
            let record = (!no_record).then(|| record_to(&config, dir, "frictiond", &cfg.config));
            run_daemon(&config, record, results.as_deref(), summary.as_deref())
        }
        Command::Sim {
            cfg,
            can,
            duration_s,
            truth,
        } => {
            let config = Config::load(&cfg.config, &cfg.sets).map_err(usage)?;
            sim(&config, can, duration_s, truth.as_deref())
        }
        Command::Replay {
            files,
            config,
            sets,
            results,
            points,
            out,
            rate,
            to_can,
            to_shm,
        } => {
            if to_can.is_some() || to_shm {
                replay_to_live(&files, config.as_deref(), &sets, to_can, to_shm, rate)
            } else {
                replay(
                    &files,
                    config.as_deref(),
                    &sets,
                    results.as_deref(),
                    points.as_deref(),
                    out,
                    rate,
                )
            }
        }
        Command::Export {
            files,
            config,
            sets,
            cycles,
            points,
            recorded_points,
        } => export(
            &files,
            config.as_deref(),
            &sets,
            cycles.as_deref(),
            points.as_deref(),
            recorded_points,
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
            print!("{report}");
            Ok(())
        }
        Command::TurboSim { config, out, truth } => turbo_sim(&config, &out, truth.as_deref()),
        Command::Turbo {
            files,
            config,
            table,
            points,
            pictures,
        } => turbo(
            &files,
            config.as_deref(),
            &table,
            points.as_deref(),
            pictures.as_deref(),
        ),
        Command::Validate { cfg } => {
            let text = std::fs::read_to_string(&cfg.config).unwrap_or_default();
            if frictiond::config::turbo::is_turbo_config(&text) {
                if !cfg.sets.is_empty() {
                    return Err(usage(anyhow!(
                        "{}: --set does not apply to a turbo bench config",
                        cfg.config.display()
                    )));
                }
                let t = TurboConfig::from_toml_str(&text, &cfg.config.display().to_string())
                    .map_err(|e| usage(anyhow!(e)))?;
                println!(
                    "{}: valid turbo bench config ({} speed steps, {:.0} s)",
                    cfg.config.display(),
                    t.turbo_sim.steps.len(),
                    t.turbo_sim.duration_s()
                );
                return Ok(());
            }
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
        Command::Map {
            recordings,
            out,
            bins,
        } => campaign_map(&recordings, &out, &bins),
        Command::Breakdown { inputs, out } => campaign_breakdown(&inputs, &out),
        Command::Report {
            recordings,
            out,
            pictures,
            bins,
            breakdown,
        } => campaign_report(&recordings, &out, pictures.as_deref(), &bins, &breakdown),
    }
}

/// A campaign error with its exit code: bad input files are 2, the rest 1.
fn campaign_failure(e: frictiond::campaign::CampaignError) -> Failure {
    use frictiond::campaign::CampaignError as E;
    match e {
        E::Table { .. }
        | E::Input(_)
        | E::Replay(
            frictiond::replay::ReplayError::NoConfig { .. }
            | frictiond::replay::ReplayError::TurboRecording { .. },
        ) => usage(e),
        e => runtime(e),
    }
}

fn campaign_map(recordings: &[PathBuf], out: &Path, bins: &MapArgs) -> Result<(), Failure> {
    let o =
        frictiond::campaign::run_map(recordings, &bins.spec(), out).map_err(campaign_failure)?;
    for s in &o.map.skipped {
        eprintln!("note: left out: {s}");
    }
    eprintln!(
        "map: {} bin(s) from {} recording(s); wrote {} file(s) into {}",
        o.map.rows.len(),
        recordings.len(),
        o.files.len(),
        out.display()
    );
    Ok(())
}

fn stage_paths(stages: &[String]) -> Result<Vec<(String, PathBuf)>, Failure> {
    stages
        .iter()
        .map(|s| match s.split_once('=') {
            Some((n, p)) if !n.is_empty() && !p.is_empty() => Ok((n.to_string(), PathBuf::from(p))),
            _ => Err(usage(anyhow!("--stage {s}: expected NAME=MAP.csv"))),
        })
        .collect()
}

fn campaign_breakdown(a: &BreakdownArgs, out: &Path) -> Result<(), Failure> {
    let paths = frictiond::campaign::BreakdownPaths {
        full: a.full.clone(),
        stage0: a.stage0.clone(),
        stages: stage_paths(&a.stages)?,
        bearings_full: a.bearings_full.clone(),
        bearings_stage0: a.bearings_stage0.clone(),
    };
    let input = paths.read().map_err(campaign_failure)?;
    let o = frictiond::campaign::run_breakdown(&input, Some(out)).map_err(campaign_failure)?;
    for s in &o.breakdown.unmatched {
        eprintln!("note: not split: {s}");
    }
    eprintln!(
        "breakdown: {} point(s); wrote {} file(s) into {}",
        o.breakdown.rows.len(),
        o.files.len(),
        out.display()
    );
    Ok(())
}

fn campaign_report(
    recordings: &[PathBuf],
    out: &Path,
    pictures: Option<&Path>,
    bins: &MapArgs,
    b: &OptionalBreakdownArgs,
) -> Result<(), Failure> {
    let given = [
        b.full.is_some(),
        b.stage0.is_some(),
        b.bearings_full.is_some(),
        b.bearings_stage0.is_some(),
    ];
    let input = match (&b.full, &b.stage0, &b.bearings_full, &b.bearings_stage0) {
        (Some(full), Some(stage0), Some(bf), Some(b0)) => Some(
            frictiond::campaign::BreakdownPaths {
                full: full.clone(),
                stage0: stage0.clone(),
                stages: stage_paths(&b.stages)?,
                bearings_full: bf.clone(),
                bearings_stage0: b0.clone(),
            }
            .read()
            .map_err(campaign_failure)?,
        ),
        _ if given.iter().any(|g| *g) => {
            return Err(usage(anyhow!(
                "the breakdown needs all of --full, --stage0, --bearings-full and --bearings-stage0"
            )))
        }
        _ => None,
    };
    let (html, pics) = frictiond::campaign::run_report(recordings, &bins.spec(), input.as_ref())
        .map_err(campaign_failure)?;
    if let Some(dir) = pictures {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))
            .map_err(runtime)?;
        for p in &pics {
            frictiond::campaign::plot::write_picture(p, dir).map_err(runtime)?;
        }
    }
    std::fs::write(out, &html)
        .with_context(|| format!("{}: cannot write the report", out.display()))
        .map_err(runtime)?;
    eprintln!("report: {} ({} kB)", out.display(), html.len() / 1024);
    Ok(())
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
        TdcMethodArg::Probe => "probe",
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
    if results.is_empty() {
        return Err(runtime(anyhow!("no complete cycle in the data")));
    }
    // The systematic standard uncertainty of the method: the model fit's own (from the
    // independent reference), or the stated uncertainty of the given loss angle.
    let systematic_deg = |e: &tdc::TdcEstimate| match method {
        TdcMethodArg::ModelFit => tdc::model_fit_systematic_deg(e.loss_angle_deg),
        TdcMethodArg::LossAngle | TdcMethodArg::Probe => config.tdc.uncertainty_deg,
    };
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
    let mut losses = Vec::new();
    let mut failed = Vec::new();
    for (number, est) in core.tdc_estimators() {
        let (est, shift_deg) = est.expect("calibrate-tdc runs an automatic method");
        let refusals = est.refusals();
        let refused = refusals
            .nonzero()
            .map(|(r, n)| format!("{n} {} ({r})", r.name()))
            .collect::<Vec<_>>()
            .join(", ");
        let total = est.accepted() + refusals.total();
        let estimate = est.estimate().map(|mut e| {
            e.offset_deg += shift_deg;
            e
        });
        match estimate {
            Some(e) if e.cycles >= tdc::MIN_CALIBRATION_CYCLES => {
                let n = e.cycles as f64;
                let sys = systematic_deg(&e);
                let u_offset = e.expanded_uncertainty_deg(sys);
                let u_loss = 2.0 * (sys.powi(2) + e.loss_angle_std_deg.powi(2) / n).sqrt();
                println!(
                    "  cylinder {number}: offset {:+.3} deg (std {:.3} deg per cycle, standard error {:.4} deg, U {:.3} deg at k = 2), {} of {total} cycles",
                    e.offset_deg,
                    e.std_deg,
                    e.std_deg / n.sqrt(),
                    u_offset,
                    e.cycles,
                );
                // The probe measures no loss angle.
                if method_name != "probe" {
                    println!(
                        "      loss angle {:+.3} deg (peak before TDC; std {:.3} deg per cycle, U {:.3} deg at k = 2)",
                        e.loss_angle_deg, e.loss_angle_std_deg, u_loss,
                    );
                }
                if !refused.is_empty() {
                    println!("      refused: {refused}");
                }
                if let Some(s) = results
                    .last()
                    .and_then(|r| r.cylinders.iter().find(|c| c.cylinder == number))
                    .and_then(|c| c.tdc_sensitivity_bar_per_deg)
                {
                    println!("      dIMEPn/dtheta {s:.3} bar/deg");
                }
                offsets.push(format!("{:.3}", e.offset_deg));
                losses.push((e.loss_angle_deg, u_loss / 2.0));
            }
            e => {
                let got = e.map_or(0, |e| e.cycles);
                println!(
                    "  cylinder {number}: no calibration: {got} of {total} cycles gave an estimate, at least {} are needed; refused: {}",
                    tdc::MIN_CALIBRATION_CYCLES,
                    if refused.is_empty() { "none".to_string() } else { refused.clone() },
                );
                failed.push(format!(
                    "cylinder {number} ({got} of {total} cycles{}{})",
                    if refused.is_empty() {
                        ""
                    } else {
                        "; refused: "
                    },
                    refused
                ));
            }
        }
    }
    if !failed.is_empty() {
        return Err(runtime(anyhow!(
            "no TDC calibration (no config lines printed) for {}",
            failed.join(", ")
        )));
    }
    println!(
        "\nconfig lines (static offset):\n[tdc]\nmethod = \"static\"\noffset_deg = [{}]",
        offsets.join(", ")
    );
    if method_name == "model_fit" {
        let loss = losses.iter().map(|l| l.0).sum::<f64>() / losses.len() as f64;
        let u_std = losses.iter().map(|l| l.1).fold(0.0, f64::max);
        println!(
            "\nor, to follow the offset live by the loss-angle method with the implied loss angle:\n[tdc]\nmethod = \"loss_angle\"\nloss_angle_deg = {loss:.3}\nuncertainty_deg = {u_std:.3}"
        );
    }
    Ok(())
}

/// Where a live run records: the folder, the config's recorder settings and the config file
/// attached.
fn record_to(config: &Config, dir: PathBuf, prefix: &str, config_path: &Path) -> live::RecordTo {
    let text = std::fs::read(config_path).unwrap_or_default();
    live::RecordTo {
        dir,
        prefix: prefix.into(),
        options: config.recorder_options(),
        queue_capacity: config.raw.live.logger_queue_items,
        attachments: vec![(
            config_path.display().to_string(),
            "application/toml".into(),
            text,
        )],
    }
}

/// A shutdown signal that SIGINT and SIGTERM trigger.
fn shutdown_on_signals() -> Result<Shutdown, Failure> {
    let shutdown = Shutdown::new();
    let s = shutdown.clone();
    ctrlc::set_handler(move || s.trigger())
        .context("cannot install the SIGINT/SIGTERM handler")
        .map_err(runtime)?;
    Ok(shutdown)
}

/// Log lines (`tracing`) to stderr; `RUST_LOG` chooses the level (default: info).
fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(io::stderr)
        .try_init();
}

/// A JSON Lines results file (`-`: stdout).
fn results_sink(to: Option<&str>) -> Result<Option<JsonlSink<Box<dyn Write + Send>>>, Failure> {
    Ok(match to {
        None => None,
        Some("-") => Some(JsonlSink::new(Box::new(io::BufWriter::new(io::stdout())))),
        Some(path) => Some(JsonlSink::new(Box::new(io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("{path}: cannot create the results file"))
                .map_err(runtime)?,
        )))),
    })
}

/// The console side of a live run: one line a second, the summary at the end, the JSON
/// Lines results, and whatever runs when the sources are up.
struct LiveConsole<F: FnMut()> {
    summary: console::RunSummary,
    last_print: Instant,
    lines: bool,
    jsonl: Option<JsonlSink<Box<dyn Write + Send>>>,
    write_error: Option<io::Error>,
    on_ready: F,
    /// systemd's watchdog, pinged from the core's loop.
    watchdog: Option<frictiond::systemd::Watchdog>,
    /// The HTTP server's feed, when it runs.
    http: Option<http::HttpFeed>,
    /// The Foxglove server's feed, when it runs.
    foxglove: Option<foxglove::FoxgloveFeed>,
}

impl<F: FnMut()> LiveConsole<F> {
    fn new(jsonl: Option<JsonlSink<Box<dyn Write + Send>>>, to_stdout: bool, on_ready: F) -> Self {
        LiveConsole {
            summary: console::RunSummary::default(),
            last_print: Instant::now() - Duration::from_secs(2),
            lines: !to_stdout,
            jsonl,
            write_error: None,
            on_ready,
            watchdog: None,
            http: None,
            foxglove: None,
        }
    }

    fn finish(mut self) -> Result<console::RunSummary, Failure> {
        if let Some(s) = &mut self.jsonl {
            if let Err(e) = s.flush() {
                self.write_error.get_or_insert(e);
            }
        }
        match self.write_error {
            Some(e) if e.kind() != io::ErrorKind::BrokenPipe => {
                Err(runtime(anyhow!("cannot write the results: {e}")))
            }
            _ => Ok(self.summary),
        }
    }
}

impl<F: FnMut()> frictiond::daemon::Observer for LiveConsole<F> {
    fn ready(&mut self) {
        (self.on_ready)();
    }

    fn tick(&mut self, now: Instant) {
        if let Some(w) = &mut self.watchdog {
            if let Err(e) = w.tick(now) {
                tracing::warn!(error = %e, "systemd watchdog ping failed");
            }
        }
    }

    fn status(&mut self, status: &daemon::LiveStatus) {
        if let Some(h) = &self.http {
            h.status(status);
        }
    }

    fn record(&mut self, s: &frictiond::sequencer::Sequenced) {
        if let Some(f) = &mut self.foxglove {
            f.record(s);
        }
    }

    fn trace(&mut self, t: &frictiond::result::ProcessedTrace) {
        if let Some(h) = &self.http {
            h.trace(t);
        }
        if let Some(f) = &mut self.foxglove {
            f.trace(t);
        }
    }

    fn point(&mut self, p: &frictiond::result::OperatingPoint) {
        if let Some(f) = &mut self.foxglove {
            f.point(p);
        }
        if let Some(h) = &self.http {
            h.point(p);
        }
        // Every point gets its line (they come minutes apart); a closed stdout ends them.
        if self.lines && writeln!(io::stdout(), "{}", console::point_line(p)).is_err() {
            self.lines = false;
        }
    }

    fn result(&mut self, r: &CycleResult, _completed: Instant) {
        self.summary.add(r);
        if let Some(f) = &mut self.foxglove {
            f.result(r);
        }
        if let Some(h) = &self.http {
            h.result(r);
        }
        if let Some(s) = &mut self.jsonl {
            if self.write_error.is_none() {
                if let Err(e) = s.write(r) {
                    self.write_error = Some(e);
                }
            }
        }
        if self.lines && self.last_print.elapsed() >= Duration::from_secs(1) {
            // A closed stdout (`frictiond demo | head`) only ends the lines.
            if writeln!(io::stdout(), "{}", console::cycle_line(r)).is_err() {
                self.lines = false;
            }
            self.last_print = Instant::now();
        }
    }
}

/// The CAN ports of `live.can_interfaces` (`inprocess` only in `demo`).
fn can_ports(config: &Config) -> Result<Vec<CanPort>, Failure> {
    let names = &config.raw.live.can_interfaces;
    if names.is_empty() {
        return Ok(Vec::new());
    }
    if names.iter().any(|n| n == "inprocess") {
        return Err(usage(anyhow!(
            "live.can_interfaces: \"inprocess\" is the bus inside `frictiond demo`; a separate daemon cannot share it"
        )));
    }
    names
        .iter()
        .map(|n| {
            let port = kernel_port(&format!("live.can_interfaces = {names:?}"), n.clone())?;
            if !can::interface_exists(n) {
                tracing::warn!(interface = %n, "no such CAN interface yet; waiting for it to appear");
            }
            Ok(port)
        })
        .collect()
}

/// A SocketCAN port, or the error that this kernel has none (`what` names the setting).
fn kernel_port(what: &str, interface: String) -> Result<CanPort, Failure> {
    if !can::kernel_can_available() {
        return Err(runtime(anyhow!(
            "{what}: this kernel has no SocketCAN (AF_CAN is refused); load the can and can-raw modules (`frictiond demo` runs over an in-process bus instead)"
        )));
    }
    Ok(CanPort::Kernel { interface })
}

/// Starts the HTTP server of `[http]` (unless it is off) and prints its address; the
/// feed goes to the console, which hands it the results and the status. With `control`
/// (a run whose core takes commands) and `[http.control]` on, the control endpoints send
/// their commands to the returned receiver.
fn start_http<F: FnMut()>(
    config: &Config,
    sources: Vec<String>,
    console: &mut LiveConsole<F>,
    control: bool,
) -> Result<
    (
        Option<http::HttpServer>,
        Option<daemon::control::ControlReceiver>,
    ),
    Failure,
> {
    let spec = &config.http;
    if !spec.enabled {
        eprintln!("http: off (http.enabled = false)");
        return Ok((None, None));
    }
    let mut options = http::HttpOptions::from_config(config, sources);
    let mut receiver = None;
    match (&spec.control_token, control) {
        (Some(token), true) => {
            let (tx, rx) = daemon::control::channel();
            options.control = Some((token.clone(), tx));
            receiver = Some(rx);
            eprintln!("http: control endpoints on (token from http.control.token_file)");
        }
        (Some(_), false) => eprintln!("http: control endpoints off: this mode takes no commands"),
        (None, _) => {}
    }
    if let Some(w) = spec.exposure_warning() {
        eprintln!("warning: {w}");
        tracing::warn!("{w}");
    }
    let (server, feed) = match http::start(&options) {
        Ok(x) => x,
        // The measurement and the recording matter more than the page: the run goes on.
        Err(e @ http::HttpError::Bind { .. }) => {
            eprintln!("warning: {e}; running without the HTTP server");
            tracing::warn!("{e}; running without the HTTP server");
            return Ok((None, None));
        }
        Err(e) => return Err(runtime(e)),
    };
    eprintln!("http: listening on {}", server.page_url());
    console.http = Some(feed);
    Ok((Some(server), receiver))
}

/// Starts the Foxglove server of `[foxglove]` (unless it is off) and prints its address; the
/// feed goes to the console, which hands it the records, results and traces.
fn start_foxglove<F: FnMut()>(
    config: &Config,
    console: &mut LiveConsole<F>,
) -> Result<Option<foxglove::FoxgloveServer>, Failure> {
    let spec = &config.foxglove;
    if !spec.enabled {
        eprintln!("foxglove: off (foxglove.enabled = false)");
        return Ok(None);
    }
    if let Some(w) = spec.exposure_warning() {
        eprintln!("warning: {w}");
        tracing::warn!("{w}");
    }
    let (server, feed) = match foxglove::start(&foxglove::FoxgloveOptions::from_spec(spec)) {
        Ok(x) => x,
        // As with HTTP: the measurement and the recording go on without the live view.
        Err(e @ foxglove::FoxgloveError::Bind { .. }) => {
            eprintln!("warning: {e}; running without the Foxglove server");
            tracing::warn!("{e}; running without the Foxglove server");
            return Ok(None);
        }
        Err(e) => return Err(runtime(e)),
    };
    eprintln!("foxglove: {}", server.url());
    console.foxglove = Some(feed);
    Ok(Some(server))
}

/// Prints the end-of-run report of a live run.
fn print_run_summary(what: &str, all: &console::RunSummary, s: &frictiond::daemon::RunSummary) {
    let _ = io::stdout().flush();
    eprint!("\n{what} summary: {}", all.render());
    if let Some(line) = console::counters_line(&s.counters) {
        eprintln!("  {line}");
    }
    eprintln!(
        "  {} records, {} dropped at the core's queue; latency last record to result: p50 {:.0} us, p99 {:.0} us, max {:.0} us ({} cycles)",
        s.records, s.dropped, s.latency.p50_us, s.latency.p99_us, s.latency.max_us, s.latency.count
    );
    if let Some(shm) = &s.shm {
        eprintln!(
            "  shared memory: {} blocks, {} bad, {} version mismatches, {} gaps ({} blocks missed), {} resets, {} stale nodes removed",
            shm.blocks, shm.bad_blocks, shm.version_mismatches, shm.seq_gaps, shm.missed_blocks, shm.seq_resets, shm.stale_nodes_removed
        );
    }
    for c in &s.can {
        let n = c.counters.snapshot();
        eprintln!(
            "  CAN {}: {} frames ({} FD), {} error frames (bus-off {}, error-passive {}, warning {}), link down {} / up {}, {} dropped by the kernel, {} lagged, {} malformed",
            c.interface, n.frames, n.fd_frames, n.error_frames, n.bus_off, n.error_passive,
            n.error_warning, n.link_down, n.link_up, n.rx_overflow, n.lagged, n.malformed
        );
    }
    if let Some(c) = &s.results_to_can {
        let n = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
        eprintln!(
            "  results to CAN: {} results, {} frames sent, {} send errors, {} failed opens",
            n(&c.results),
            n(&c.frames_sent),
            n(&c.send_errors),
            n(&c.open_errors)
        );
    }
    for n in &s.notices {
        eprintln!("  {n}");
    }
    if let Some(l) = &s.logger {
        eprintln!("  {}", console::logger_line(l));
    }
}

fn write_summary_json(
    path: Option<&Path>,
    s: &frictiond::daemon::RunSummary,
) -> Result<(), Failure> {
    let Some(path) = path else { return Ok(()) };
    let json = serde_json::to_string_pretty(s).map_err(runtime)?;
    std::fs::write(path, json)
        .with_context(|| format!("{}: cannot write the summary", path.display()))
        .map_err(runtime)
}

fn run_daemon(
    config: &Config,
    record: Option<live::RecordTo>,
    results: Option<&str>,
    summary_to: Option<&Path>,
) -> Result<(), Failure> {
    init_logging();
    let shutdown = shutdown_on_signals()?;
    let mut inputs = daemon::Inputs {
        shm: Some(daemon::ShmInput::from_config(config)),
        can: can_ports(config)?,
        control: None,
    };
    let mut options = daemon::RunOptions::from_config(config, record);
    if let Some(out) = CanOut::from_config(config) {
        options.results_to_can = Some(daemon::ResultsToCan {
            port: kernel_port("can_out.interface", out.interface)?,
            encoder: ResultFrames::from_config(config).map_err(usage)?,
            period: out.period,
        });
    }
    let notifier = systemd::Notifier::from_env().map_err(usage)?;
    let watchdog = systemd::Watchdog::new(
        systemd::watchdog_interval().map_err(usage)?,
        notifier.clone(),
    );
    let priority = config.raw.live.realtime_priority;
    let mut console = LiveConsole::new(results_sink(results)?, results == Some("-"), || {
        // On the core thread, after the I/O and logger threads exist: only the core runs
        // with real-time priority.
        if priority > 0 {
            match systemd::set_realtime(priority) {
                Ok(()) => tracing::info!(priority, "core thread runs SCHED_FIFO"),
                Err(e) => tracing::warn!(error = %e, "real-time scheduling refused"),
            }
        }
        tracing::info!("sources up; processing");
        if let Err(e) = notifier.ready_with_status("sources up; processing") {
            tracing::warn!(error = %e, "cannot tell systemd we are ready");
        }
    });
    console.watchdog = Some(watchdog);
    let mut sources = vec![format!("shm {}", config.raw.live.shm_service)];
    sources.extend(
        config
            .raw
            .live
            .can_interfaces
            .iter()
            .map(|c| format!("can {c}")),
    );
    let (server, control) = start_http(config, sources, &mut console, true)?;
    inputs.control = control;
    let fox = start_foxglove(config, &mut console)?;
    tracing::info!(
        shm_service = %config.raw.live.shm_service,
        can = ?config.raw.live.can_interfaces,
        "frictiond run: starting"
    );
    let summary = daemon::run(config, &inputs, &options, &shutdown, &mut console);
    if let Some(s) = server {
        s.stop();
    }
    if let Some(f) = fox {
        f.stop();
    }
    let all = console.finish();
    let _ = systemd::Notifier::from_env().map(|n| n.stopping());
    let summary = summary.map_err(runtime)?;
    let all = all?;
    print_run_summary("frictiond run", &all, &summary);
    write_summary_json(summary_to, &summary)
}

fn sim(
    config: &Config,
    can_arg: Option<String>,
    duration_s: Option<f64>,
    truth: Option<&Path>,
) -> Result<(), Failure> {
    init_logging();
    let shutdown = shutdown_on_signals()?;
    let interface = can_arg.or_else(|| config.raw.live.can_interfaces.first().cloned());
    let can = interface
        .map(|name| kernel_port(&format!("CAN interface {name}"), name))
        .transpose()?;
    if can.is_none() && config.signal_map.is_some() {
        tracing::warn!(
            "no CAN interface (--can or live.can_interfaces): the [can]-mapped channels (torque, temperatures) are not sent"
        );
    }
    let options = RigOptions {
        shm_service: config.raw.live.shm_service.clone(),
        shm_root: config.raw.live.shm_root.as_ref().map(PathBuf::from),
        can,
        duration_s,
    };
    let mut truth_out = match truth {
        Some(path) => Some(io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("{}: cannot create the truth file", path.display()))
                .map_err(runtime)?,
        )),
        None => None,
    };
    tracing::info!(
        shm_service = %options.shm_service,
        can = ?options.can.as_ref().map(|c| c.interface().to_string()),
        "frictiond sim: publishing at real time"
    );
    let summary = rig::run_rig(config, &options, &shutdown, |t| {
        if let Some(w) = &mut truth_out {
            let _ = serde_json::to_writer(&mut *w, t).map(|_| w.write_all(b"\n"));
        }
    })
    .map_err(runtime)?;
    if let Some(w) = &mut truth_out {
        w.flush()
            .context("cannot write the truth file")
            .map_err(runtime)?;
    }
    eprintln!(
        "frictiond sim: {} cycles; {:?}",
        summary.cycles, summary.emitted
    );
    Ok(())
}

/// `demo --fast`: the simulator straight into the core, without pacing or transports.
fn demo_fast(
    config: &Config,
    (config_name, config_text): (&str, &str),
    duration_s: Option<f64>,
    record_dir: Option<PathBuf>,
    results: Option<&str>,
    bearings_csv: Option<&Path>,
) -> Result<(), Failure> {
    let shutdown = shutdown_on_signals()?;
    let record = record_dir.map(|dir| demo_record_to(config, dir, config_name, config_text));
    eprintln!(
        "frictiond demo --fast: simulated rig straight into the core, in process and as fast as it runs (no shared memory, no CAN); {}",
        recording_line(&record)
    );
    let options = live::LiveOptions { duration_s, record };
    let mut console = LiveConsole::new(results_sink(results)?, results == Some("-"), || {});
    let (server, _) = start_http(
        config,
        vec!["simulator in process".into()],
        &mut console,
        false,
    )?;
    let fox = start_foxglove(config, &mut console)?;
    let mut observed = WithTruth {
        inner: &mut console,
        bearings: BearingTable::new(),
    };
    let summary =
        live::run_simulated(config, &options, &shutdown, &mut observed).map_err(runtime)?;
    if let Some(path) = bearings_csv {
        std::fs::write(path, observed.bearings.csv())
            .with_context(|| format!("{}: cannot write the bearing table", path.display()))
            .map_err(runtime)?;
    }
    if let Some(s) = server {
        s.stop();
    }
    if let Some(f) = fox {
        f.stop();
    }
    let all = console.finish()?;
    let _ = io::stdout().flush();
    eprint!("\nfrictiond demo summary: {}", all.render());
    if let Some(line) = console::counters_line(&summary.counters) {
        eprintln!("  {line}");
    }
    if let Some(l) = &summary.logger {
        eprintln!("  {}", console::logger_line(l));
    }
    Ok(())
}

/// Where a live run records, for its first line.
fn recording_line(record: &Option<live::RecordTo>) -> String {
    match record {
        Some(r) => format!("recording into {}/", r.dir.display()),
        None => "not recording".into(),
    }
}

/// Where the demo records: the config and the DBC files attached.
fn demo_record_to(config: &Config, dir: PathBuf, name: &str, text: &str) -> live::RecordTo {
    live::RecordTo {
        dir,
        prefix: "demo".into(),
        options: config.recorder_options(),
        queue_capacity: config.raw.live.logger_queue_items,
        attachments: vec![(
            name.to_string(),
            "application/toml".into(),
            text.as_bytes().to_vec(),
        )],
    }
}

fn demo(
    config: &Config,
    (config_name, config_text): (&str, &str),
    duration_s: Option<f64>,
    record_dir: Option<PathBuf>,
    results: Option<&str>,
    truth: Option<&Path>,
) -> Result<(), Failure> {
    let shutdown = shutdown_on_signals()?;
    let mut truth_out = truth
        .map(|path| {
            std::fs::File::create(path)
                .map(io::BufWriter::new)
                .with_context(|| format!("{}: cannot create the truth file", path.display()))
                .map_err(runtime)
        })
        .transpose()?;
    // The demo's own iceoryx2 root and service, so that it never meets a daemon on this
    // machine.
    let pid = std::process::id();
    let shm_root = std::env::temp_dir().join(format!("frictiond-demo-{pid}"));
    std::fs::create_dir_all(&shm_root)
        .with_context(|| format!("{}: cannot create the iceoryx2 root", shm_root.display()))
        .map_err(runtime)?;
    let shm = daemon::ShmInput {
        service: format!("frictiond/demo-{pid}"),
        root: Some(shm_root.clone()),
    };
    let vcan = can::kernel_can_available() && can::interface_exists("vcan0");
    let port = if vcan {
        CanPort::Kernel {
            interface: "vcan0".into(),
        }
    } else {
        CanPort::InProcess(can::InProcessBus::new("inprocess0"))
    };
    let record = record_dir.map(|dir| demo_record_to(config, dir, config_name, config_text));
    eprintln!(
        "frictiond demo: simulated {}-cylinder rig, {:.3} l, at real time; blocks over iceoryx2 shared memory ({}), CAN over {}; {}; Ctrl-C ends with a summary",
        config.engine.cylinders,
        config.engine.displacement_total_m3() * 1e3,
        shm.service,
        if vcan {
            "SocketCAN vcan0".to_string()
        } else {
            "an in-process bus (this machine has no SocketCAN vcan0)".to_string()
        },
        recording_line(&record)
    );
    let mut inputs = daemon::Inputs {
        shm: Some(shm.clone()),
        can: vec![port.clone()],
        control: None,
    };
    let options = daemon::RunOptions::from_config(config, record);
    let rig_options = RigOptions {
        shm_service: shm.service.clone(),
        shm_root: shm.root.clone(),
        can: Some(port),
        duration_s,
    };
    let mut rig_thread = None;
    let mut console = LiveConsole::new(results_sink(results)?, results == Some("-"), || {
        // The rig starts once the daemon's sources are up, so nothing it sends is missed.
        let config = config.clone();
        let options = rig_options.clone();
        let stop = shutdown.clone();
        let mut truth_out = truth_out.take();
        rig_thread = Some(std::thread::spawn(move || {
            let mut written = Ok(());
            let r = rig::run_rig(&config, &options, &stop, |t| {
                if let (Some(w), Ok(())) = (&mut truth_out, &written) {
                    written = serde_json::to_writer(&mut *w, t)
                        .map_err(io::Error::from)
                        .and_then(|()| w.write_all(b"\n"));
                }
            });
            if let (Some(w), Ok(())) = (&mut truth_out, &written) {
                written = w.flush();
            }
            // What the rig sent is still on its way through the transports.
            std::thread::sleep(Duration::from_millis(300));
            stop.trigger();
            (r, written)
        }));
    });
    let sources = vec![
        format!("shm {}", shm.service),
        format!("can {}", inputs.can[0].interface()),
    ];
    let (server, control) = start_http(config, sources, &mut console, true)?;
    inputs.control = control;
    let fox = start_foxglove(config, &mut console)?;
    let summary = daemon::run(config, &inputs, &options, &shutdown, &mut console);
    shutdown.trigger();
    if let Some(s) = server {
        s.stop();
    }
    if let Some(f) = fox {
        f.stop();
    }
    let all = console.finish();
    let rig = rig_thread.take().map(|h| h.join());
    let _ = std::fs::remove_dir_all(&shm_root);
    let summary = summary.map_err(runtime)?;
    let all = all?;
    print_run_summary("frictiond demo", &all, &summary);
    match rig {
        Some(Ok((_, Err(e)))) => return Err(runtime(anyhow!("cannot write the truth file: {e}"))),
        Some(Ok((Ok(r), Ok(())))) => {
            eprintln!("  rig: {} cycles simulated; {:?}", r.cycles, r.emitted)
        }
        Some(Ok((Err(e), Ok(())))) => {
            return Err(runtime(anyhow!("the simulated rig failed: {e}")))
        }
        Some(Err(_)) => return Err(runtime(anyhow!("the simulated rig panicked"))),
        None => {}
    }
    Ok(())
}

fn replay_to_live(
    files: &[PathBuf],
    config_file: Option<&Path>,
    sets: &[String],
    to_can: Option<String>,
    to_shm: bool,
    rate: Option<f64>,
) -> Result<(), Failure> {
    init_logging();
    if rate.is_some_and(|r| r != 1.0) {
        return Err(usage(anyhow!(
            "--rate: re-emitting onto live transports runs at the recorded pacing (1.0) only, since the receiver's CAN timestamps are the kernel's"
        )));
    }
    let shutdown = shutdown_on_signals()?;
    let config = frictiond::replay::replay_config(files, config_file, sets).map_err(usage)?;
    let shm = if to_shm {
        let input = daemon::ShmInput::from_config(&config);
        Some(
            ShmPublisher::with_root(&input.service, 1 << 18, input.root.as_deref())
                .map_err(runtime)?,
        )
    } else {
        None
    };
    let port = to_can
        .map(|name| kernel_port(&format!("--to-can {name}"), name))
        .transpose()?;
    let mut emitter = Emitter::new(shm, port.as_ref(), None).map_err(runtime)?;
    let summary =
        frictiond::replay::re_emit(files, &mut emitter, &shutdown, |_| {}).map_err(runtime)?;
    eprintln!(
        "replay: {} records re-emitted: {:?}",
        summary.records,
        emitter.counters()
    );
    for s in &summary.skipped {
        eprintln!("  skipped: {s}");
    }
    match summary.stopped_by {
        Some(e) => Err(runtime(anyhow!("{e}"))),
        None => Ok(()),
    }
}

fn replay(
    files: &[PathBuf],
    config_file: Option<&Path>,
    sets: &[String],
    results_to: Option<&str>,
    points_to: Option<&str>,
    out: Option<PathBuf>,
    rate: Option<f64>,
) -> Result<(), Failure> {
    let started = Instant::now();
    if results_to == Some("-") && points_to == Some("-") {
        return Err(usage(anyhow!(
            "--results - and --points - would share stdout: send one of them to a file"
        )));
    }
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
    if let Some(to) = points_to {
        write_points_jsonl(to, &summary.points)?;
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
    eprintln!("  {} operating points", summary.points.len());
    for f in &summary.out_files {
        eprintln!("  wrote {}", f.display());
    }
    match summary.stopped_by {
        Some(e) => Err(runtime(anyhow!("{e}"))),
        None => Ok(()),
    }
}

/// `frictiond export`: the cycles of a replay and the operating points (the replay's, or
/// with `recorded_points` the logged ones) as CSV or Parquet tables.
fn export(
    files: &[PathBuf],
    config_file: Option<&Path>,
    sets: &[String],
    cycles_to: Option<&Path>,
    points_to: Option<&Path>,
    recorded_points: bool,
) -> Result<(), Failure> {
    use frictiond::sinks::table::{CycleTable, PointTable, TableFormat, TableWriter};
    if cycles_to.is_none() && points_to.is_none() {
        return Err(usage(anyhow!(
            "nothing to export: give --cycles OUT and/or --points OUT"
        )));
    }
    for to in [cycles_to, points_to].into_iter().flatten() {
        TableFormat::from_path(to).map_err(usage)?;
    }
    let config = frictiond::replay::replay_config(files, config_file, sets).map_err(usage)?;
    let cycle_table = CycleTable::from_config(&config);
    let mut cycles_out = match cycles_to {
        Some(path) => Some(TableWriter::create(path, cycle_table.columns()).map_err(runtime)?),
        None => None,
    };
    let mut write_error = None;
    let mut replayed_points = Vec::new();
    let mut summary = None;
    if cycles_out.is_some() || !recorded_points {
        let mut s = frictiond::replay::replay(
            files,
            &config,
            &frictiond::replay::ReplayOptions::default(),
            |r| {
                if let Some(w) = &mut cycles_out {
                    if write_error.is_none() {
                        if let Err(e) = w.write_row(&cycle_table.row(r)) {
                            write_error = Some(e);
                        }
                    }
                }
            },
            |_| {},
        )
        .map_err(runtime)?;
        if let Some(e) = write_error {
            return Err(runtime(e));
        }
        replayed_points = std::mem::take(&mut s.points);
        summary = Some(s);
    }
    if let Some(w) = cycles_out {
        let rows = w.finish().map_err(runtime)?;
        if let Some(path) = cycles_to {
            eprintln!("export: {rows} cycles to {}", path.display());
        }
    }
    if let Some(path) = points_to {
        let points = if recorded_points {
            frictiond::replay::operating_points(files).map_err(runtime)?
        } else {
            replayed_points
        };
        let table = PointTable::for_points(&config, &points);
        let mut w = TableWriter::create(path, table.columns()).map_err(runtime)?;
        for p in &points {
            w.write_row(&table.row(p)).map_err(runtime)?;
        }
        let rows = w.finish().map_err(runtime)?;
        eprintln!(
            "export: {rows} operating points ({}) to {}",
            if recorded_points {
                "as logged"
            } else {
                "replayed"
            },
            path.display()
        );
    }
    if let Some(s) = summary {
        for k in &s.skipped {
            eprintln!("  skipped: {k}");
        }
        if let Some(e) = s.stopped_by {
            return Err(runtime(anyhow!("{e}")));
        }
    }
    Ok(())
}

/// Writes operating points as JSON Lines to a file or (`-`) stdout.
fn write_points_jsonl(
    to: &str,
    points: &[frictiond::result::OperatingPoint],
) -> Result<(), Failure> {
    let mut out: Box<dyn Write> = match to {
        "-" => Box::new(io::BufWriter::new(io::stdout())),
        path => Box::new(io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("{path}: cannot create the points file"))
                .map_err(runtime)?,
        )),
    };
    let written = points.iter().try_for_each(|p| {
        let line = serde_json::to_string(p).map_err(io::Error::other)?;
        writeln!(out, "{line}")
    });
    match written.and_then(|()| out.flush()) {
        Err(e) if e.kind() != io::ErrorKind::BrokenPipe => Err(runtime(
            anyhow!(e).context(format!("{to}: cannot write the operating points")),
        )),
        _ => Ok(()),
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

/// An observer that hands everything on and collects the simulator's truth into the
/// bearing table.
struct WithTruth<'a, O> {
    inner: &'a mut O,
    bearings: BearingTable,
}

impl<O: daemon::Observer> daemon::Observer for WithTruth<'_, O> {
    fn ready(&mut self) {
        self.inner.ready()
    }
    fn result(&mut self, result: &CycleResult, completed: Instant) {
        self.inner.result(result, completed)
    }
    fn record(&mut self, record: &frictiond::sequencer::Sequenced) {
        self.inner.record(record)
    }
    fn trace(&mut self, trace: &frictiond::result::ProcessedTrace) {
        self.inner.trace(trace)
    }
    fn tick(&mut self, now: Instant) {
        self.inner.tick(now)
    }
    fn status(&mut self, status: &daemon::LiveStatus) {
        self.inner.status(status)
    }
    fn truth(&mut self, truth: &frictiond::sim::CycleTruth) {
        self.bearings.push(truth);
        self.inner.truth(truth)
    }
}

/// `frictiond turbo-sim`: the simulated bench into a recording, and its truth.
fn turbo_sim(config: &Path, out: &Path, truth: Option<&Path>) -> Result<(), Failure> {
    let c = TurboConfig::load(config).map_err(|e| usage(anyhow!(e)))?;
    let samples = c.turbo_sim.samples();
    let text = toml::to_string(&c).map_err(runtime)?;
    let files =
        frictiond::campaign::turbo::write_recording(out, &text, &samples).map_err(runtime)?;
    if let Some(path) = truth {
        let mut text = String::new();
        for h in c.turbo_sim.holds() {
            text.push_str(&serde_json::to_string(&h).map_err(runtime)?);
            text.push('\n');
        }
        std::fs::write(path, text)
            .with_context(|| format!("{}: cannot write", path.display()))
            .map_err(runtime)?;
    }
    eprintln!(
        "frictiond turbo-sim: {} samples, {} steps, {:.0} s into {}",
        samples.len(),
        c.turbo_sim.steps.len(),
        c.turbo_sim.duration_s(),
        files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

/// `frictiond turbo`: recordings → points → the P_f table.
fn turbo(
    files: &[PathBuf],
    config: Option<&Path>,
    table: &str,
    points: Option<&Path>,
    pictures: Option<&Path>,
) -> Result<(), Failure> {
    let (samples, recorded) = frictiond::campaign::turbo::read_recordings(files).map_err(usage)?;
    let c = match config {
        Some(path) => TurboConfig::load(path),
        None => TurboConfig::from_toml_str(
            &recorded,
            &format!("{} (recorded config)", files[0].display()),
        ),
    }
    .map_err(|e| usage(anyhow!(e)))?;
    let a = frictiond::core::turbo::analyze(&samples, &c.turbo);
    let csv = frictiond::core::turbo::table_csv(&a.points);
    if table == "-" {
        print!("{csv}");
    } else {
        std::fs::write(table, &csv)
            .with_context(|| format!("{table}: cannot write"))
            .map_err(runtime)?;
    }
    if let Some(path) = points {
        let mut text = String::new();
        for p in &a.points {
            text.push_str(&serde_json::to_string(p).map_err(runtime)?);
            text.push('\n');
        }
        std::fs::write(path, text)
            .with_context(|| format!("{}: cannot write", path.display()))
            .map_err(runtime)?;
    }
    if let Some(dir) = pictures {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))
            .map_err(runtime)?;
        let made = frictiond::campaign::turbo::pictures(&a.points).map_err(runtime)?;
        for p in &made {
            frictiond::campaign::plot::write_picture(p, dir).map_err(runtime)?;
        }
        eprintln!(
            "frictiond turbo: {} pictures into {}",
            2 * made.len(),
            dir.display()
        );
    }
    eprintln!(
        "frictiond turbo: {} samples, {} windows, {} points",
        samples.len(),
        a.windows.len(),
        a.points.len()
    );
    Ok(())
}
