//! Per-cycle results: the JSON Lines objects and the MCAP result messages. Field names are a
//! contract: add fields, never rename them. A value whose input is missing is `None` (JSON
//! `null`), never 0.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Why a cycle (or one cylinder of it) is not valid. Serialized in snake_case.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Flag {
    /// Missing or extra encoder edges between two index pulses in this cycle.
    EncoderFault,
    /// A channel delivered no samples for part of the cycle.
    SensorDropout,
    /// A NaN or infinite sample.
    NonFinite,
    /// A sample outside the channel's plausible range or the pressure limits.
    OutOfRange,
    /// Speed below `limits.speed_min_rpm` or not measurable.
    SpeedLow,
    /// No torque sample during the cycle (BMEP and FMEP are null).
    TorqueMissing,
    /// The pegging reference was unavailable or the fit failed.
    PeggingFailed,
    /// The automatic TDC method has not yet seen enough cycles; the prior offset is used.
    TdcUncalibrated,
    /// A sample block arrived with a sequence gap.
    SequenceGap,
    /// A cylinder has no pressure channel, so the engine IMEP uses fewer cylinders.
    CylinderMissing,
    /// An averaged slow channel (torque, temperature, intake pressure, camshaft torque) has a
    /// gap longer than `cycle.slow_gap_intervals` nominal intervals in the cycle window, or its
    /// last value was held over the window's end; `slow` names the channel.
    SlowGap,
    /// FMEP below zero: friction cannot be negative, so IMEPn or the torque is wrong (most
    /// often the TDC offset; `tdc_sensitivity_bar_per_deg` says how many degrees explain it).
    NegativeFmep,
    /// Fired engines: no combustion was found in the cylinder's window (its pressure ratio
    /// stayed below `combustion.misfire_pressure_ratio`).
    Misfire,
    /// Fired engines: the cylinder released less heat than `combustion.partial_burn_fraction`
    /// of its window's median.
    PartialBurn,
    /// Fired engines: the previous cycle misfired or burnt partly in a cylinder whose expansion
    /// stroke reaches into this cycle's torque window, so this cycle's BMEP lacks that work
    /// while its IMEP does not.
    AfterMisfire,
}

/// Where a slow channel's nominal sample interval comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntervalSource {
    /// `channels[].interval_ms`.
    Config,
    /// The DBC message's `GenMsgCycleTime`.
    Dbc,
    /// The median of the channel's recent sample intervals.
    Learned,
    /// Sampled per encoder edge: the interval is one edge.
    Encoder,
}

/// How the samples of one averaged slow channel cover a cycle's window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlowCoverage {
    /// The channel's name.
    pub channel: String,
    /// Samples whose time lies in the window (edges for a channel sampled per edge).
    pub samples: u32,
    /// The largest time between two samples, counting the window's start to the first sample
    /// and the last sample to the window's end, in nominal intervals; null while the interval
    /// is not known or when the channel has never delivered a sample.
    pub max_gap_intervals: Option<f64>,
    /// The nominal interval (ms) and where it comes from; null while it is not known.
    pub nominal_interval_ms: Option<f64>,
    pub interval_source: Option<IntervalSource>,
    /// The channel's last value was held over the end of the window (no newer sample came
    /// within `cycle.scalar_wait_ms`).
    pub held: bool,
    /// This channel flagged the cycle `slow_gap`.
    pub slow_gap: bool,
}

/// Values of one cylinder in one engine cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CylinderResult {
    pub cylinder: u32,
    pub imep_net_bar: Option<f64>,
    pub imep_gross_bar: Option<f64>,
    pub pmep_bar: Option<f64>,
    pub pmax_bar: Option<f64>,
    /// Angle of the pressure maximum (deg, true crank angle, cylinder frame).
    pub pmax_deg: Option<f64>,
    pub n_comp: Option<f64>,
    pub n_exp: Option<f64>,
    /// TDC offset applied (deg): theta_true = theta_recorded + offset.
    pub tdc_offset_deg: f64,
    /// Standard deviation of the automatic TDC estimate (deg); 0 for a static offset.
    pub tdc_offset_std_deg: f64,
    /// dIMEPn/dtheta: how much IMEPn moves per degree of TDC error (bar/deg).
    pub tdc_sensitivity_bar_per_deg: Option<f64>,
    /// Constant added to the pressure by pegging (bar).
    pub peg_offset_bar: Option<f64>,
    /// Standard uncertainty of the pegging constant (bar): the systematic bias of the
    /// thermodynamic methods (combined with the fit's standard error for least squares); null
    /// for the methods that rest on a reference sensor or a given value.
    #[serde(default)]
    pub peg_u_bar: Option<f64>,
    /// Fired engines (`[combustion]`): the start of combustion and the mass fractions burnt
    /// 5, 10, 50 and 90 % (deg after firing TDC) and the burn duration 10-90 (deg), from the
    /// net apparent heat release; null for a misfire and on a motored engine.
    #[serde(default)]
    pub soc_deg: Option<f64>,
    #[serde(default)]
    pub mfb5_deg: Option<f64>,
    #[serde(default)]
    pub mfb10_deg: Option<f64>,
    #[serde(default)]
    pub mfb50_deg: Option<f64>,
    #[serde(default)]
    pub mfb90_deg: Option<f64>,
    #[serde(default)]
    pub burn_10_90_deg: Option<f64>,
    /// Net apparent heat released over the combustion window (J).
    #[serde(default)]
    pub heat_release_j: Option<f64>,
    /// The peak pressure rise rate over the combustion window (bar/deg) and its angle (deg
    /// after firing TDC).
    #[serde(default)]
    pub dpdtheta_max_bar_per_deg: Option<f64>,
    #[serde(default)]
    pub dpdtheta_max_deg: Option<f64>,
    pub valid: bool,
    pub flags: Vec<Flag>,
}

/// Rolling statistics over the last `friction.window_cycles` valid cycles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RollingStats {
    /// Valid cycles in the window.
    pub cycles: u32,
    pub fmep_mean_bar: f64,
    pub fmep_std_bar: f64,
    /// Coefficient of variation of FMEP (percent).
    pub fmep_cov_pct: f64,
    /// Half-width of the 95 % confidence interval of the mean FMEP (bar).
    pub fmep_ci95_bar: f64,
    pub friction_torque_mean_nm: f64,
    pub friction_torque_std_nm: f64,
    pub friction_torque_ci95_nm: f64,
    pub imep_net_mean_bar: f64,
    pub bmep_mean_bar: f64,
    /// Expanded (k = 2) uncertainty of the mean FMEP combining the statistical interval, the
    /// flange accuracy class and the TDC uncertainty (bar).
    pub fmep_uncertainty_bar: f64,
    pub friction_torque_uncertainty_nm: f64,
}

/// One engine cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CycleResult {
    pub cycle: u64,
    /// Record time of the last sample of the cycle (ns, the sources' clock).
    pub t_end_ns: i64,
    /// Mean speed over the cycle (rpm).
    pub speed_rpm: Option<f64>,
    /// Lowest and highest instantaneous speed (edge to edge) in the cycle (rpm).
    pub speed_min_rpm: Option<f64>,
    pub speed_max_rpm: Option<f64>,
    pub valid: bool,
    pub flags: Vec<Flag>,
    pub imep_net_bar: Option<f64>,
    pub imep_gross_bar: Option<f64>,
    pub pmep_bar: Option<f64>,
    pub bmep_bar: Option<f64>,
    pub fmep_bar: Option<f64>,
    /// Standard uncertainty of this cycle's FMEP (bar): the torque's edge cut and gaps in the
    /// window, the flange accuracy class and the TDC uncertainty; null when FMEP is null.
    #[serde(default)]
    pub fmep_u_bar: Option<f64>,
    /// Cycle-mean flange torque delivered by the engine (N m; negative when motored).
    pub torque_nm: Option<f64>,
    pub friction_torque_nm: Option<f64>,
    pub friction_power_kw: Option<f64>,
    /// Highest pmax over the cylinders (bar).
    pub pmax_bar: Option<f64>,
    /// Cycle mean of the intake (manifold) pressure channel (bar abs); null without one.
    #[serde(default)]
    pub intake_pressure_bar: Option<f64>,
    /// Cycle mean of the oil supply pressure channel (bar gauge); absent without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oil_pressure_bar: Option<f64>,
    /// The camshaft drive torque (`cam_torque` channel, N m at the sensor): its mean over the
    /// cycle and over the cam event (`[camshaft]`), and the cycle mean referred to the
    /// crankshaft as a mean effective pressure (bar); null without such a channel.
    #[serde(default)]
    pub cam_torque_mean_nm: Option<f64>,
    #[serde(default)]
    pub cam_torque_event_mean_nm: Option<f64>,
    #[serde(default)]
    pub cam_drive_fmep_bar: Option<f64>,
    /// Mean over the indicated cylinders of dIMEPn/dtheta (bar/deg).
    pub tdc_sensitivity_bar_per_deg: Option<f64>,
    /// Fired engines: the coefficient of variation of the engine IMEPn and its lowest
    /// normalized value (the lowest over the mean), in percent, over the last
    /// `combustion.window_cycles` cycles, misfires included; null on a motored engine.
    #[serde(default)]
    pub imep_net_cov_pct: Option<f64>,
    #[serde(default)]
    pub imep_net_lnv_pct: Option<f64>,
    pub cylinders: Vec<CylinderResult>,
    /// Cycle-mean temperature of each temperature channel, by channel name (C).
    pub temperatures_c: BTreeMap<String, f64>,
    /// Coverage of each averaged slow channel (torque, temperatures, intake pressure,
    /// camshaft torque) over the cycle window.
    #[serde(default)]
    pub slow: Vec<SlowCoverage>,
    pub stats: Option<RollingStats>,
}

/// One cylinder's processed (filtered, TDC-aligned, pegged) pressure over one cycle, for the
/// `/results/trace` topic; logged every `record.trace_every_cycles` cycles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessedTrace {
    pub cycle: u64,
    pub cylinder: u32,
    pub t_end_ns: i64,
    /// True crank angle of the first sample (deg, cylinder frame).
    pub angle_start_deg: f64,
    /// Angle between two samples after decimation (deg).
    pub angle_step_deg: f64,
    /// Absolute pressure (bar) at each sample.
    pub pressure_bar: Vec<f32>,
    /// Cylinder volume (cm^3) at each sample, for p-V and log p - log V plots.
    pub volume_cm3: Vec<f32>,
    /// Cylinder 1's trace only, where a `cam_torque` channel exists: the camshaft drive torque
    /// (N m at the sensor) at the same angles.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cam_torque_nm: Vec<f32>,
    /// Fired engines (`[combustion]`): the net apparent heat-release rate (J/deg) over the
    /// combustion window, from true angle `heat_release_start_deg` at `angle_step_deg`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heat_release_start_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub heat_release_j_per_deg: Vec<f32>,
}

/// Mean, standard deviation and 95 % confidence half-width of one quantity over the cycles
/// of an operating point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanCi {
    pub mean: f64,
    pub std: f64,
    /// Half-width of the 95 % confidence interval of the mean (Student t).
    pub ci95: f64,
    /// Cycles that had a value.
    pub n: u32,
}

/// What started an operating point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointTrigger {
    /// Speed, peak pressure and temperatures held within their bands (`[steady]`).
    Steady,
    /// An operator marked it.
    Mark,
}

/// A steady (or marked) stretch of cycles averaged into one record: the unit of a friction
/// map. Logged on `/results/operating_point`. Units are in the names; `null` where no cycle
/// had the quantity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatingPoint {
    /// The point's number in its run, from 0.
    pub point: u32,
    pub trigger: PointTrigger,
    /// The operator's text for a marked point.
    pub label: Option<String>,
    /// The strip-down stage (`points.stage`), e.g. "full", "no_pistons".
    pub stage: Option<String>,
    pub first_cycle: u64,
    pub last_cycle: u64,
    pub t_start_ns: i64,
    pub t_end_ns: i64,
    /// Cycles averaged, and how many of them were invalid (left out of the means).
    pub cycles: u32,
    pub invalid_cycles: u32,
    pub speed_rpm: Option<MeanCi>,
    pub fmep_bar: Option<MeanCi>,
    /// Expanded (k = 2) uncertainty of the mean FMEP: its 95 % interval combined with the
    /// systematic part (flange class, TDC) of the rolling statistics (bar).
    pub fmep_uncertainty_bar: Option<f64>,
    pub friction_torque_nm: Option<MeanCi>,
    pub friction_power_kw: Option<MeanCi>,
    pub imep_net_bar: Option<MeanCi>,
    pub bmep_bar: Option<MeanCi>,
    pub torque_nm: Option<MeanCi>,
    pub pmax_bar: Option<MeanCi>,
    /// Intake (manifold) pressure (bar abs); null without such a channel.
    #[serde(default)]
    pub intake_pressure_bar: Option<MeanCi>,
    /// Oil supply pressure (bar gauge); absent without such a channel.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oil_pressure_bar: Option<MeanCi>,
    /// The camshaft drive torque's cycle and event means (N m) and its crank-referred FMEP
    /// (bar); null without a `cam_torque` channel.
    #[serde(default)]
    pub cam_torque_mean_nm: Option<MeanCi>,
    #[serde(default)]
    pub cam_torque_event_mean_nm: Option<MeanCi>,
    #[serde(default)]
    pub cam_drive_fmep_bar: Option<MeanCi>,
    pub temperatures_c: BTreeMap<String, MeanCi>,
}
