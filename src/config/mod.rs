//! Configuration: the TOML file, `--set` overrides, and the validated [`Config`].
//!
//! Loading goes through three steps, as in vector: the text is parsed into a TOML document
//! and the `--set key.path=value` overrides are applied to it ([`overrides`]); the document is
//! deserialized into [`raw::RawConfig`] (every table `deny_unknown_fields`, errors carry the
//! key path and the line); and [`Config::compile`] checks every value and reports *all*
//! problems at once, each with its key path, the offending value and its unit.

pub mod overrides;
pub mod raw;
pub mod turbo;

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use thiserror::Error;

use crate::can_codec::dbc::{Dbc, DbcError, SignalMap};
use crate::core::kinematics::Geometry;
use crate::core::spec::{
    Channel, ChannelKind, CoreSpec, Cutoff, CycleSpec, Encoder, Engine, FilterSpec, FrictionSpec,
    Limits, Pegging, Phase, TdcMethod, TdcSpec, TraceSpec,
};
use crate::recording::writer::{json_fields, Metadata};
use crate::sinks::foxglove::FoxgloveSpec;
use crate::sinks::http::spec::{ControlToken, HttpSpec, MIN_TOKEN_LEN};
use raw::{RawConfig, ScalarOrList};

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

/// A channel kind by its config name, with the unit its values are in.
fn parse_channel_kind(s: &str) -> Option<(ChannelKind, &'static str)> {
    Some(match s {
        "cylinder_pressure" => (ChannelKind::CylinderPressure, "bar"),
        "manifold_pressure" => (ChannelKind::ManifoldPressure, "bar"),
        "reference_pressure" => (ChannelKind::ReferencePressure, "bar"),
        "torque" => (ChannelKind::Torque, "nm"),
        "temperature" => (ChannelKind::Temperature, "c"),
        "speed" => (ChannelKind::Speed, "rpm"),
        "cam_torque" => (ChannelKind::CamTorque, "nm"),
        "tdc_probe" => (ChannelKind::TdcProbe, "v"),
        _ => return None,
    })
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
        let mut raw = overrides::parse_with_overrides(&text, path, sets)?;
        // Like the DBC files, a relative token file is relative to the config's folder.
        if let Some(t) = raw
            .http
            .control
            .token_file
            .as_mut()
            .filter(|t| t.is_relative())
        {
            *t = path.parent().unwrap_or(Path::new("")).join(&*t);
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

        // Engine.
        let e = &raw.engine;
        if e.strokes != 4 {
            p.push(
                "engine.strokes",
                format!("= {}: only four-stroke engines are supported", e.strokes),
            );
        }
        if e.cylinders == 0 || e.cylinders > 24 {
            p.push(
                "engine.cylinders",
                format!("= {}: must be between 1 and 24", e.cylinders),
            );
        }
        p.positive("engine.bore_mm", e.bore_mm, "mm");
        p.positive("engine.stroke_mm", e.stroke_mm, "mm");
        let r_mm = e.stroke_mm / 2.0;
        if !(e.conrod_mm.is_finite() && e.conrod_mm > r_mm + e.pin_offset_mm.abs()) {
            p.push(
                "engine.conrod_mm",
                format!(
                    "= {}: must exceed the crank radius {} mm{}",
                    e.conrod_mm,
                    r_mm,
                    if e.pin_offset_mm != 0.0 {
                        format!(" plus the pin offset {} mm", e.pin_offset_mm.abs())
                    } else {
                        String::new()
                    }
                ),
            );
        }
        if !(e.compression_ratio.is_finite() && e.compression_ratio > 1.0) {
            p.push(
                "engine.compression_ratio",
                format!("= {}: must be greater than 1", e.compression_ratio),
            );
        }
        if !e.pin_offset_mm.is_finite() {
            p.push("engine.pin_offset_mm", "must be a finite number of mm");
        }
        let geometry = Geometry::new(
            e.bore_mm,
            e.stroke_mm,
            e.conrod_mm,
            e.pin_offset_mm,
            e.compression_ratio,
        );
        let n_cyl = e.cylinders.clamp(1, 24);
        let firing_order = e
            .firing_order
            .clone()
            .unwrap_or_else(|| (1..=n_cyl).collect());
        {
            let mut sorted = firing_order.clone();
            sorted.sort_unstable();
            if sorted != (1..=e.cylinders).collect::<Vec<_>>() {
                p.push(
                    "engine.firing_order",
                    format!(
                        "= {firing_order:?}: must name each of the {} cylinders once",
                        e.cylinders
                    ),
                );
            }
        }
        let firing_angles: Vec<f64> = match &e.firing_angles_deg {
            Some(a) => {
                if a.len() != firing_order.len() {
                    p.push(
                        "engine.firing_angles_deg",
                        format!(
                            "has {} entries: must have one per cylinder ({})",
                            a.len(),
                            firing_order.len()
                        ),
                    );
                }
                if a.first().copied().unwrap_or(0.0) != 0.0
                    || a.windows(2)
                        .any(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater))
                    || a.iter().any(|x| !(0.0..720.0).contains(x))
                {
                    p.push(
                        "engine.firing_angles_deg",
                        format!("= {a:?}: must start at 0 and rise strictly within [0, 720) deg"),
                    );
                }
                a.clone()
            }
            None => (0..firing_order.len())
                .map(|i| i as f64 * 720.0 / firing_order.len() as f64)
                .collect(),
        };
        let mut tdc_phase_deg = vec![0.0; n_cyl as usize];
        for (pos, &cyl) in firing_order.iter().enumerate() {
            if (1..=n_cyl).contains(&cyl) {
                tdc_phase_deg[cyl as usize - 1] = firing_angles.get(pos).copied().unwrap_or(0.0);
            }
        }

        // Encoder.
        let enc = &raw.encoder;
        if enc.ppr < 36 || enc.ppr > 7200 {
            p.push(
                "encoder.ppr",
                format!(
                    "= {}: must be between 36 and 7200 pulses per revolution",
                    enc.ppr
                ),
            );
        }
        if ![1, 2, 4].contains(&enc.edges_per_pulse) {
            p.push(
                "encoder.edges_per_pulse",
                format!("= {}: must be 1, 2 or 4", enc.edges_per_pulse),
            );
        }
        let edges_per_rev = enc.ppr.max(1) * enc.edges_per_pulse.max(1);
        let phase = match enc.phase.as_str() {
            "cam" => Phase::Cam,
            "pressure" => Phase::Pressure,
            other => {
                p.push(
                    "encoder.phase",
                    format!("= {other:?}: must be \"cam\" or \"pressure\""),
                );
                Phase::Cam
            }
        };
        for (k, v) in [
            ("encoder.index_deg", enc.index_deg),
            ("encoder.cam_deg", enc.cam_deg),
        ] {
            if !v.is_finite() {
                p.push(k, format!("= {v}: must be a finite angle in deg"));
            }
        }
        let encoder = Encoder {
            ppr: enc.ppr,
            edges_per_rev,
            step_deg: 360.0 / edges_per_rev as f64,
            index_deg: enc.index_deg.rem_euclid(360.0),
            phase,
            cam_deg: enc.cam_deg.rem_euclid(720.0),
        };

        // Channels.
        let mut channels = Vec::new();
        for (i, c) in raw.channels.iter().enumerate() {
            let key = |k: &str| format!("channels[{i}].{k}");
            let kind = match parse_channel_kind(&c.kind) {
                Some((kind, unit)) => {
                    if c.unit != unit {
                        p.push(
                            key("unit"),
                            format!(
                                "= {:?}: a {} channel is in {unit:?} after gain and offset",
                                c.unit, c.kind
                            ),
                        );
                    }
                    kind
                }
                None => {
                    p.push(key("kind"), format!("= {:?}: must be one of cylinder_pressure, manifold_pressure, reference_pressure, torque, temperature, speed, cam_torque, tdc_probe", c.kind));
                    ChannelKind::Temperature
                }
            };
            if c.name.is_empty() {
                p.push(key("name"), "must not be empty");
            }
            if raw.channels[..i].iter().any(|o| o.name == c.name) {
                p.push(key("name"), format!("= {:?}: used twice", c.name));
            }
            if kind == ChannelKind::CamTorque && raw.channels[..i].iter().any(|o| o.kind == c.kind)
            {
                p.push(
                    key("kind"),
                    "= \"cam_torque\": only one camshaft torque channel",
                );
            }
            if matches!(kind, ChannelKind::CylinderPressure | ChannelKind::TdcProbe) {
                match c.cylinder {
                    Some(k) if (1..=e.cylinders).contains(&k) => {}
                    other => p.push(
                        key("cylinder"),
                        format!(
                            "= {other:?}: a {} channel needs a cylinder 1..={}",
                            c.kind, e.cylinders
                        ),
                    ),
                }
            }
            if !(c.gain.is_finite() && c.gain != 0.0) {
                p.push(
                    key("gain"),
                    format!("= {}: must be finite and non-zero", c.gain),
                );
            }
            if !c.offset.is_finite() {
                p.push(key("offset"), format!("= {}: must be finite", c.offset));
            }
            if let Some(ms) = c.interval_ms {
                if !(ms.is_finite() && ms > 0.0 && ms <= 3_600_000.0) {
                    p.push(
                        key("interval_ms"),
                        format!("= {ms}: must be a positive interval up to 3600000 ms"),
                    );
                }
            }
            if let Some([lo, hi]) = c.range {
                if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
                    p.push(
                        key("range"),
                        format!("= [{lo}, {hi}]: low must be below high"),
                    );
                }
            }
            channels.push(Channel {
                name: c.name.clone(),
                kind,
                cylinder: c.cylinder,
                gain: c.gain,
                offset: c.offset,
                range: c.range,
                interval_ns: c.interval_ms.map(|ms| (ms * 1e6).round() as i64),
            });
        }
        let find = |name: &str| channels.iter().position(|c| c.name == name);
        for k in 1..=e.cylinders {
            let n = channels
                .iter()
                .filter(|c| c.kind == ChannelKind::CylinderPressure && c.cylinder == Some(k))
                .count();
            if n > 1 {
                p.push(
                    "channels",
                    format!("cylinder {k} has {n} cylinder_pressure channels: at most one"),
                );
            }
            let probes = channels
                .iter()
                .filter(|c| c.kind == ChannelKind::TdcProbe && c.cylinder == Some(k))
                .count();
            if probes > 1 {
                p.push(
                    "channels",
                    format!("cylinder {k} has {probes} tdc_probe channels: at most one"),
                );
            }
        }

        // Filter.
        let f = &raw.filter.pressure;
        let filter = if f.order == 0 {
            None
        } else {
            if f.order > 8 {
                p.push(
                    "filter.pressure.order",
                    format!("= {}: must be 0 (off) to 8", f.order),
                );
            }
            let cutoff = match (f.cutoff_hz, f.cutoff_orders) {
                (Some(hz), None) => {
                    p.positive("filter.pressure.cutoff_hz", hz, "Hz");
                    Cutoff::Hz(hz)
                }
                (None, Some(o)) => {
                    p.positive("filter.pressure.cutoff_orders", o, "engine orders");
                    let nyquist_orders = edges_per_rev as f64 / 2.0;
                    if o >= nyquist_orders {
                        p.push(
                            "filter.pressure.cutoff_orders",
                            format!("= {o}: must be below the Nyquist order {nyquist_orders}"),
                        );
                    }
                    Cutoff::Orders(o)
                }
                _ => {
                    p.push(
                        "filter.pressure",
                        "give exactly one of cutoff_hz and cutoff_orders when order > 0",
                    );
                    Cutoff::Orders(1.0)
                }
            };
            p.positive(
                "filter.pressure.redesign_tolerance_pct",
                f.redesign_tolerance_pct,
                "percent",
            );
            Some(FilterSpec {
                order: f.order.min(8),
                cutoff,
                redesign_tolerance_pct: f.redesign_tolerance_pct,
            })
        };

        // TDC.
        let t = &raw.tdc;
        let method = match t.method.as_str() {
            "static" => TdcMethod::Static,
            "loss_angle" => TdcMethod::LossAngle,
            "model_fit" => TdcMethod::ModelFit,
            "probe" => TdcMethod::Probe,
            other => {
                p.push(
                    "tdc.method",
                    format!("= {other:?}: must be \"static\", \"loss_angle\", \"model_fit\" or \"probe\""),
                );
                TdcMethod::Static
            }
        };
        if method == TdcMethod::Probe && !channels.iter().any(|c| c.kind == ChannelKind::TdcProbe) {
            p.push(
                "tdc.method",
                "= \"probe\": needs a channel of kind tdc_probe ([[channels]] with kind = \"tdc_probe\", unit = \"v\" and the cylinder it sits in)",
            );
        }
        if !(t.probe_offset_deg.is_finite() && t.probe_offset_deg.abs() <= 5.0) {
            p.push(
                "tdc.probe_offset_deg",
                format!("= {}: must be within +/-5 deg", t.probe_offset_deg),
            );
        }
        let offset_deg = match &t.offset_deg {
            ScalarOrList::Scalar(x) => vec![*x; n_cyl as usize],
            ScalarOrList::List(v) => {
                if v.len() != e.cylinders as usize {
                    p.push(
                        "tdc.offset_deg",
                        format!(
                            "has {} entries: give one offset for all cylinders or one per cylinder ({})",
                            v.len(),
                            e.cylinders
                        ),
                    );
                }
                let mut v = v.clone();
                v.resize(n_cyl as usize, 0.0);
                v
            }
        };
        if offset_deg.iter().any(|x| !x.is_finite() || x.abs() > 90.0) {
            p.push(
                "tdc.offset_deg",
                format!("= {offset_deg:?}: each offset must be finite and within +/-90 deg"),
            );
        }
        if !(t.loss_angle_deg.is_finite() && t.loss_angle_deg.abs() < 5.0) {
            p.push(
                "tdc.loss_angle_deg",
                format!("= {}: must be within +/-5 deg", t.loss_angle_deg),
            );
        }
        if t.window_cycles == 0 {
            p.push("tdc.window_cycles", "= 0: must be at least 1 cycle");
        }
        if !(t.uncertainty_deg.is_finite() && t.uncertainty_deg >= 0.0) {
            p.push(
                "tdc.uncertainty_deg",
                format!(
                    "= {}: must be zero or a positive angle in deg",
                    t.uncertainty_deg
                ),
            );
        }
        let tdc = TdcSpec {
            uncertainty_deg: t.uncertainty_deg,
            method,
            offset_deg,
            loss_angle_deg: t.loss_angle_deg,
            probe_offset_deg: t.probe_offset_deg,
            window_cycles: t.window_cycles.max(1),
        };

        // Pegging.
        let pg = &raw.pegging;
        let window = |p: &mut Problems, key: &str, w: Option<[f64; 2]>, default: [f64; 2]| {
            let w = w.unwrap_or(default);
            if !(w[0].is_finite() && w[1].is_finite() && w[0] < w[1]) {
                p.push(
                    key,
                    format!(
                        "= [{}, {}]: must be a rising pair of angles in deg",
                        w[0], w[1]
                    ),
                );
            }
            w
        };
        let pegging = match pg.method.as_str() {
            "none" => Pegging::None,
            "manifold" => {
                if !channels
                    .iter()
                    .any(|c| c.kind == ChannelKind::ManifoldPressure)
                {
                    p.push(
                        "pegging.method",
                        "= \"manifold\": needs a channel of kind manifold_pressure",
                    );
                }
                Pegging::Manifold {
                    window_deg: window(
                        &mut p,
                        "pegging.window_deg",
                        pg.window_deg,
                        [-190.0, -170.0],
                    ),
                }
            }
            "reference" => {
                let mut refs = Vec::new();
                for k in 1..=n_cyl {
                    let ch = match &pg.reference_channel {
                        Some(name) => find(name),
                        None => channels.iter().position(|c| {
                            c.kind == ChannelKind::ReferencePressure
                                && (c.cylinder == Some(k) || c.cylinder.is_none())
                        }),
                    };
                    match ch {
                        Some(i) => refs.push(i as u16),
                        None => {
                            p.push(
                                "pegging.reference_channel",
                                format!("no reference_pressure channel for cylinder {k}"),
                            );
                            refs.push(0);
                        }
                    }
                }
                Pegging::Reference {
                    window_deg: window(&mut p, "pegging.window_deg", pg.window_deg, [115.0, 125.0]),
                    channels: refs,
                }
            }
            "polytropic" => {
                if let Some(n) = pg.n.filter(|n| !(n.is_finite() && *n > 1.0 && *n < 1.7)) {
                    p.push(
                        "pegging.n",
                        format!("= {n}: a polytropic exponent between 1 and 1.7"),
                    );
                }
                Pegging::Polytropic {
                    angles_deg: window(
                        &mut p,
                        "pegging.angles_deg",
                        pg.angles_deg,
                        [-100.0, -60.0],
                    ),
                    n: pg.n,
                }
            }
            // The compression-stroke window comes from `angles_deg`, never from the manifold
            // window around BDC, where the volume hardly changes.
            "least_squares" => Pegging::LeastSquares {
                window_deg: window(&mut p, "pegging.angles_deg", pg.angles_deg, [-130.0, -60.0]),
            },
            "fixed" => {
                if !pg.fixed_bar.is_finite() || !pg.fixed_deg.is_finite() {
                    p.push(
                        "pegging.fixed_bar",
                        "fixed_bar and fixed_deg must be finite",
                    );
                }
                Pegging::Fixed {
                    bar: pg.fixed_bar,
                    deg: pg.fixed_deg,
                }
            }
            other => {
                p.push("pegging.method", format!("= {other:?}: must be one of none, manifold, reference, polytropic, least_squares, fixed"));
                Pegging::None
            }
        };

        // Friction.
        let fr = &raw.friction;
        let torque_channel = match &fr.torque_channel {
            None => None,
            Some(name) => match find(name) {
                Some(i) if channels[i].kind == ChannelKind::Torque => Some(i as u16),
                Some(_) => {
                    p.push(
                        "friction.torque_channel",
                        format!("= {name:?}: that channel is not of kind torque"),
                    );
                    None
                }
                None => {
                    p.push(
                        "friction.torque_channel",
                        format!("= {name:?}: no channel of that name"),
                    );
                    None
                }
            },
        };
        let flange_sign = match fr.flange_sign.as_str() {
            "engine_positive" => 1.0,
            "dyno_positive" => -1.0,
            other => {
                p.push(
                    "friction.flange_sign",
                    format!("= {other:?}: must be \"engine_positive\" or \"dyno_positive\""),
                );
                1.0
            }
        };
        if !(fr.flange_accuracy_class_pct.is_finite() && fr.flange_accuracy_class_pct >= 0.0) {
            p.push(
                "friction.flange_accuracy_class_pct",
                format!(
                    "= {}: must be zero or a positive percent",
                    fr.flange_accuracy_class_pct
                ),
            );
        }
        p.positive("friction.flange_nominal_nm", fr.flange_nominal_nm, "N m");
        if fr.window_cycles < 2 {
            p.push(
                "friction.window_cycles",
                format!("= {}: must be at least 2 cycles", fr.window_cycles),
            );
        }
        let friction = FrictionSpec {
            torque_channel,
            flange_sign,
            flange_accuracy_class_pct: fr.flange_accuracy_class_pct,
            flange_nominal_nm: fr.flange_nominal_nm,
            window_cycles: fr.window_cycles.max(2),
        };

        // CAN signals: every mapping names an existing channel, and the DBC files parse.
        for (i, m) in raw.can.signals.iter().enumerate() {
            if !channels.iter().any(|c| c.name == m.channel) {
                p.push(
                    format!("can.signals[{i}].channel"),
                    format!("= {:?}: no channel of that name", m.channel),
                );
            }
        }
        if !raw.can.signals.is_empty() && raw.can.dbc_files.is_empty() {
            p.push(
                "can.signals",
                "maps DBC signals, but can.dbc_files names no DBC file",
            );
        }
        let mut dbc_sources = Vec::new();
        let mut parsed: Option<Dbc> = None;
        if let Some(given) = dbc {
            let mut all = Dbc::default();
            let mut ok = true;
            for (i, name) in raw.can.dbc_files.iter().enumerate() {
                let key = format!("can.dbc_files[{i}]");
                let Some(src) = given.iter().find(|s| &s.name == name) else {
                    p.push(
                        key,
                        format!("= {name:?}: no text of this DBC file was supplied"),
                    );
                    ok = false;
                    continue;
                };
                match Dbc::parse(&src.text, &src.origin).and_then(|d| all.merge(d)) {
                    Ok(()) => dbc_sources.push(src.clone()),
                    Err(e) => {
                        p.push(key, e.to_string());
                        ok = false;
                    }
                }
            }
            if ok && !raw.can.dbc_files.is_empty() {
                parsed = Some(all);
            }
        }
        // Results out over CAN: the interface, the period, and the results messages.
        for (key, message) in crate::sinks::can_results::can_out_problems(
            &raw.can_out,
            raw.can.dbc_files.len(),
            parsed.as_ref(),
        ) {
            p.push(key, message);
        }

        // Cycle windows and limits.
        let cy = &raw.cycle;
        if !cy.start_deg.is_finite() {
            p.push("cycle.start_deg", "must be a finite angle in deg");
        }
        if !(cy.scalar_wait_ms.is_finite() && (0.0..=60_000.0).contains(&cy.scalar_wait_ms)) {
            p.push(
                "cycle.scalar_wait_ms",
                format!(
                    "= {}: must be between 0 and 60000 ms of record time",
                    cy.scalar_wait_ms
                ),
            );
        }
        if !(cy.slow_gap_intervals.is_finite() && cy.slow_gap_intervals >= 1.0) {
            p.push(
                "cycle.slow_gap_intervals",
                format!(
                    "= {}: must be a number of nominal intervals, at least 1",
                    cy.slow_gap_intervals
                ),
            );
        }
        for (k, w) in [
            ("cycle.n_comp_window_deg", cy.n_comp_window_deg),
            ("cycle.n_exp_window_deg", cy.n_exp_window_deg),
        ] {
            if w[0].partial_cmp(&w[1]) != Some(std::cmp::Ordering::Less) {
                p.push(k, format!("= [{}, {}]: must rise", w[0], w[1]));
            }
        }
        let l = &raw.limits;
        if l.pressure_min_bar.partial_cmp(&l.pressure_max_bar) != Some(std::cmp::Ordering::Less) {
            p.push(
                "limits.pressure_max_bar",
                format!(
                    "= {}: must exceed limits.pressure_min_bar = {}",
                    l.pressure_max_bar, l.pressure_min_bar
                ),
            );
        }
        p.positive("limits.speed_min_rpm", l.speed_min_rpm, "rpm");

        let rc = &raw.record;
        if rc.max_file_mb == 0 {
            p.push("record.max_file_mb", "= 0: a file needs at least 1 MB");
        }
        if !(rc.max_file_duration_s.is_finite() && rc.max_file_duration_s >= 1.0) {
            p.push(
                "record.max_file_duration_s",
                format!(
                    "= {}: at least 1 s of record time per file",
                    rc.max_file_duration_s
                ),
            );
        }
        if rc.zstd_level > 19 {
            p.push(
                "record.zstd_level",
                format!(
                    "= {}: zstd levels run from 0 (default) to 19",
                    rc.zstd_level
                ),
            );
        }
        let lv = &raw.live;
        if lv.shm_service.is_empty() {
            p.push("live.shm_service", "= \"\": needs a service name");
        }
        if lv.shm_root.as_deref() == Some("") {
            p.push(
                "live.shm_root",
                "= \"\": leave it out for iceoryx2's default",
            );
        }
        for (i, name) in lv.can_interfaces.iter().enumerate() {
            // IFNAMSIZ is 16 bytes including the terminating zero.
            if name.is_empty() || name.len() > 15 || name.contains(['/', ' ']) {
                p.push(
                    format!("live.can_interfaces[{i}]"),
                    format!(
                        "= {name:?}: not an interface name (1 to 15 characters, no '/' or space)"
                    ),
                );
            }
        }
        if lv.queue_records == 0 {
            p.push(
                "live.queue_records",
                "= 0: the queue needs room for one record",
            );
        }
        if lv.logger_queue_items == 0 {
            p.push(
                "live.logger_queue_items",
                "= 0: the queue needs room for one item",
            );
        }
        if lv.realtime_priority > 99 {
            p.push(
                "live.realtime_priority",
                format!(
                    "= {}: SCHED_FIFO priorities are 1 to 99 (0: off)",
                    lv.realtime_priority
                ),
            );
        }
        if raw.record.trace_decimation == 0 {
            p.push(
                "record.trace_decimation",
                "= 0: keep every n-th sample, n at least 1",
            );
        }
        if let Some(l) = &raw.csv.layout {
            if l != "wide" && l != "long" {
                p.push(
                    "csv.layout",
                    format!("= {l:?}: must be \"wide\" or \"long\""),
                );
            }
        }
        if let Some(s) = raw.csv.speed_rpm {
            p.positive("csv.speed_rpm", s, "rpm");
        }
        if let Some(t) = raw.csv.torque_nm {
            if !t.is_finite() {
                p.push(
                    "csv.torque_nm",
                    format!("= {t}: must be a finite torque in N m"),
                );
            }
        }
        for problem in crate::sim::validate(&raw.sim) {
            p.push(format!("sim.{}", problem.key), problem.message);
        }
        let http = compile_http(&raw.http, &mut p);
        check_steady(&raw.steady, &mut p);
        for (k, m) in raw.camshaft.validate() {
            p.push(format!("camshaft.{k}"), m);
        }
        if raw.points.cycles == 0 {
            p.push("points.cycles", "= 0: a point averages at least one cycle");
        }
        let foxglove = compile_foxglove(&raw.foxglove, &mut p);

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
            cycle: CycleSpec {
                start_deg: cy.start_deg,
                n_comp_window_deg: cy.n_comp_window_deg,
                n_exp_window_deg: cy.n_exp_window_deg,
                scalar_wait_ns: (cy.scalar_wait_ms * 1e6).round() as i64,
                slow_gap_intervals: cy.slow_gap_intervals,
            },
            limits: Limits {
                pressure_min_bar: l.pressure_min_bar,
                pressure_max_bar: l.pressure_max_bar,
                speed_min_rpm: l.speed_min_rpm,
            },
            camshaft: raw.camshaft.clone(),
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
        m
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
