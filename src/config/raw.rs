//! The config file as written: TOML deserialized with serde, every table
//! `deny_unknown_fields`. Nothing here is checked beyond its type; [`super::Config::compile`]
//! turns it into the validated config.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    pub engine: RawEngine,
    #[serde(default)]
    pub encoder: RawEncoder,
    #[serde(default)]
    pub channels: Vec<RawChannel>,
    #[serde(default)]
    pub filter: RawFilter,
    #[serde(default)]
    pub tdc: RawTdc,
    #[serde(default)]
    pub pegging: RawPegging,
    #[serde(default)]
    pub friction: RawFriction,
    #[serde(default)]
    pub cycle: RawCycle,
    #[serde(default)]
    pub limits: RawLimits,
    #[serde(default)]
    pub record: RawRecord,
    #[serde(default)]
    pub csv: RawCsv,
    #[serde(default)]
    pub sim: crate::sim::SimParams,
    #[serde(default)]
    pub can: RawCan,
    #[serde(default)]
    pub live: RawLive,
    /// Results to the test-bed automation as CAN frames.
    #[serde(default)]
    pub can_out: crate::sinks::can_results::RawCanOut,
    #[serde(default)]
    pub http: RawHttp,
    /// The camshaft drive torque channel's cam event and drive ratio.
    #[serde(default)]
    pub camshaft: crate::core::camshaft::CamshaftSpec,
    /// The heat release and burn angles of a fired engine (used where `engine.fired`).
    #[serde(
        default,
        skip_serializing_if = "crate::core::combustion::CombustionSpec::is_default"
    )]
    pub combustion: crate::core::combustion::CombustionSpec,
    /// When the operating point counts as steady.
    #[serde(default)]
    pub steady: crate::core::steady::SteadyBands,
    /// How operating points are taken and averaged.
    #[serde(default)]
    pub points: crate::core::operating_point::PointSpec,
    #[serde(default)]
    pub foxglove: RawFoxglove,
    /// Which test cell this is and which campaign it runs: the names under which a fleet
    /// dataset files its cycles and points (`export --dataset`).
    #[serde(default, skip_serializing_if = "RawRig::is_empty")]
    pub rig: RawRig,
    /// What `bearing-inputs` hands a journal-bearing simulation.
    #[serde(default, skip_serializing_if = "RawBearings::is_default")]
    pub bearings: RawBearings,
    /// Results to an MQTT broker (off by default).
    #[serde(default, skip_serializing_if = "RawMqtt::is_default")]
    pub mqtt: RawMqtt,
}

/// `[mqtt]`: cycles, operating points, alarms and the status to a broker. The password lives
/// in its own file, because the effective config is written into every recording.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawMqtt {
    pub enabled: bool,
    /// `"host:port"`.
    pub broker: String,
    /// Default `frictiond/<rig name>` (`[rig] name`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub topic_prefix: Option<String>,
    /// Default `frictiond-<rig name>`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub client_id: Option<String>,
    /// QoS of `<prefix>/cycle` (0 or 1); points and alarms are always QoS 1.
    pub qos: u8,
    /// At most one `<prefix>/cycle` per interval (ms), the newest; 0 sends every cycle.
    pub cycle_interval_ms: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub username: Option<String>,
    /// A file holding the password (relative to the config's folder).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub password_file: Option<std::path::PathBuf>,
    /// Points and alarms kept while the broker is away.
    pub queue_len: usize,
    /// MQTT keep-alive (s).
    pub keep_alive_s: f64,
    /// TLS to the broker; then `ca_file` is required.
    pub tls: bool,
    /// PEM certificates of the CAs that may issue the broker's certificate (relative to the
    /// config's folder).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ca_file: Option<std::path::PathBuf>,
    /// A PEM client certificate chain, for a broker that checks its clients' certificates.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cert_file: Option<std::path::PathBuf>,
    /// The PEM private key of `cert_file`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub key_file: Option<std::path::PathBuf>,
}

impl Default for RawMqtt {
    fn default() -> Self {
        RawMqtt {
            enabled: false,
            broker: "127.0.0.1:1883".into(),
            topic_prefix: None,
            client_id: None,
            qos: 0,
            cycle_interval_ms: 1000.0,
            username: None,
            password_file: None,
            queue_len: 10_000,
            keep_alive_s: 5.0,
            tls: false,
            ca_file: None,
            cert_file: None,
            key_file: None,
        }
    }
}

impl RawMqtt {
    pub fn is_default(&self) -> bool {
        *self == RawMqtt::default()
    }
}

/// `[bearings]`: the channels of the bearing-simulation hand-off and the weighting of its
/// equivalent temperatures.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawBearings {
    /// The oil supply's temperature channel.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub supply_temperature: Option<String>,
    /// The main-bearing shells' temperature channels.
    pub shell_temperatures: Vec<String>,
    /// Weight of the shells' mean in the main bearings' equivalent temperature (0 to 1):
    /// `T_main = (1 - w) T_supply + w T_shell`. 0.5 is the film's mean between inlet and
    /// shell.
    pub shell_weight: f64,
    /// The big-end bearings' temperature above the main bearings' equivalent one (K).
    pub big_end_offset_k: f64,
}

impl Default for RawBearings {
    fn default() -> Self {
        RawBearings {
            supply_temperature: None,
            shell_temperatures: Vec::new(),
            shell_weight: 0.5,
            big_end_offset_k: 7.0,
        }
    }
}

impl RawBearings {
    pub fn is_default(&self) -> bool {
        *self == RawBearings::default()
    }
}

/// `[rig]`: the names of the test cell and of its campaign.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawRig {
    /// The test cell ("cell-3").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The campaign it runs ("2026-12-oil-ageing").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub campaign: Option<String>,
}

impl RawRig {
    pub fn is_empty(&self) -> bool {
        self.name.is_none() && self.campaign.is_none()
    }
}

/// The Foxglove WebSocket server of `frictiond run` and `frictiond demo`: the recording's
/// topics live, for the Foxglove app.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawFoxglove {
    /// Whether the daemon runs the Foxglove server (off unless asked for).
    #[serde(default)]
    pub enabled: bool,
    /// The socket address to listen on (`IP:PORT`; port 0 picks a free port). The server has
    /// no authentication, so anything but a loopback address shows the raw data to the network.
    #[serde(default = "default_foxglove_listen")]
    pub listen: String,
}

fn default_foxglove_listen() -> String {
    "127.0.0.1:8765".into()
}

impl Default for RawFoxglove {
    fn default() -> Self {
        RawFoxglove {
            enabled: false,
            listen: default_foxglove_listen(),
        }
    }
}

/// The HTTP server of `frictiond run` and `frictiond demo`: the operator page, the JSON API,
/// the result stream and the Prometheus metrics.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawHttp {
    /// Whether the daemon serves HTTP at all.
    #[serde(default = "yes")]
    pub enabled: bool,
    /// The socket address to listen on (`IP:PORT`; port 0 picks a free port). The read-only
    /// endpoints need no token, so anything but a loopback address shows them to the network.
    #[serde(default = "default_http_listen")]
    pub listen: String,
    /// Most results a second sent to each WebSocket client; the others are skipped.
    #[serde(default = "default_max_updates_hz")]
    pub max_updates_hz: f64,
    /// Free space on the recording's file system below which the page raises "disk low" (MB).
    #[serde(default = "default_disk_low_mb")]
    pub disk_low_mb: u64,
    /// Largest request body on any route (bytes); a larger one is refused with 413 before a
    /// handler runs. The control endpoints keep their own limit of 4 KiB.
    #[serde(default = "default_max_body_bytes")]
    pub max_body_bytes: u64,
    /// Requests a second one client address may make, sustained (a token bucket per address;
    /// over it: 429 with Retry-After). The operator page makes about 2.5 a second.
    #[serde(default = "default_rate_limit_per_s")]
    pub rate_limit_per_s: f64,
    /// Requests one client address may make at once, the size of its bucket.
    #[serde(default = "default_rate_burst_requests")]
    pub rate_burst_requests: u32,
    /// Connections open at a time; one more is closed at once.
    #[serde(default = "default_max_connections")]
    pub max_connections: u32,
    /// WebSocket clients on `/api/v1/stream` at a time; one more gets 503.
    #[serde(default = "default_max_websocket_clients")]
    pub max_websocket_clients: u32,
    /// The control endpoints (mark an operating point, start and stop the recording).
    #[serde(default)]
    pub control: RawHttpControl,
}

/// `[http.control]`: off unless enabled, and then every request needs the token.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawHttpControl {
    #[serde(default)]
    pub enabled: bool,
    /// A file that holds the token (at least 16 characters; surrounding white space is
    /// ignored). The token lives in its own file, readable only by the daemon, because the
    /// effective config is written into every recording.
    #[serde(default)]
    pub token_file: Option<std::path::PathBuf>,
}

fn default_disk_low_mb() -> u64 {
    2048
}
fn default_max_body_bytes() -> u64 {
    64 << 10
}
fn default_rate_limit_per_s() -> f64 {
    50.0
}
fn default_rate_burst_requests() -> u32 {
    100
}
fn default_max_connections() -> u32 {
    64
}
fn default_max_websocket_clients() -> u32 {
    16
}

fn yes() -> bool {
    true
}
fn default_http_listen() -> String {
    "127.0.0.1:8080".into()
}
fn default_max_updates_hz() -> f64 {
    10.0
}

impl Default for RawHttp {
    fn default() -> Self {
        RawHttp {
            enabled: true,
            listen: default_http_listen(),
            max_updates_hz: default_max_updates_hz(),
            disk_low_mb: default_disk_low_mb(),
            max_body_bytes: default_max_body_bytes(),
            rate_limit_per_s: default_rate_limit_per_s(),
            rate_burst_requests: default_rate_burst_requests(),
            max_connections: default_max_connections(),
            max_websocket_clients: default_max_websocket_clients(),
            control: RawHttpControl::default(),
        }
    }
}

/// The live daemon's transports and threads (`frictiond run`, `frictiond sim`, `demo`).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawLive {
    /// The iceoryx2 publish-subscribe service that carries the sample and encoder blocks.
    #[serde(default = "default_shm_service")]
    pub shm_service: String,
    /// iceoryx2's root folder, shared with the DAQ front end; it must exist and lie outside a
    /// private `/tmp` (systemd `PrivateTmp=`). Unset: iceoryx2's default, `/tmp/iceoryx2`.
    #[serde(default)]
    pub shm_root: Option<String>,
    /// SocketCAN interfaces to read (`can0`, `vcan0`); `"inprocess"` is the in-process bus
    /// of `frictiond demo` on machines whose kernel has no CAN.
    #[serde(default)]
    pub can_interfaces: Vec<String>,
    /// Folder of the recordings of `frictiond run`.
    #[serde(default = "default_record_dir")]
    pub record_dir: String,
    /// Records the queue from the sources to the core holds; a full queue drops (counted).
    #[serde(default = "default_queue_records")]
    pub queue_records: usize,
    /// Items the MCAP logger's queue holds; a full queue drops (counted).
    #[serde(default = "default_queue_records")]
    pub logger_queue_items: usize,
    /// SCHED_FIFO priority of the core thread (1..99); 0 keeps normal scheduling.
    #[serde(default)]
    pub realtime_priority: u8,
}

fn default_shm_service() -> String {
    "frictiond/blocks".into()
}
fn default_record_dir() -> String {
    "recordings".into()
}
fn default_queue_records() -> usize {
    65536
}

impl Default for RawLive {
    fn default() -> Self {
        RawLive {
            shm_service: default_shm_service(),
            shm_root: None,
            can_interfaces: Vec::new(),
            record_dir: default_record_dir(),
            queue_records: default_queue_records(),
            logger_queue_items: default_queue_records(),
            realtime_priority: 0,
        }
    }
}

/// CAN signals decoded through DBC files into config channels.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawCan {
    /// DBC files, relative to the config file's folder or absolute.
    #[serde(default)]
    pub dbc_files: Vec<String>,
    /// Which DBC signal feeds which channel.
    #[serde(default)]
    pub signals: Vec<crate::can_codec::dbc::CanSignal>,
}

/// What a CSV trace file does not carry (`analyze`, `import`); flags override these.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawCsv {
    /// "wide", "long" or "time".
    #[serde(default)]
    pub layout: Option<String>,
    /// The time column of a "time" file (s); default `time_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_column: Option<String>,
    /// Engine speed for files without time information (rpm).
    #[serde(default)]
    pub speed_rpm: Option<f64>,
    /// Constant flange torque for files without a torque column (N m).
    #[serde(default)]
    pub torque_nm: Option<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawEngine {
    pub cylinders: u32,
    #[serde(default = "four")]
    pub strokes: u32,
    pub bore_mm: f64,
    pub stroke_mm: f64,
    pub conrod_mm: f64,
    #[serde(default)]
    pub pin_offset_mm: f64,
    pub compression_ratio: f64,
    /// Crevice volume of one cylinder (cm^3): the top land and ring pack, which hold gas at
    /// the wall temperature, from the piston drawing. The TDC model fit accounts for that gas
    /// when it is given; 0 (the default) when it is not known.
    #[serde(default, skip_serializing_if = "is_zero_f64")]
    pub crevice_volume_cm3: f64,
    /// Defaults to 1..=cylinders in order.
    #[serde(default)]
    pub firing_order: Option<Vec<u32>>,
    /// The engine is fired: each cycle gets its heat release and burn angles (`[combustion]`),
    /// and misfired or partly burnt cycles are not valid for friction.
    #[serde(default, skip_serializing_if = "is_false")]
    pub fired: bool,
    /// Firing TDC of each cylinder (in firing-order position) after cylinder 1, crank deg.
    /// Defaults to even firing: position * 720 / cylinders.
    #[serde(default)]
    pub firing_angles_deg: Option<Vec<f64>>,
}

fn four() -> u32 {
    4
}

fn is_false(v: &bool) -> bool {
    !*v
}

fn is_zero_f64(v: &f64) -> bool {
    *v == 0.0
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawEncoder {
    #[serde(default = "default_ppr")]
    pub ppr: u32,
    /// Edges counted per pulse (1: one edge per pulse, 2: both edges, 4: quadrature x4).
    #[serde(default = "one")]
    pub edges_per_pulse: u32,
    /// Recorded crank angle of cylinder 1 at the index pulse (deg, modulo 360).
    #[serde(default)]
    pub index_deg: f64,
    /// Where the 720 deg cycle phase comes from: "cam" or "pressure".
    #[serde(default = "default_phase")]
    pub phase: String,
    /// Recorded crank angle of cylinder 1 at the cam edge (deg, modulo 720).
    #[serde(default)]
    pub cam_deg: f64,
    /// The level at which a sampled `encoder_signal` switches (signal unit, V); default
    /// halfway between its robust low and high levels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threshold: Option<f64>,
    /// Hysteresis around the threshold (signal unit, V); default 10 % of the swing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hysteresis: Option<f64>,
    /// Which crossings of a sampled encoder signal are edges: "rising", "falling", "both".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub edge: Option<String>,
    /// Teeth missing from a trigger wheel (2 for 60-2); the gap is the index.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub missing_teeth: u32,
    /// Slots per edge interval of a sampled encoder signal: `interpolate - 1` edges are
    /// placed evenly in time between two found edges (12 on a 60-2 wheel gives 0.5 deg).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub interpolate: u32,
}

fn is_zero(v: &u32) -> bool {
    *v == 0
}
fn is_one(v: &u32) -> bool {
    *v == 1
}

fn default_ppr() -> u32 {
    720
}
fn one() -> u32 {
    1
}
fn default_phase() -> String {
    "cam".into()
}

impl Default for RawEncoder {
    fn default() -> Self {
        RawEncoder {
            ppr: default_ppr(),
            edges_per_pulse: 1,
            index_deg: 0.0,
            phase: default_phase(),
            cam_deg: 0.0,
            threshold: None,
            hysteresis: None,
            edge: None,
            missing_teeth: 0,
            interpolate: 1,
        }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawChannel {
    pub name: String,
    /// The channel's name in an input file (an MDF4 channel name, a CSV header); default
    /// `name`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// "cylinder_pressure", "manifold_pressure", "reference_pressure", "torque", "oil_pressure",
    /// "temperature", "speed", "cam_torque", "tdc_probe", and for sampled encoder signals
    /// "encoder_signal", "index_signal", "cam_signal".
    pub kind: String,
    #[serde(default)]
    pub cylinder: Option<u32>,
    /// Engineering unit after gain and offset: "bar", "nm", "c", "rpm", "v" (a TDC probe).
    pub unit: String,
    #[serde(default = "unit_gain")]
    pub gain: f64,
    #[serde(default)]
    pub offset: f64,
    /// Plausible range in the engineering unit; samples outside flag the cycle.
    #[serde(default)]
    pub range: Option<[f64; 2]>,
    /// Nominal interval between two samples of a slow (scalar or CAN) channel (ms): the unit
    /// of `cycle.slow_gap_intervals`. Without it the DBC message's `GenMsgCycleTime` counts,
    /// and without that the median interval the stream shows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interval_ms: Option<f64>,
    /// An `index_signal` or `cam_signal`'s own switching level (V); default halfway between
    /// its robust low and high levels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threshold: Option<f64>,
    /// An `index_signal` or `cam_signal`'s own hysteresis (V); default 10 % of its swing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hysteresis: Option<f64>,
    /// Which crossing of an `index_signal` or `cam_signal` marks it: "rising" (default) or
    /// "falling".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub edge: Option<String>,
}

fn unit_gain() -> f64 {
    1.0
}

#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawFilter {
    #[serde(default)]
    pub pressure: RawPressureFilter,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPressureFilter {
    /// Butterworth order 1..=8; 0 turns the filter off.
    #[serde(default)]
    pub order: u32,
    /// Cutoff in Hz; the filter is redesigned when the speed moves beyond the tolerance.
    #[serde(default)]
    pub cutoff_hz: Option<f64>,
    /// Cutoff in engine orders (multiples of the crankshaft rotation frequency).
    #[serde(default)]
    pub cutoff_orders: Option<f64>,
    /// Speed change (percent) that triggers a redesign of a cutoff given in Hz.
    #[serde(default = "default_redesign")]
    pub redesign_tolerance_pct: f64,
}

fn default_redesign() -> f64 {
    1.0
}

impl Default for RawPressureFilter {
    fn default() -> Self {
        RawPressureFilter {
            order: 0,
            cutoff_hz: None,
            cutoff_orders: None,
            redesign_tolerance_pct: default_redesign(),
        }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(untagged)]
pub enum ScalarOrList {
    Scalar(f64),
    List(Vec<f64>),
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTdc {
    /// "static", "loss_angle", "model_fit" or "probe".
    #[serde(default = "default_tdc_method")]
    pub method: String,
    #[serde(default = "zero_offset")]
    pub offset_deg: ScalarOrList,
    #[serde(default = "default_loss_angle")]
    pub loss_angle_deg: f64,
    /// The TDC probe's angle offset from its calibration sheet (deg), for `method = "probe"`:
    /// the true TDC lies this far after the TDC the probe indicates, so the offset found is
    /// `-(probe symmetry angle + probe_offset_deg)` in recorded angle.
    #[serde(default)]
    pub probe_offset_deg: f64,
    /// Cycles in the rolling window of the automatic methods.
    #[serde(default = "default_tdc_cycles")]
    pub window_cycles: u32,
    /// Standard uncertainty of the TDC position (deg): of the static offset, or the systematic
    /// part (loss angle, model) of an automatic method. Enters the FMEP uncertainty.
    #[serde(default = "default_tdc_uncertainty")]
    pub uncertainty_deg: f64,
}

fn default_tdc_uncertainty() -> f64 {
    0.05
}

fn default_tdc_method() -> String {
    "static".into()
}
fn zero_offset() -> ScalarOrList {
    ScalarOrList::Scalar(0.0)
}
fn default_loss_angle() -> f64 {
    0.7
}
fn default_tdc_cycles() -> u32 {
    100
}

impl Default for RawTdc {
    fn default() -> Self {
        RawTdc {
            method: default_tdc_method(),
            offset_deg: zero_offset(),
            loss_angle_deg: default_loss_angle(),
            probe_offset_deg: 0.0,
            window_cycles: default_tdc_cycles(),
            uncertainty_deg: default_tdc_uncertainty(),
        }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPegging {
    /// "none", "manifold", "reference", "polytropic", "least_squares", "fixed".
    #[serde(default = "default_peg_method")]
    pub method: String,
    /// Angle window (deg, cylinder frame) for "manifold" and "reference".
    #[serde(default)]
    pub window_deg: Option<[f64; 2]>,
    /// The two angles (polytropic, default [-100, -60]) or the window (least squares, default
    /// [-130, -60]) on the compression stroke, after the intake valve closes.
    #[serde(default)]
    pub angles_deg: Option<[f64; 2]>,
    /// Polytropic exponent for "polytropic"; when not given, the exponent of the isentrope of
    /// air between the two angles.
    #[serde(default)]
    pub n: Option<f64>,
    /// Pressure (bar absolute) for "fixed", applied at `fixed_deg`.
    #[serde(default = "default_fixed_bar")]
    pub fixed_bar: f64,
    #[serde(default = "default_fixed_deg")]
    pub fixed_deg: f64,
    /// Name of the absolute reference channel for "reference" (per cylinder: first of kind
    /// reference_pressure with that cylinder when not given).
    #[serde(default)]
    pub reference_channel: Option<String>,
}

fn default_peg_method() -> String {
    "none".into()
}
fn default_fixed_bar() -> f64 {
    1.0
}
fn default_fixed_deg() -> f64 {
    -180.0
}

impl Default for RawPegging {
    fn default() -> Self {
        RawPegging {
            method: default_peg_method(),
            window_deg: None,
            angles_deg: None,
            n: None,
            fixed_bar: default_fixed_bar(),
            fixed_deg: default_fixed_deg(),
            reference_channel: None,
        }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawFriction {
    /// Name of the torque channel; none means no BMEP/FMEP (those fields are null).
    #[serde(default)]
    pub torque_channel: Option<String>,
    /// "engine_positive": the flange reads positive when the engine drives the dynamometer;
    /// "dyno_positive": positive when the dynamometer drives the engine.
    #[serde(default = "default_sign")]
    pub flange_sign: String,
    /// Accuracy class of the flange in percent of its nominal torque (e.g. 0.05).
    #[serde(default = "default_class")]
    pub flange_accuracy_class_pct: f64,
    #[serde(default = "default_nominal")]
    pub flange_nominal_nm: f64,
    #[serde(default = "default_window")]
    pub window_cycles: u32,
}

fn default_sign() -> String {
    "engine_positive".into()
}
fn default_class() -> f64 {
    0.05
}
fn default_nominal() -> f64 {
    500.0
}
fn default_window() -> u32 {
    100
}

impl Default for RawFriction {
    fn default() -> Self {
        RawFriction {
            torque_channel: None,
            flange_sign: default_sign(),
            flange_accuracy_class_pct: default_class(),
            flange_nominal_nm: default_nominal(),
            window_cycles: default_window(),
        }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawCycle {
    /// Start of each cylinder's 720 deg cycle window (deg, cylinder frame).
    #[serde(default = "default_start")]
    pub start_deg: f64,
    /// Windows (deg, true angle) of the polytropic exponents.
    #[serde(default = "default_ncomp")]
    pub n_comp_window_deg: [f64; 2],
    #[serde(default = "default_nexp")]
    pub n_exp_window_deg: [f64; 2],
    /// How long a completed cycle waits for its slow (scalar or CAN) channels (ms of record
    /// time past the cycle's end): it is emitted once every such channel has delivered a
    /// sample at or after the cycle's end (whose interval covers the end of the window), or
    /// once the encoder stream is this far past it. 0 emits at once.
    #[serde(default = "default_scalar_wait")]
    pub scalar_wait_ms: f64,
    /// A cycle whose averaged slow channel has a gap between samples (window edges included)
    /// longer than this many of the channel's nominal intervals, or that had to hold a
    /// channel's last value, is flagged `slow_gap` and not valid.
    #[serde(default = "default_slow_gap")]
    pub slow_gap_intervals: f64,
}

fn default_scalar_wait() -> f64 {
    250.0
}

fn default_slow_gap() -> f64 {
    3.0
}

fn default_start() -> f64 {
    -360.0
}
fn default_ncomp() -> [f64; 2] {
    [-100.0, -40.0]
}
fn default_nexp() -> [f64; 2] {
    [40.0, 100.0]
}

impl Default for RawCycle {
    fn default() -> Self {
        RawCycle {
            start_deg: default_start(),
            n_comp_window_deg: default_ncomp(),
            n_exp_window_deg: default_nexp(),
            scalar_wait_ms: default_scalar_wait(),
            slow_gap_intervals: default_slow_gap(),
        }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawLimits {
    /// Plausible absolute cylinder pressure after pegging (bar).
    #[serde(default = "default_pmin")]
    pub pressure_min_bar: f64,
    #[serde(default = "default_pmax")]
    pub pressure_max_bar: f64,
    /// Lowest speed (rpm) at which a cycle is evaluated.
    #[serde(default = "default_min_speed")]
    pub speed_min_rpm: f64,
}

fn default_pmin() -> f64 {
    -1.0
}
fn default_pmax() -> f64 {
    300.0
}
fn default_min_speed() -> f64 {
    50.0
}

impl Default for RawLimits {
    fn default() -> Self {
        RawLimits {
            pressure_min_bar: default_pmin(),
            pressure_max_bar: default_pmax(),
            speed_min_rpm: default_min_speed(),
        }
    }
}

/// What goes into a recording besides the raw records and the per-cycle results.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawRecord {
    /// Log the processed pressure trace of every cylinder every this many cycles (0: never).
    #[serde(default = "default_trace_every")]
    pub trace_every_cycles: u32,
    /// Keep every n-th sample of a logged trace.
    #[serde(default = "one")]
    pub trace_decimation: u32,
    /// A new file is started when the current one reaches this size (MB).
    #[serde(default = "default_max_file_mb")]
    pub max_file_mb: u64,
    /// A new file is started after this much record time (s).
    #[serde(default = "default_max_file_duration_s")]
    pub max_file_duration_s: f64,
    /// zstd level of the chunks (1: fast, about 73 % of raw; 3: about 59 %, half as fast).
    #[serde(default = "one")]
    pub zstd_level: u32,
}

fn default_max_file_mb() -> u64 {
    1024
}
fn default_max_file_duration_s() -> f64 {
    3600.0
}

fn default_trace_every() -> u32 {
    10
}

impl Default for RawRecord {
    fn default() -> Self {
        RawRecord {
            trace_every_cycles: default_trace_every(),
            trace_decimation: 1,
            max_file_mb: default_max_file_mb(),
            max_file_duration_s: default_max_file_duration_s(),
            zstd_level: 1,
        }
    }
}
