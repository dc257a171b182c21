//! The core's processing spec: what the pipeline core needs to know about the engine, its
//! encoder and channels, and how to process them. The config layer builds it from the TOML
//! file; the core, and every component that reads channels or engine geometry, take it from
//! here.

use std::sync::Arc;

use super::camshaft::CamshaftSpec;
use super::combustion::CombustionSpec;
use super::kinematics::Geometry;
use super::operating_point::PointSpec;
use super::steady::SteadyBands;
use crate::can_codec::dbc::SignalMap;

/// What a channel measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChannelKind {
    CylinderPressure,
    ManifoldPressure,
    ReferencePressure,
    Torque,
    Temperature,
    Speed,
    /// The camshaft drive torque (pulley or in-line sensor), sampled per edge.
    CamTorque,
    /// A capacitive TDC probe in one cylinder (V), sampled per edge; `tdc.method = "probe"`.
    TdcProbe,
    /// The oil supply (gallery) pressure (bar gauge), a slow channel averaged per cycle.
    OilPressure,
    /// A sampled encoder, index or cam signal (V) of a time-sampled file: the source turns it
    /// into encoder edges and marks, so the core never receives its samples.
    EncoderSignal,
    IndexSignal,
    CamSignal,
}

impl ChannelKind {
    /// Whether the channel is a sampled encoder, index or cam signal.
    pub fn is_encoder_signal(self) -> bool {
        matches!(
            self,
            ChannelKind::EncoderSignal | ChannelKind::IndexSignal | ChannelKind::CamSignal
        )
    }
}

/// A measured channel: raw value * gain + offset gives the engineering unit.
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    pub name: String,
    pub kind: ChannelKind,
    pub cylinder: Option<u32>,
    pub gain: f64,
    pub offset: f64,
    pub range: Option<[f64; 2]>,
    /// Nominal interval of a slow channel's samples (ns), `channels[].interval_ms`.
    pub interval_ns: Option<i64>,
}

/// Engine layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Engine {
    pub geometry: Geometry,
    pub cylinders: u32,
    pub firing_order: Vec<u32>,
    /// Firing TDC of cylinder `k` (index `k - 1`) in cylinder 1's crank angle (deg).
    pub tdc_phase_deg: Vec<f64>,
}

impl Engine {
    /// Swept volume of all cylinders (m^3).
    pub fn displacement_total_m3(&self) -> f64 {
        self.geometry.displacement_m3() * self.cylinders as f64
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Cam,
    Pressure,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Encoder {
    pub ppr: u32,
    /// Edges per crankshaft revolution.
    pub edges_per_rev: u32,
    /// Crank angle between two edges (deg).
    pub step_deg: f64,
    pub index_deg: f64,
    pub phase: Phase,
    pub cam_deg: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cutoff {
    Hz(f64),
    Orders(f64),
}

#[derive(Debug, Clone, PartialEq)]
pub struct FilterSpec {
    pub order: u32,
    pub cutoff: Cutoff,
    pub redesign_tolerance_pct: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TdcMethod {
    Static,
    LossAngle,
    ModelFit,
    /// A capacitive TDC probe's signal (a `tdc_probe` channel) and its sheet offset.
    Probe,
}

#[derive(Debug, Clone, PartialEq)]
pub struct TdcSpec {
    pub method: TdcMethod,
    /// Static offset per cylinder (index `k - 1`), deg; the prior of the automatic methods.
    pub offset_deg: Vec<f64>,
    pub loss_angle_deg: f64,
    /// The TDC probe's offset from its calibration sheet (deg): the true TDC lies this far
    /// after the TDC the probe indicates.
    pub probe_offset_deg: f64,
    pub window_cycles: u32,
    pub uncertainty_deg: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Pegging {
    None,
    /// Cylinder pressure equals the manifold pressure, averaged over the window.
    Manifold {
        window_deg: [f64; 2],
    },
    /// Cylinder pressure equals an absolute reference sensor, averaged over the window.
    /// `channels[k - 1]` is the reference channel of cylinder k.
    Reference {
        window_deg: [f64; 2],
        channels: Vec<u16>,
    },
    /// Two points on the compression stroke follow p V^n = const, with the given n or, when
    /// `None`, the exponent of the isentrope of air between the two volumes.
    Polytropic {
        angles_deg: [f64; 2],
        n: Option<f64>,
    },
    /// A least-squares fit of p + c = K T_s(V) / V over a compression window, T_s the
    /// isentrope of air with c_p(T) from an assumed 340 K at BDC (the "variable n" of air);
    /// c and K are fitted.
    LeastSquares {
        window_deg: [f64; 2],
    },
    /// The pressure at `deg` is `bar`.
    Fixed {
        bar: f64,
        deg: f64,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct FrictionSpec {
    pub torque_channel: Option<u16>,
    /// +1 when the flange reads positive for engine-delivered torque, -1 otherwise.
    pub flange_sign: f64,
    pub flange_accuracy_class_pct: f64,
    pub flange_nominal_nm: f64,
    pub window_cycles: u32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct CycleSpec {
    pub start_deg: f64,
    pub n_comp_window_deg: [f64; 2],
    pub n_exp_window_deg: [f64; 2],
    /// How long a completed cycle waits for its slow channels (ns of record time past its
    /// end); `cycle.scalar_wait_ms`.
    pub scalar_wait_ns: i64,
    /// The largest gap in a slow channel's samples, in its nominal intervals, that a valid
    /// cycle may have; `cycle.slow_gap_intervals`.
    pub slow_gap_intervals: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    pub pressure_min_bar: f64,
    pub pressure_max_bar: f64,
    pub speed_min_rpm: f64,
}

/// How often the core hands out processed traces for the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceSpec {
    /// A processed trace of every cylinder every this many cycles (0: never).
    pub every_cycles: u32,
    /// Every n-th sample of a trace is kept.
    pub decimation: u32,
}

/// Everything [`super::Core::new`] needs, validated.
#[derive(Debug, Clone)]
pub struct CoreSpec {
    pub engine: Engine,
    pub encoder: Encoder,
    pub channels: Vec<Channel>,
    pub filter: Option<FilterSpec>,
    pub tdc: TdcSpec,
    pub pegging: Pegging,
    pub friction: FrictionSpec,
    pub cycle: CycleSpec,
    pub limits: Limits,
    pub camshaft: CamshaftSpec,
    /// The combustion analysis of a fired engine (`engine.fired = true`); `None` when motored.
    pub combustion: Option<CombustionSpec>,
    pub steady: SteadyBands,
    pub points: PointSpec,
    pub traces: TraceSpec,
    /// The CAN signal mapping the core decodes frames through. `None` when no DBC file is
    /// named or its text was not supplied; the core then only counts CAN frames
    /// (`can.undecoded`).
    pub signal_map: Option<Arc<SignalMap>>,
}

impl CoreSpec {
    /// Index of the first channel of `kind` (for `cylinder`, when given).
    pub fn channel_of(&self, kind: ChannelKind, cylinder: Option<u32>) -> Option<u16> {
        self.channels
            .iter()
            .position(|c| c.kind == kind && (cylinder.is_none() || c.cylinder == cylinder))
            .map(|i| i as u16)
    }
}
