//! Configuration: the TOML file, `--set` overrides, and the validated [`Config`].
//!
//! Loading goes through three steps, as in vector: the text is parsed into a TOML document
//! and the `--set key.path=value` overrides are applied to it ([`overrides`]); the document is
//! deserialized into [`raw::RawConfig`] (every table `deny_unknown_fields`, errors carry the
//! key path and the line); and [`Config::compile`] checks every value and reports *all*
//! problems at once, each with its key path, the offending value and its unit.

pub mod bearings;
mod mqtt;
pub mod overrides;
pub mod raw;
mod sections;
mod signals;
pub mod turbo;

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use thiserror::Error;

use crate::can_codec::dbc::{Dbc, DbcError, SignalMap};
use crate::core::spec::{Channel, CoreSpec, Engine, TraceSpec};
use crate::recording::writer::{json_fields, Metadata};
use crate::sinks::foxglove::FoxgloveSpec;
use crate::sinks::http::spec::{ControlToken, HttpSpec, MIN_TOKEN_LEN};
use raw::RawConfig;

/// One problem in a config, named by its key path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigProblem {
    pub key: String,
    pub message: String,
}

impl fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // "engine.conrod_mm = 30: must exceed ..." reads as the line of the file it names.
        if self.message.starts_with("= ") {
            write!(f, "{} {}", self.key, self.message)
        } else {
            write!(f, "{}: {}", self.key, self.message)
        }
    }
}

/// Every problem found while compiling a config.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub struct ConfigProblems(pub Vec<ConfigProblem>);

impl fmt::Display for ConfigProblems {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, p) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{p}")?;
        }
        Ok(())
    }
}

/// Why a config file could not be loaded.
#[derive(Debug, Error)]
pub enum LoadError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}:{column}: {message}")]
    Syntax {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{path}:{line}: key `{key}`: {message}")]
    Key {
        path: PathBuf,
        line: usize,
        key: String,
        message: String,
    },
    #[error("--set {arg}: {message}")]
    Override { arg: String, message: String },
    #[error("{path}: {count} problem(s):\n{problems}", count = problems.0.len())]
    Invalid {
        path: PathBuf,
        problems: ConfigProblems,
    },
}

/// Where a config comes from: a TOML file, or TOML text (a Python dict, say) that `origin`
/// names in messages and whose relative file names are taken from the folder of `origin`.
#[derive(Debug, Clone)]
pub enum ConfigSource {
    File(PathBuf),
    Text { text: String, origin: PathBuf },
}

impl ConfigSource {
    /// Reads, overrides and compiles the config ([`Config::load`]).
    pub fn load(&self, sets: &[String]) -> Result<Config, LoadError> {
        match self {
            ConfigSource::File(path) => Config::load(path, sets),
            ConfigSource::Text { text, origin } => Config::load_text(text, origin, sets),
        }
    }
}

/// One DBC file's text as the config carries it, so that the core decodes CAN frames without
/// reading a file, and a replay decodes them with the text the recording was made with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DbcSource {
    /// The `can.dbc_files` entry it stands for, as written there; also the name of its
    /// attachment in a recording.
    pub name: String,
    /// Where the text came from, for messages: the file read, or `RECORDING#NAME`.
    pub origin: PathBuf,
    pub text: String,
}

/// The DBC files a `[can]` table names, resolved against the config file's folder.
pub fn dbc_paths(config_path: &Path, can: &raw::RawCan) -> Vec<PathBuf> {
    let dir = config_path.parent().unwrap_or(Path::new(""));
    can.dbc_files
        .iter()
        .map(|f| {
            let p = Path::new(f);
            if p.is_absolute() {
                p.to_owned()
            } else {
                dir.join(p)
            }
        })
        .collect()
}

/// The `[can]` signal mapping compiled against the messages of `dbc`.
fn signal_map(dbc: &Dbc, can: &raw::RawCan, channels: &[Channel]) -> Result<SignalMap, DbcError> {
    let names: Vec<&str> = channels.iter().map(|c| c.name.as_str()).collect();
    SignalMap::new(dbc, &can.signals, &names)
}

/// A `[can]` mapping error as a problem of its key.
fn mapping_problem(e: DbcError) -> ConfigProblem {
    let text = e.to_string();
    let key = match &e {
        DbcError::UnknownMessage { key, .. }
        | DbcError::UnknownSignal { key, .. }
        | DbcError::UnknownChannel { key, .. }
        | DbcError::Unsupported { key, .. } => key.clone(),
        _ => "can".to_string(),
    };
    // The error's text starts with its key; the problem names the key once.
    let message = text
        .strip_prefix(key.as_str())
        .map(|m| m.trim_start_matches(':').trim_start().to_string())
        .unwrap_or(text);
    ConfigProblem { key, message }
}

/// A validated configuration. Every value in it has been checked.
#[derive(Debug, Clone)]
pub struct Config {
    /// The effective raw config (after overrides), for metadata and `--print`.
    pub raw: RawConfig,
    /// The pipeline core's spec.
    pub core: CoreSpec,
    pub sim: crate::sim::SimParams,
    pub http: HttpSpec,
    pub foxglove: FoxgloveSpec,
    pub bearings: bearings::BearingSpec,
    /// `[mqtt]` when enabled.
    pub mqtt: Option<crate::sinks::mqtt::MqttSpec>,
    /// How a time-sampled file's encoder signals become edges, when a channel is an
    /// `encoder_signal`.
    pub signals: Option<crate::sources::signals::SignalSpec>,
    /// The texts of the `can.dbc_files`, one per entry and in its order. Empty when the
    /// config was compiled without them ([`Config::from_toml_str`]).
    pub dbc: Vec<DbcSource>,
}

/// Checks the `[http]` table; a bad address is a problem and the default stands in for it.
fn compile_http(h: &raw::RawHttp, p: &mut Problems) -> HttpSpec {
    let listen = match h.listen.parse::<std::net::SocketAddr>() {
        Ok(a) => a,
        Err(_) => {
            p.push(
                "http.listen",
                format!(
                    "= {:?}: not a socket address; write IP:PORT, e.g. \"127.0.0.1:8080\" (port 0 picks a free one)",
                    h.listen
                ),
            );
            std::net::SocketAddr::from(([127, 0, 0, 1], 8080))
        }
    };
    if !(h.max_updates_hz.is_finite() && h.max_updates_hz > 0.0 && h.max_updates_hz <= 1000.0) {
        p.push(
            "http.max_updates_hz",
            format!(
                "= {}: must be a rate above 0 and at most 1000 updates a second",
                h.max_updates_hz
            ),
        );
    }
    if h.max_body_bytes == 0 {
        p.push(
            "http.max_body_bytes",
            "= 0: must be at least 1 byte (a request body larger than this is refused with 413)",
        );
    }
    if !(h.rate_limit_per_s.is_finite() && h.rate_limit_per_s > 0.0) {
        p.push(
            "http.rate_limit_per_s",
            format!(
                "= {}: must be a rate above 0 requests a second per client address (the operator page makes about 2.5)",
                h.rate_limit_per_s
            ),
        );
    }
    if h.rate_burst_requests == 0 {
        p.push(
            "http.rate_burst_requests",
            "= 0: must be at least 1 request",
        );
    }
    if h.max_connections == 0 {
        p.push("http.max_connections", "= 0: must be at least 1 connection");
    }
    if h.max_websocket_clients == 0 || h.max_websocket_clients >= h.max_connections.max(1) {
        p.push(
            "http.max_websocket_clients",
            format!(
                "= {}: must be at least 1 and less than http.max_connections ({}), so that streams leave connections for the page's requests",
                h.max_websocket_clients, h.max_connections
            ),
        );
    }
    let control_token = match (&h.control.enabled, &h.control.token_file) {
        (false, _) => None,
        (true, None) => {
            p.push(
                "http.control.token_file",
                "missing: the control endpoints are enabled, so they need a token file",
            );
            None
        }
        (true, Some(path)) => match std::fs::read_to_string(path) {
            Ok(t) if t.trim().chars().count() >= MIN_TOKEN_LEN => {
                Some(ControlToken::new(t.trim().to_string()))
            }
            Ok(t) => {
                p.push(
                    "http.control.token_file",
                    format!(
                        "= {:?}: the token has {} characters; use at least {MIN_TOKEN_LEN} (e.g. `openssl rand -hex 16`)",
                        path.display().to_string(),
                        t.trim().chars().count()
                    ),
                );
                None
            }
            Err(e) => {
                p.push(
                    "http.control.token_file",
                    format!("= {:?}: cannot read it: {e}", path.display().to_string()),
                );
                None
            }
        },
    };
    HttpSpec {
        enabled: h.enabled,
        listen,
        max_updates_hz: h.max_updates_hz,
        disk_low_bytes: h.disk_low_mb.saturating_mul(1 << 20),
        max_body_bytes: h.max_body_bytes,
        rate_limit_per_s: h.rate_limit_per_s,
        rate_burst_requests: h.rate_burst_requests,
        max_connections: h.max_connections,
        max_websocket_clients: h.max_websocket_clients,
        control_token,
    }
}

/// Checks `[steady]`.
fn check_steady(s: &crate::core::steady::SteadyBands, p: &mut Problems) {
    if s.cycles == 0 {
        p.push("steady.cycles", "= 0: the window needs at least one cycle");
    }
    for (key, v) in [
        ("steady.speed_band_rpm", s.speed_band_rpm),
        ("steady.pmax_band_bar", s.pmax_band_bar),
        (
            "steady.intake_pressure_band_bar",
            s.intake_pressure_band_bar,
        ),
        ("steady.temperature_band_c", s.temperature_band_c),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            p.push(key, format!("= {v}: must be a width of 0 or more"));
        }
    }
}

/// Checks the `[foxglove]` table; a bad address is a problem and the default stands in for it.
fn compile_foxglove(f: &raw::RawFoxglove, p: &mut Problems) -> FoxgloveSpec {
    let listen = match f.listen.parse::<std::net::SocketAddr>() {
        Ok(a) => a,
        Err(_) => {
            p.push(
                "foxglove.listen",
                format!(
                    "= {:?}: not a socket address; write IP:PORT, e.g. \"127.0.0.1:8765\" (port 0 picks a free one)",
                    f.listen
                ),
            );
            std::net::SocketAddr::from(([127, 0, 0, 1], 8765))
        }
    };
    FoxgloveSpec {
        enabled: f.enabled,
        listen,
    }
}

struct Problems(Vec<ConfigProblem>);

impl Problems {
    fn push(&mut self, key: impl Into<String>, message: impl Into<String>) {
        self.0.push(ConfigProblem {
            key: key.into(),
            message: message.into(),
        });
    }
    fn positive(&mut self, key: &str, v: f64, unit: &str) {
        if !(v.is_finite() && v > 0.0) {
            self.push(key, format!("= {v}: must be a positive number of {unit}"));
        }
    }
}

impl Config {
    /// Reads, overrides and compiles a config file, with the DBC files of `can.dbc_files`
    /// (relative to the config file's folder, or absolute).
    pub fn load(path: &Path, sets: &[String]) -> Result<Config, LoadError> {
        let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
            path: path.to_owned(),
            source,
        })?;
        Config::load_text(&text, path, sets)
    }

    /// [`Config::load`] of config text that `path` names in messages: its DBC, secret and
    /// certificate files are read relative to the folder of `path`.
    pub fn load_text(text: &str, path: &Path, sets: &[String]) -> Result<Config, LoadError> {
        let mut raw = overrides::parse_with_overrides(text, path, sets)?;
        // Like the DBC files, the secret and certificate files are relative to the config's
        // folder.
        let m = &mut raw.mqtt;
        for t in [
            &mut raw.http.control.token_file,
            &mut m.password_file,
            &mut m.ca_file,
            &mut m.cert_file,
            &mut m.key_file,
        ] {
            if let Some(t) = t.as_mut().filter(|t| t.is_relative()) {
                *t = path.parent().unwrap_or(Path::new("")).join(&*t);
            }
        }
        let files = dbc_paths(path, &raw.can);
        let mut dbc = Vec::with_capacity(files.len());
        for (name, file) in raw.can.dbc_files.iter().zip(files) {
            let text = std::fs::read_to_string(&file).map_err(|source| LoadError::Io {
                path: file.clone(),
                source,
            })?;
            dbc.push(DbcSource {
                name: name.clone(),
                origin: file,
                text,
            });
        }
        Config::compile_with_dbc(raw, Some(&dbc)).map_err(|problems| LoadError::Invalid {
            path: path.to_owned(),
            problems,
        })
    }

    /// Parses, overrides and compiles config text; `path` is used in messages. No file is
    /// read: the DBC files are left unresolved ([`Config::dbc`] empty, no signal map), so
    /// CAN frames are only counted. [`Config::from_toml_str_with_dbc`] supplies their texts.
    pub fn from_toml_str(text: &str, path: &Path, sets: &[String]) -> Result<Config, LoadError> {
        let raw = overrides::parse_with_overrides(text, path, sets)?;
        Config::compile(raw).map_err(|problems| LoadError::Invalid {
            path: path.to_owned(),
            problems,
        })
    }

    /// Like [`Config::from_toml_str`], with the texts of the DBC files given: every
    /// `can.dbc_files` entry needs the source of that name.
    pub fn from_toml_str_with_dbc(
        text: &str,
        path: &Path,
        sets: &[String],
        dbc: &[DbcSource],
    ) -> Result<Config, LoadError> {
        let raw = overrides::parse_with_overrides(text, path, sets)?;
        Config::compile_with_dbc(raw, Some(dbc)).map_err(|problems| LoadError::Invalid {
            path: path.to_owned(),
            problems,
        })
    }

    /// Checks every value of a raw config and reports all problems at once; the DBC files
    /// stay unresolved.
    pub fn compile(raw: RawConfig) -> Result<Config, ConfigProblems> {
        Config::compile_with_dbc(raw, None)
    }

    /// Checks every value of a raw config and reports all problems at once. With `dbc`, each
    /// `can.dbc_files` entry is taken from the source of that name, parsed, and the `[can]`
    /// mapping compiled against the messages; `None` leaves the DBC files unresolved.
    pub fn compile_with_dbc(
        raw: RawConfig,
        dbc: Option<&[DbcSource]>,
    ) -> Result<Config, ConfigProblems> {
        let mut p = Problems(Vec::new());
        let e = &raw.engine;
        let (geometry, firing_order, tdc_phase_deg) = sections::compile_engine(e, &mut p);
        let encoder = sections::compile_encoder(&raw.encoder, &mut p);
        let channels = sections::compile_channels(&raw.channels, e.cylinders, &mut p);
        let signals = signals::compile_signals(
            &raw.encoder,
            &raw.channels,
            &channels,
            encoder.edges_per_rev,
            encoder.phase,
            &mut p,
        );
        let filter = sections::compile_filter(&raw.filter.pressure, encoder.edges_per_rev, &mut p);
        let tdc = sections::compile_tdc(&raw.tdc, &channels, e.cylinders, &mut p);
        let pegging = sections::compile_pegging(&raw.pegging, &channels, e.cylinders, &mut p);
        let friction = sections::compile_friction(&raw.friction, &channels, &mut p);
        let (dbc_sources, parsed) = sections::compile_can(&raw, &channels, dbc, &mut p);
        let cycle = sections::compile_cycle(&raw.cycle, &mut p);
        let limits = sections::compile_limits(&raw.limits, &mut p);
        sections::check_record(&raw.record, &mut p);
        sections::check_live(&raw.live, &mut p);
        sections::check_csv(&raw.csv, &mut p);
        sections::check_rig(&raw.rig, &mut p);
        for problem in crate::sim::validate(&raw.sim) {
            p.push(format!("sim.{}", problem.key), problem.message);
        }
        let http = compile_http(&raw.http, &mut p);
        check_steady(&raw.steady, &mut p);
        for (k, m) in raw.camshaft.validate() {
            p.push(format!("camshaft.{k}"), m);
        }
        for (k, m) in raw.combustion.validate() {
            p.push(format!("combustion.{k}"), m);
        }
        if raw.points.cycles == 0 {
            p.push("points.cycles", "= 0: a point averages at least one cycle");
        }
        let foxglove = compile_foxglove(&raw.foxglove, &mut p);
        let bearings = bearings::compile_bearings(&raw.bearings, &channels, &mut p);
        let mqtt = mqtt::compile_mqtt(&raw.mqtt, raw.rig.name.as_deref(), &mut p);

        let geometry = match geometry {
            Ok(g) if p.0.is_empty() => g,
            Ok(_) => return Err(ConfigProblems(p.0)),
            Err(err) => {
                if p.0.is_empty() {
                    p.push("engine", err.to_string());
                }
                return Err(ConfigProblems(p.0));
            }
        };
        let engine = Engine {
            geometry,
            cylinders: e.cylinders,
            firing_order,
            tdc_phase_deg,
        };
        let mut core = CoreSpec {
            engine,
            encoder,
            channels,
            filter,
            tdc,
            pegging,
            friction,
            cycle,
            limits,
            camshaft: raw.camshaft.clone(),
            combustion: e.fired.then(|| raw.combustion.clone()),
            steady: raw.steady.clone(),
            points: raw.points.clone(),
            traces: TraceSpec {
                every_cycles: raw.record.trace_every_cycles,
                decimation: raw.record.trace_decimation,
            },
            signal_map: None,
        };
        if let Some(parsed) = parsed {
            match signal_map(&parsed, &raw.can, &core.channels) {
                Ok(map) => core.signal_map = Some(Arc::new(map)),
                Err(e) => return Err(ConfigProblems(vec![mapping_problem(e)])),
            }
        }
        Ok(Config {
            core,
            sim: raw.sim.clone(),
            http,
            foxglove,
            bearings,
            mqtt,
            signals,
            raw,
            dbc: dbc_sources,
        })
    }

    /// The config's `[can]` signal mapping compiled against the messages of `dbc`.
    pub fn signal_map(&self, dbc: &Dbc) -> Result<SignalMap, DbcError> {
        signal_map(dbc, &self.raw.can, &self.core.channels)
    }

    /// The encoder of results into the `RESULTS_*` frames, from the DBC texts the config
    /// carries ([`Config::dbc`]).
    pub fn result_frames(&self) -> Result<crate::can_codec::results::ResultFrames, DbcError> {
        let mut dbc = Dbc::default();
        for src in &self.dbc {
            dbc.merge(Dbc::parse(&src.text, &src.origin)?)?;
        }
        crate::can_codec::results::ResultFrames::new(&dbc)
    }

    /// The results-over-CAN sender of `[can_out]`, or `None` when no interface is set.
    pub fn can_out(&self) -> Option<crate::sinks::can_results::CanOut> {
        crate::sinks::can_results::CanOut::new(&self.raw.can_out)
    }

    /// The metadata of a recording made with this config: `frictiond` (software and codec
    /// versions), `config` (the full effective config as TOML), `engine_geometry` and
    /// `tdc_calibration` (each key a config key, each value its JSON text).
    pub fn recording_metadata(&self) -> Metadata {
        let mut m = Metadata::with_versions();
        let toml_text = toml::to_string(&self.raw)
            .unwrap_or_else(|e| format!("# the config could not be written as TOML: {e}\n"));
        m.insert("config", [("toml", toml_text)]);
        m.insert("engine_geometry", json_fields(&self.raw.engine));
        let mut tdc = json_fields(&self.raw.tdc);
        tdc.insert(
            "offset_deg_per_cylinder".into(),
            serde_json::to_string(&self.core.tdc.offset_deg).unwrap_or_default(),
        );
        m.records.insert("tdc_calibration".into(), tdc);
        if let Some(partition) = self.partition() {
            m.insert(
                "rig",
                [
                    ("name", partition.rig),
                    ("campaign", partition.campaign),
                    ("stage", partition.stage),
                ],
            );
        }
        m
    }

    /// Where this rig's cycles and points go in a fleet dataset: `[rig] name` and `campaign`,
    /// and the stage of `[points] stage` ("full" when unset). `None` while the rig or the
    /// campaign has no name.
    pub fn partition(&self) -> Option<crate::sinks::dataset::Partition> {
        let rig = &self.raw.rig;
        Some(crate::sinks::dataset::Partition {
            rig: rig.name.clone()?,
            campaign: rig.campaign.clone()?,
            stage: self
                .raw
                .points
                .stage
                .clone()
                .unwrap_or_else(|| crate::sinks::dataset::DEFAULT_STAGE.to_string()),
        })
    }

    /// What a file input (`analyze`, `import`, `calibrate-tdc` of a time CSV or MDF4 file)
    /// needs: each channel's name in the file, its kind and unit, whether CAN or a constant
    /// feeds it, and the sampled encoder.
    pub fn file_spec(&self) -> crate::sources::sampled::FileSpec {
        let from_can: Vec<&str> = self
            .raw
            .can
            .signals
            .iter()
            .map(|s| s.channel.as_str())
            .collect();
        let channels = self
            .raw
            .channels
            .iter()
            .zip(&self.core.channels)
            .map(|(r, c)| crate::sources::sampled::FileChannel {
                name: c.name.clone(),
                source: r.source.clone().unwrap_or_else(|| c.name.clone()),
                kind: c.kind,
                unit: r.unit.clone(),
                converts: c.gain != 1.0 || c.offset != 0.0,
                from_can: from_can.contains(&c.name.as_str()),
            })
            .collect();
        crate::sources::sampled::FileSpec {
            channels,
            signals: self.signals.clone(),
            time_column: self
                .raw
                .csv
                .time_column
                .clone()
                .unwrap_or_else(|| "time_s".into()),
            filled: self
                .raw
                .csv
                .torque_nm
                .and(self.core.friction.torque_channel),
        }
    }

    /// The recorder settings of `[record]`.
    pub fn recorder_options(&self) -> crate::recording::writer::RecorderOptions {
        let r = &self.raw.record;
        crate::recording::writer::RecorderOptions {
            max_file_bytes: r.max_file_mb.saturating_mul(1 << 20),
            max_file_duration_ns: (r.max_file_duration_s * 1e9) as i64,
            zstd_level: r.zstd_level,
            ..Default::default()
        }
    }
}
