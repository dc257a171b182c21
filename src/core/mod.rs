//! The pipeline core: a pure, deterministic state machine from raw records to per-cycle results.
//!
//! ```text
//! Record ─► angle domain ─► cycle assembly ─► filter ─► TDC ─► pegging ─► thermo ─► friction ─► stats
//!           (angle.rs)      (this file)      (butterworth) (tdc) (pegging) (thermo) (friction) (stats)
//! ```
//!
//! **Architecture invariant:** nothing below this module does I/O or reads a clock. Time comes
//! only from the records' own timestamps, so the same records always give the same results,
//! bit for bit, live or replayed.

pub mod angle;
pub mod butterworth;
pub mod camshaft;
pub mod can;
pub mod coverage;
pub mod friction;
pub mod kinematics;
pub mod operating_point;
pub mod pegging;
pub mod spec;
pub mod stats;
pub mod steady;
pub mod tdc;
pub mod tdc_probe;
pub mod thermo;
pub mod trace;
pub mod turbo;

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

use thiserror::Error;

use crate::can_codec::dbc::SignalMap;
use crate::record::{can_flag, CanFrame, Record, ScalarSample};
use crate::result::{
    CycleResult, CylinderResult, Flag, IntervalSource, OperatingPoint, ProcessedTrace, SlowCoverage,
};
use angle::{AngleDomain, SLOT_DROPOUT, SLOT_ENCODER_FAULT, SLOT_SEQUENCE_GAP};
use butterworth::Sos;
pub use can::{CanCounters, Notice};
use kinematics::Geometry;
use spec::{ChannelKind, CoreSpec, Cutoff, Pegging, TdcMethod};
use tdc::TdcEstimator;
use thermo::ExponentWindows;
use trace::{CycleTrace, VolumeTable};

/// Why a core cannot be built from a (validated) config.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CoreError {
    #[error("cylinder {cylinder}: firing TDC {phase_deg} deg is not a whole number of encoder steps of {step_deg} deg")]
    FiringAngleOffGrid {
        cylinder: u32,
        phase_deg: f64,
        step_deg: f64,
    },
}

/// Counters of the whole core.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counters {
    pub records: u64,
    pub cycles: u64,
    pub invalid_cycles: u64,
    /// Invalid cycles by flag (a cycle with two flags counts under each).
    pub invalid_by_flag: BTreeMap<Flag, u64>,
    /// Cycles flagged `slow_gap`, by the channel that had the gap or the held value.
    pub slow_gap_by_channel: BTreeMap<String, u64>,
    pub scalars_unknown_channel: u64,
    /// Raw CAN frames seen; what became of them is in `can`.
    pub can_frames: u64,
    pub can: CanCounters,
    /// Cycles emitted when `cycle.scalar_wait_ms` ran out while a slow channel had not yet
    /// delivered a sample at or after the cycle's end.
    pub scalar_wait_timeouts: u64,
    pub filter_redesigns: u64,
    /// Volume tables built (once per cylinder, and again when the TDC offset moves by more
    /// than the Taylor step covers).
    pub volume_tables: u64,
    pub angle: angle::AngleCounters,
}

/// Volumes of one cylinder's window at a base TDC offset, with the second derivative so that
/// a small change of the offset is applied by a Taylor step instead of a new table.
#[derive(Debug, Clone)]
struct BaseVolumes {
    offset_deg: f64,
    table: VolumeTable,
    d2v: Vec<f64>,
}

/// Offsets this far from the base are applied by the Taylor step (error below 1e-12 of Vd).
const TAYLOR_LIMIT_DEG: f64 = 0.05;

impl BaseVolumes {
    fn new(g: &Geometry, theta0_rec: f64, step: f64, len: usize, offset: f64) -> Self {
        let table = VolumeTable::new(g, theta0_rec + offset, step, len);
        let h = 1e-3;
        let d2v = (0..len)
            .map(|j| {
                let a = table.angle_deg(j);
                (g.dvolume_m3_per_deg(a + h) - g.dvolume_m3_per_deg(a - h)) / (2.0 * h)
            })
            .collect();
        BaseVolumes {
            offset_deg: offset,
            table,
            d2v,
        }
    }

    /// Writes the table at `offset` into `out`: volumes and their derivatives everywhere,
    /// `ln V` only at the samples of `ln_windows_deg` (true angles), the only ones read (the
    /// polytropic exponents), NaN elsewhere.
    fn shifted(&self, offset: f64, out: &mut VolumeTable, ln_windows_deg: [[f64; 2]; 2]) {
        let d = offset - self.offset_deg;
        out.theta0_true_deg = self.table.theta0_true_deg + d;
        out.step_deg = self.table.step_deg;
        let t = &self.table;
        let len = t.v_m3.len();
        out.v_m3.resize(len, 0.0);
        out.dv_m3_per_deg.resize(len, 0.0);
        for ((((v, dv), v0), dv0), d2) in out
            .v_m3
            .iter_mut()
            .zip(out.dv_m3_per_deg.iter_mut())
            .zip(&t.v_m3)
            .zip(&t.dv_m3_per_deg)
            .zip(&self.d2v)
        {
            *v = v0 + d * (dv0 + 0.5 * d * d2);
            *dv = dv0 + d * d2;
        }
        // First order is plenty for a straight-line fit of log p over log V.
        out.ln_v.clear();
        out.ln_v.resize(len, f64::NAN);
        for window in ln_windows_deg {
            for j in out.range(window) {
                out.ln_v[j] = t.ln_v[j] + d * t.dv_m3_per_deg[j] / t.v_m3[j];
            }
        }
    }
}

struct Cylinder {
    number: u32,
    channel: Option<usize>,
    /// Firing TDC in cylinder 1's angle, in slots.
    phase_slots: i64,
    reference: Option<usize>,
    tdc: Option<TdcEstimator>,
    base: Option<BaseVolumes>,
}

struct FilterState {
    sos: Sos,
    margin: usize,
    design_rpm: f64,
}

/// The pipeline core. Feed it records with [`Core::push`]; it appends a result for every
/// completed engine cycle.
pub struct Core {
    spec: CoreSpec,
    geometry: Geometry,
    angle: AngleDomain,
    cylinders: Vec<Cylinder>,
    /// The TDC probes' estimators (`tdc.method = "probe"`).
    probe: Option<tdc_probe::ProbeTdc>,
    /// Slots per cycle (720 deg).
    n: usize,
    /// The latest firing TDC of any cylinder after cylinder 1's, in slots: how far the last
    /// cylinder's window reaches beyond cylinder 1's.
    max_phase_slots: i64,
    /// Absolute slot of cylinder 1's window start of the next cycle.
    next_start: Option<i64>,
    /// Recorded angle (cylinder frame) of every window's first sample.
    theta0_deg: f64,
    next_cycle: u64,
    filter: Option<FilterState>,
    /// Slow samples per channel: time, value (engineering unit), and whether the value lay
    /// outside its DBC range.
    scalars: Vec<VecDeque<(i64, f64, bool)>>,
    /// The latest slow sample taken into a mean per channel: time, value, and whether it lay
    /// out of range (then it is never held).
    last_scalar: Vec<Option<(i64, f64, bool)>>,
    /// The latest time of any slow sample per channel: the channel's watermark.
    scalar_latest: Vec<Option<i64>>,
    /// Recent sample intervals per channel, for a nominal interval learned from the stream.
    intervals: Vec<coverage::IntervalLearner>,
    /// The nominal interval per channel from the DBC message that feeds it (ns).
    dbc_interval_ns: Vec<Option<i64>>,
    /// Standard uncertainty of the flange torque from its accuracy class (N m).
    flange_u_nm: f64,
    /// Scratch: the samples touching the window being averaged.
    touches: Vec<coverage::Touch>,
    /// The latest encoder edge time: how far the sample stream has come.
    stream_t_ns: Option<i64>,
    /// Completed cycles waiting for their slow channels, oldest first.
    pending: VecDeque<Pending>,
    /// The processed traces of the cycle being evaluated.
    cycle_traces: Vec<ProcessedTrace>,
    signal_map: Option<Arc<SignalMap>>,
    can: can::CanState,
    decoded: Vec<(ScalarSample, bool)>,
    rolling: stats::Rolling,
    counters: Counters,
    /// Processed traces waiting to be taken by the driver.
    traces: Vec<ProcessedTrace>,
    /// Steady holds and operator marks → operating points (`[points]`, `[steady]`).
    points: operating_point::PointDetector,
    /// Operating points waiting to be taken by the driver.
    point_out: Vec<OperatingPoint>,
    // Scratch buffers per cylinder, reused from cycle to cycle.
    bufs: Vec<Vec<f64>>,
    filtered: Vec<Vec<f64>>,
    scratch: Vec<f64>,
    vol: VolumeTable,
    reference_buf: Vec<f64>,
}

/// How a slow channel's cycle mean is taken.
#[derive(Debug, Clone, Copy)]
enum SlowMean {
    /// Sampled per edge: the angle mean, taken while the stream held the cycle, and the
    /// window's coverage.
    Edge(Option<f64>, EdgeCoverage),
    /// Slow samples: the time mean over the cycle, taken when the cycle is released.
    Scalar,
}

/// How the finite samples of a channel sampled per edge cover a cycle window.
#[derive(Debug, Clone, Copy)]
struct EdgeCoverage {
    samples: u32,
    /// The longest stretch without a finite sample, in edges (1 when every edge has one).
    max_gap_edges: u32,
    /// The mean time between two edges in the window (ns).
    edge_ns: f64,
}

/// A slow channel's time mean over a window and how its samples cover the window.
#[derive(Debug, Clone, Copy)]
struct ScalarMean {
    mean: Option<f64>,
    /// A sample in the window lay outside its range.
    out_of_range: bool,
    /// The last value was held over the window's end.
    held: bool,
    /// The channel has delivered a sample at some time.
    seen: bool,
    coverage: coverage::WindowCoverage,
    nominal: Option<(i64, IntervalSource)>,
}

/// The coverage of a window by the finite values of a channel sampled per edge.
fn edge_coverage(values: &[f64], edge_ns: f64) -> EdgeCoverage {
    let (mut samples, mut run, mut longest) = (0u32, 0u32, 0u32);
    for v in values {
        if v.is_finite() {
            samples += 1;
            run = 0;
        } else {
            run += 1;
            longest = longest.max(run);
        }
    }
    EdgeCoverage {
        samples,
        max_gap_edges: longest + 1,
        edge_ns,
    }
}

/// The coverage entry of a channel sampled per edge.
fn edge_slow_coverage(channel: String, c: &EdgeCoverage, limit: f64) -> SlowCoverage {
    SlowCoverage {
        channel,
        samples: c.samples,
        max_gap_intervals: Some(f64::from(c.max_gap_edges)),
        nominal_interval_ms: Some(c.edge_ns * 1e-6),
        interval_source: Some(IntervalSource::Encoder),
        held: false,
        slow_gap: f64::from(c.max_gap_edges) > limit,
    }
}

/// A cycle whose angle-domain part is evaluated and whose slow channels (torque,
/// temperatures) may still be arriving.
struct Pending {
    cycle: u64,
    t_start: i64,
    t_last: i64,
    /// The end of the slow channels' window `[t_start, t_end)`.
    t_end: i64,
    speed: (f64, f64, f64),
    flags: Vec<Flag>,
    cylinders: Vec<CylinderResult>,
    n_ind: usize,
    imep_net: Option<f64>,
    imep_gross: Option<f64>,
    pmax: Option<f64>,
    sensitivity: Option<f64>,
    tdc_u_bar: f64,
    /// The torque channel's and each temperature channel's mean, by channel.
    means: Vec<(usize, SlowMean)>,
    /// The camshaft drive torque over cylinder 1's window, and the coverage of its channel.
    cam: Option<camshaft::CamTorque>,
    cam_coverage: Option<(usize, EdgeCoverage)>,
    traces: Vec<ProcessedTrace>,
}

/// A cycle is released regardless of its slow channels when this many wait (a stream whose
/// encoder time stands still while a slow channel has stopped).
const MAX_PENDING: usize = 64;

/// One cylinder's window, gathered for evaluation.
enum Gather {
    /// The cylinder has no pressure channel.
    Missing,
    /// The window cannot be evaluated (non-finite samples, dropout); the flags say why.
    Bad(Vec<Flag>),
    /// The window is ready; the flags so far. It lies in the slot stream from the given
    /// buffer position (margins included) where the stream holds it whole, else in
    /// `Core::bufs`.
    Ready(Vec<Flag>, Option<usize>),
}

/// Whether every sample of `window` is finite, and whether every one lies within `[lo, hi]`,
/// in one pass.
fn screen(window: &[f64], [lo, hi]: [f64; 2]) -> (bool, bool) {
    let (mut finite, mut inside) = (true, true);
    for chunk in window.chunks(64) {
        for &x in chunk {
            finite &= x.is_finite();
            inside &= !(x < lo || x > hi);
        }
        if !finite {
            break;
        }
    }
    (finite, inside)
}

/// The result of a cylinder that could not be evaluated.
fn empty_cylinder(c: &Cylinder, spec: &CoreSpec, flags: Vec<Flag>) -> CylinderResult {
    CylinderResult {
        cylinder: c.number,
        imep_net_bar: None,
        imep_gross_bar: None,
        pmep_bar: None,
        pmax_bar: None,
        pmax_deg: None,
        n_comp: None,
        n_exp: None,
        tdc_offset_deg: spec.tdc.offset_deg[c.number as usize - 1],
        tdc_offset_std_deg: 0.0,
        tdc_sensitivity_bar_per_deg: None,
        peg_offset_bar: None,
        peg_u_bar: None,
        valid: false,
        flags,
    }
}

/// How long a slow value (torque, temperature) is held when no new sample arrives (ns).
const HOLD_NS: i64 = 2_000_000_000;

impl Core {
    pub fn new(spec: &CoreSpec) -> Result<Core, CoreError> {
        let angle = AngleDomain::new(spec);
        let step = angle.step_deg();
        let n = angle.edges_per_rev() * 2;
        let mut cylinders = Vec::new();
        for k in 1..=spec.engine.cylinders {
            let phase = spec.engine.tdc_phase_deg[k as usize - 1];
            let slots = phase / step;
            if (slots - slots.round()).abs() > 1e-9 {
                return Err(CoreError::FiringAngleOffGrid {
                    cylinder: k,
                    phase_deg: phase,
                    step_deg: step,
                });
            }
            let reference = match &spec.pegging {
                Pegging::Manifold { .. } => spec
                    .channel_of(ChannelKind::ManifoldPressure, None)
                    .map(usize::from),
                Pegging::Reference { channels, .. } => {
                    channels.get(k as usize - 1).map(|&c| c as usize)
                }
                _ => None,
            };
            cylinders.push(Cylinder {
                number: k,
                channel: spec
                    .channel_of(ChannelKind::CylinderPressure, Some(k))
                    .map(usize::from),
                phase_slots: slots.round() as i64,
                reference,
                tdc: match spec.tdc.method {
                    TdcMethod::Static | TdcMethod::Probe => None,
                    _ => Some(TdcEstimator::new(spec.tdc.window_cycles as usize)),
                },
                base: None,
            });
        }
        let flange_u_nm = spec.friction.flange_accuracy_class_pct / 100.0
            * spec.friction.flange_nominal_nm
            / 3f64.sqrt();
        let dbc_interval_ns = (0..spec.channels.len())
            .map(|ch| {
                let map = spec.signal_map.as_deref()?;
                map.cycle_time_ns(u16::try_from(ch).ok()?)
            })
            .collect();
        let max_phase_slots = cylinders.iter().map(|c| c.phase_slots).max().unwrap_or(0);
        Ok(Core {
            probe: match spec.tdc.method {
                TdcMethod::Probe => tdc_probe::ProbeTdc::new(spec),
                _ => None,
            },
            max_phase_slots,
            geometry: spec.engine.geometry,
            angle,
            cylinders,
            n,
            next_start: None,
            theta0_deg: 0.0,
            next_cycle: 0,
            filter: None,
            scalars: vec![VecDeque::new(); spec.channels.len()],
            last_scalar: vec![None; spec.channels.len()],
            scalar_latest: vec![None; spec.channels.len()],
            intervals: vec![coverage::IntervalLearner::default(); spec.channels.len()],
            dbc_interval_ns,
            flange_u_nm,
            touches: Vec::new(),
            stream_t_ns: None,
            pending: VecDeque::new(),
            cycle_traces: Vec::new(),
            signal_map: spec.signal_map.clone(),
            can: can::CanState::default(),
            decoded: Vec::new(),
            rolling: stats::Rolling::new(
                spec.friction.window_cycles as usize,
                stats::Systematics {
                    flange_u_nm,
                    vd_total_m3: spec.engine.displacement_total_m3(),
                },
            ),
            counters: Counters::default(),
            traces: Vec::new(),
            points: operating_point::PointDetector::new(spec.points.clone(), spec.steady.clone()),
            point_out: Vec::new(),
            bufs: vec![Vec::new(); spec.engine.cylinders as usize],
            filtered: vec![Vec::new(); spec.engine.cylinders as usize],
            scratch: Vec::new(),
            vol: VolumeTable {
                theta0_true_deg: 0.0,
                step_deg: step,
                v_m3: Vec::new(),
                dv_m3_per_deg: Vec::new(),
                ln_v: Vec::new(),
            },
            reference_buf: Vec::new(),
            spec: spec.clone(),
        })
    }

    /// The spec the core was built from.
    pub fn spec(&self) -> &CoreSpec {
        &self.spec
    }

    /// Takes the processed traces of the cycles emitted so far (every
    /// `record.trace_every_cycles` cycles, one per cylinder).
    pub fn drain_traces(&mut self) -> std::vec::Drain<'_, ProcessedTrace> {
        self.traces.drain(..)
    }

    /// Takes the operating points completed so far, in order: a steady hold or an operator's
    /// mark averaged over `points.cycles` cycles (see [`operating_point`]). Every result the
    /// core emits has passed the detector before it leaves [`Core::push`] or [`Core::finish`].
    pub fn drain_points(&mut self) -> std::vec::Drain<'_, OperatingPoint> {
        self.point_out.drain(..)
    }

    /// Each cylinder's number, the automatic TDC estimator that gives it its offset, and the
    /// shift (deg) to add to that estimator's offsets (non-zero only for a cylinder that follows
    /// another's TDC probe); None for the static method.
    pub fn tdc_estimators(&self) -> impl Iterator<Item = (u32, Option<(&TdcEstimator, f64)>)> + '_ {
        self.cylinders.iter().enumerate().map(|(k, c)| {
            let own = c.tdc.as_ref().map(|e| (e, 0.0));
            let probe = || self.probe.as_ref().map(|p| p.estimator(k, &self.spec.tdc));
            (c.number, own.or_else(probe))
        })
    }

    pub fn counters(&self) -> Counters {
        let mut c = self.counters.clone();
        c.angle = self.angle.counters.clone();
        c.can = self.can.counters.clone();
        c
    }

    /// Takes the notices so far (an unknown CAN identifier the first time it is seen, each
    /// change of a CAN controller's error state), for the driver to log. A driver that never
    /// takes them keeps only the latest 1024.
    pub fn drain_notices(&mut self) -> std::vec::Drain<'_, Notice> {
        self.can.notices.drain(..)
    }

    /// Consumes one record; appends the results of every cycle it completes.
    ///
    /// A completed cycle is held until every slow channel it averages (scalar or CAN-decoded
    /// torque and temperatures) has delivered a sample at or after the cycle's end, or until
    /// the encoder stream is `cycle.scalar_wait_ms` past that end; so the results do not
    /// depend on how the transports interleaved slow samples with sample blocks within that
    /// wait. A channel that never delivered a sample holds nothing.
    pub fn push(&mut self, record: &Record, out: &mut Vec<CycleResult>) {
        self.counters.records += 1;
        match record {
            Record::Encoder(b) => {
                if let Some(&t) = b.t_ns.iter().max() {
                    self.stream_t_ns = Some(self.stream_t_ns.map_or(t, |s| s.max(t)));
                }
                self.angle.push_edges(b)
            }
            Record::Samples(b) => self.angle.push_samples(b),
            Record::Scalar(s) => self.push_scalar(s, false),
            // Decode is the core's first stage, so that a replay decodes the recorded frames
            // exactly as live did.
            Record::Can(f) => {
                self.counters.can_frames += 1;
                self.push_can(f);
            }
            // Operator events are for the log; a mark starts an operating point with the next
            // cycle the core emits.
            Record::Event(e) => {
                if e.kind == "mark" {
                    self.points.mark(&e.text);
                }
                return;
            }
        }
        if matches!(record, Record::Encoder(_) | Record::Samples(_)) && self.angle.advance(false) {
            self.emit_ready(false);
        }
        self.release(out, false);
    }

    /// Ends the stream: commits what is pending and emits the cycles that are complete, with
    /// the filter's look-ahead taken from a reflection of the signal at the end, and every
    /// cycle still waiting for slow samples.
    pub fn finish(&mut self, out: &mut Vec<CycleResult>) {
        self.angle.advance(true);
        self.emit_ready(true);
        self.release(out, true);
    }

    /// Decodes a CAN frame through the config's DBC mapping into slow samples.
    fn push_can(&mut self, frame: &CanFrame) {
        if frame.flags & can_flag::ERROR != 0 {
            self.can.error_frame(frame);
            return;
        }
        let Some(map) = self.signal_map.as_deref() else {
            self.can.counters.undecoded += 1;
            return;
        };
        let mut decoded = std::mem::take(&mut self.decoded);
        decoded.clear();
        let outcome = map.decode_flagged(frame, &mut decoded);
        self.can.count(frame, outcome);
        // The adapter's hardware timestamp says when the signal was sampled; the kernel's
        // receive time adds the transport's delay and jitter, which would move samples across
        // cycle edges.
        let t_ns = frame.hw_t_ns.unwrap_or(frame.t_ns);
        for (mut s, bad) in decoded.drain(..) {
            s.t_ns = t_ns;
            self.push_scalar(&s, bad);
        }
        self.decoded = decoded;
    }

    fn push_scalar(&mut self, s: &ScalarSample, out_of_range: bool) {
        let ch = s.channel as usize;
        let Some(c) = self.spec.channels.get(ch) else {
            self.counters.scalars_unknown_channel += 1;
            return;
        };
        let v = s.value * c.gain + c.offset;
        // A channel's configured range applies to slow samples as to sampled ones.
        let out_of_range = out_of_range || c.range.is_some_and(|[lo, hi]| !(lo..=hi).contains(&v));
        self.scalars[ch].push_back((s.t_ns, v, out_of_range));
        self.scalar_latest[ch] = Some(self.scalar_latest[ch].map_or(s.t_ns, |t| t.max(s.t_ns)));
        // Bound the memory when no cycles complete (e.g. no encoder).
        if self.scalars[ch].len() > 100_000 {
            self.scalars[ch].pop_front();
        }
    }

    /// Mean of a slow channel over [t0, t1), and whether a sample in it lay outside its DBC
    /// range.
    ///
    /// A sample out of range (an open thermocouple reading upscale burnout, an overloaded
    /// amplifier) is no measurement: it takes its interval as any sample does, but its value
    /// is left out of the mean and never held, so a window that only such samples cover has
    /// no value (`None`, flagged) rather than an implausible or stale one.
    ///
    /// A slow sample stands for the interval since the channel's previous sample (a measuring
    /// amplifier sends the mean over its interval; a thermocouple reading holds until the
    /// next). A sample whose interval lies inside the window weighs 1; one whose interval
    /// straddles an edge of the window weighs with the fraction of its interval inside. So a
    /// timestamp that moves across the window's edge shifts weight smoothly instead of a whole
    /// sample, and jitter of the timestamps inside the window changes nothing. The first
    /// sample of a channel weighs 1 if it lies in the window; past the last sample, the last
    /// value holds (up to 2 s) with the fraction of an interval the rest of the window spans.
    ///
    /// The same pass counts the samples and gaps of the window (see [`coverage`]) and learns
    /// the channel's interval from the samples it takes; a held value is reported as such.
    fn scalar_mean(&mut self, ch: usize, t0: i64, t1: i64) -> ScalarMean {
        let q = &mut self.scalars[ch];
        let mut prev = self.last_scalar[ch].map(|(t, _, _)| t);
        let mut prev_value = self.last_scalar[ch].and_then(|(_, v, bad)| (!bad).then_some(v));
        let mut value_before = None;
        let touches = &mut self.touches;
        touches.clear();
        let (mut sum, mut weight, mut bad) = (0.0, 0.0, false);
        let mut interval = None;
        let mut straddles = false;
        let mut held = false;
        while let Some(&(t, v, out_of_range)) = q.front() {
            let w = match prev {
                Some(p) if t > p => {
                    interval = Some(t - p);
                    (t.min(t1) - p.max(t0)).max(0) as f64 / (t - p) as f64
                }
                // The first sample (or one with the time of its predecessor) is a point.
                _ => f64::from(u8::from(t >= t0 && t < t1)),
            };
            if w > 0.0 {
                if out_of_range {
                    bad = true;
                } else {
                    sum += w * v;
                    weight += w;
                }
            }
            if w > 0.0 || (t >= t0 && t < t1) {
                if touches.is_empty() {
                    value_before = prev_value;
                }
                touches.push(coverage::Touch {
                    t_ns: t,
                    prev_ns: prev,
                    value: (!out_of_range).then_some(v),
                });
            }
            if t > t1 {
                // This sample's interval reaches into the next window: keep it for that one.
                straddles = true;
                break;
            }
            q.pop_front();
            if let Some(p) = prev {
                self.intervals[ch].push(t - p);
            }
            self.last_scalar[ch] = Some((t, v, out_of_range));
            prev = Some(t);
            prev_value = (!out_of_range).then_some(v);
        }
        if !straddles {
            // No sample after the window (yet): the last value holds over the rest of it.
            if let (Some((t, v, false)), Some(i)) = (self.last_scalar[ch], interval) {
                if t1 - t <= HOLD_NS && t1 > t.max(t0) {
                    sum += v * (t1 - t.max(t0)) as f64 / i as f64;
                    weight += (t1 - t.max(t0)) as f64 / i as f64;
                    held = true;
                }
            }
        }
        let nominal = coverage::nominal_interval(
            self.spec.channels[ch].interval_ns,
            self.dbc_interval_ns[ch],
            &self.intervals[ch],
        );
        let cov = coverage::assess(&self.touches, value_before, t0, t1, nominal.map(|n| n.0));
        let seen = self.last_scalar[ch].is_some() || !self.touches.is_empty();
        let (mean, out_of_range) = if weight > 0.0 {
            (Some(sum / weight), bad)
        } else {
            match self.last_scalar[ch] {
                Some((t, v, false)) if !bad && t1 - t <= HOLD_NS => {
                    held = true;
                    (Some(v), false)
                }
                // The channel's latest reading is out of range and nothing newer came.
                Some((t, _, true)) if t1 - t <= HOLD_NS => (None, true),
                _ => (None, bad),
            }
        };
        ScalarMean {
            mean,
            out_of_range,
            held,
            seen,
            coverage: cov,
            nominal,
        }
    }

    /// Emits the waiting cycles, oldest first, whose slow channels are complete or whose
    /// wait is over; with `all`, every waiting cycle.
    fn release(&mut self, out: &mut Vec<CycleResult>, all: bool) {
        while let Some(p) = self.pending.front() {
            let behind = p.means.iter().any(|&(ch, m)| {
                matches!(m, SlowMean::Scalar) && self.scalar_latest[ch].is_some_and(|t| t < p.t_end)
            });
            if behind && !all && self.pending.len() <= MAX_PENDING {
                let waited_out = self
                    .stream_t_ns
                    .is_some_and(|t| t > p.t_end.saturating_add(self.spec.cycle.scalar_wait_ns));
                if !waited_out {
                    break;
                }
                self.counters.scalar_wait_timeouts += 1;
            }
            let p = self.pending.pop_front().expect("the front exists");
            let r = self.finalize(p);
            if let Some(point) = self.points.push(&r) {
                self.point_out.push(point);
            }
            out.push(r);
        }
    }

    fn emit_ready(&mut self, at_end: bool) {
        if !self.angle.started() {
            return;
        }
        let step = self.angle.step_deg();
        let n = self.n as i64;
        if self.next_start.is_none() {
            // The first slot at or after a window start, in cylinder 1's recorded angle.
            let origin = self.angle.stream.origin_deg;
            let start = self.spec.cycle.start_deg;
            let gap = (start - origin).rem_euclid(720.0);
            let s0 = (gap / step - 1e-9).ceil() as i64;
            self.next_start = Some(s0);
            let a = origin + s0 as f64 * step;
            self.theta0_deg = start + (a - start).rem_euclid(720.0);
        }
        let max_phase = self.max_phase_slots;
        loop {
            if self.filter.is_none() && self.spec.filter.is_some() {
                // Design the filter before the first cycle so that its look-ahead is known
                // when the cycle is cut: the speed of the last committed revolution.
                let st = &self.angle.stream;
                let rev = self.angle.edges_per_rev();
                if st.t_ns.len() > rev {
                    let dt = st.t_ns[st.t_ns.len() - 1] - st.t_ns[st.t_ns.len() - 1 - rev];
                    if dt > 0 {
                        self.update_filter(60.0 / (dt as f64 * 1e-9));
                    }
                }
            }
            let start = self.next_start.unwrap_or(0);
            let margin = self.filter.as_ref().map_or(0, |f| f.margin) as i64;
            let end = self.angle.stream.end();
            let need = start + n + max_phase + 1 + margin;
            let complete = if at_end {
                // Only the closure sample and the look-ahead may be missing.
                end >= start + n + max_phase
            } else {
                end >= need
            };
            if !complete {
                break;
            }
            let pending = self.cycle(start);
            self.pending.push_back(pending);
            self.next_start = Some(start + n);
            self.next_cycle += 1;
            self.angle.stream.drain_before(start + n - margin.max(1));
        }
    }

    /// Evaluates the angle-domain part of the engine cycle whose cylinder-1 window starts at
    /// absolute slot `s0`; [`Core::finalize`] adds the slow channels.
    fn cycle(&mut self, s0: i64) -> Pending {
        let n = self.n;
        let step = self.angle.step_deg();
        let mut flags = Vec::new();

        // Speed from cylinder 1's window.
        let st = &self.angle.stream;
        let t_at = |s: i64| st.pos(s).map(|p| st.t_ns[p]);
        let t_start = t_at(s0).unwrap_or(0);
        let t_last = t_at(s0 + n as i64 - 1).unwrap_or(t_start);
        let t_close = t_at(s0 + n as i64);
        let (speed_rpm, speed_min, speed_max) = {
            let span = match t_close {
                Some(t) => (t - t_start, n),
                None => (t_last - t_start, n - 1),
            };
            let rpm = if span.0 > 0 {
                span.1 as f64 * step / 360.0 / (span.0 as f64 * 1e-9) * 60.0
            } else {
                f64::NAN
            };
            // Instantaneous speed from edge to edge: the shortest interval is the fastest.
            let times = &st.t_ns[st.range(s0, s0 + n as i64 + 1)];
            // Four lanes, so that the comparisons do not wait for each other.
            let (mut lo, mut hi) = ([i64::MAX; 4], [0i64; 4]);
            let dts = times.windows(2).map(|w| w[1] - w[0]);
            for (i, dt) in dts.enumerate() {
                let lane = i % 4;
                if dt > 0 {
                    lo[lane] = lo[lane].min(dt);
                    hi[lane] = hi[lane].max(dt);
                }
            }
            let (dt_min, dt_max) = (
                lo.into_iter().min().unwrap_or(i64::MAX),
                hi.into_iter().max().unwrap_or(0),
            );
            let rpm_of = |dt: i64| step / 360.0 / (dt as f64 * 1e-9) * 60.0;
            if dt_max > 0 {
                (rpm, rpm_of(dt_max), rpm_of(dt_min))
            } else {
                (rpm, f64::NAN, f64::NAN)
            }
        };
        let speed_ok = speed_rpm.is_finite() && speed_rpm >= self.spec.limits.speed_min_rpm;
        if !speed_ok {
            flags.push(Flag::SpeedLow);
        }
        if speed_ok {
            self.update_filter(speed_rpm);
        }

        // Faults over every slot any cylinder uses.
        let st = &self.angle.stream;
        let max_phase = self.max_phase_slots;
        let faults = st.faults_in(s0, s0 + n as i64 + max_phase);
        if faults & SLOT_ENCODER_FAULT != 0 {
            flags.push(Flag::EncoderFault);
        }
        if faults & SLOT_SEQUENCE_GAP != 0 {
            flags.push(Flag::SequenceGap);
        }

        // Cylinders.
        let windows = ExponentWindows {
            compression_deg: self.spec.cycle.n_comp_window_deg,
            expansion_deg: self.spec.cycle.n_exp_window_deg,
        };
        let mut cyl_results = Vec::with_capacity(self.cylinders.len());
        let mut sens_sum = 0.0;
        let mut tdc_u_sum = 0.0;
        self.probe_cycle(s0);
        let gathers: Vec<Gather> = (0..self.cylinders.len())
            .map(|k| self.gather(k, s0))
            .collect();
        self.filter_ready(&gathers);
        for (k, gather) in gathers.into_iter().enumerate() {
            let r = match gather {
                Gather::Missing => (
                    empty_cylinder(&self.cylinders[k], &self.spec, vec![Flag::CylinderMissing]),
                    0.0,
                ),
                Gather::Bad(flags) => (empty_cylinder(&self.cylinders[k], &self.spec, flags), 0.0),
                Gather::Ready(flags, _) => self.evaluate(k, s0, t_last, flags, &windows),
            };
            if let Some(s) = r.0.tdc_sensitivity_bar_per_deg {
                sens_sum += s;
                tdc_u_sum += s.abs() * r.1;
            }
            cyl_results.push(r.0);
        }
        let indicated: Vec<&CylinderResult> = cyl_results
            .iter()
            .filter(|c| c.imep_net_bar.is_some())
            .collect();
        let n_ind = indicated.len();
        if self.cylinders.iter().any(|c| c.channel.is_none()) {
            flags.push(Flag::CylinderMissing);
        }
        let mean_of = |f: fn(&CylinderResult) -> Option<f64>| {
            (n_ind > 0).then(|| indicated.iter().filter_map(|c| f(c)).sum::<f64>() / n_ind as f64)
        };
        let imep_net = mean_of(|c| c.imep_net_bar);
        let imep_gross = mean_of(|c| c.imep_gross_bar);
        let pmax = indicated
            .iter()
            .filter_map(|c| c.pmax_bar)
            .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x))));
        let sensitivity = (n_ind > 0).then(|| sens_sum / n_ind as f64);
        let tdc_u_bar = if n_ind > 0 {
            tdc_u_sum / n_ind as f64
        } else {
            0.0
        };

        // Torque and temperatures: the angle mean over cylinder 1's window when sampled per
        // edge (work = integral of T dtheta), taken now while the stream holds the window;
        // the time mean of the slow samples within the cycle when the cycle is released.
        let t_end = t_close.unwrap_or(t_last);
        let slow = self
            .spec
            .friction
            .torque_channel
            .map(usize::from)
            .into_iter()
            .chain((0..self.spec.channels.len()).filter(|&ch| {
                matches!(
                    self.spec.channels[ch].kind,
                    ChannelKind::Temperature
                        | ChannelKind::ManifoldPressure
                        | ChannelKind::OilPressure
                )
            }));
        let edge_ns = (t_end - t_start) as f64 / n as f64;
        let mut means = Vec::new();
        for ch in slow {
            let m = if self.angle.stream.values[ch].is_empty() {
                SlowMean::Scalar
            } else {
                let (mean, cov) = self.edge_mean_cov(ch, s0, edge_ns);
                SlowMean::Edge(mean, cov)
            };
            means.push((ch, m));
        }
        let cam = self.cam_torque(s0, &cyl_results);
        let cam_coverage = (0..self.spec.channels.len())
            .find(|&ch| self.spec.channels[ch].kind == ChannelKind::CamTorque)
            .filter(|&ch| !self.angle.stream.values[ch].is_empty())
            .map(|ch| (ch, self.edge_cov(ch, s0, edge_ns)));
        Pending {
            cycle: self.next_cycle,
            t_start,
            t_last,
            t_end,
            speed: (speed_rpm, speed_min, speed_max),
            flags,
            cylinders: cyl_results,
            n_ind,
            imep_net,
            imep_gross,
            pmax,
            sensitivity,
            tdc_u_bar,
            means,
            cam,
            cam_coverage,
            traces: std::mem::take(&mut self.cycle_traces),
        }
    }

    /// The camshaft torque channel's means over cylinder 1's window starting at slot `s0`, at
    /// the true angles of cylinder 1's TDC offset this cycle; the same samples go into the
    /// cylinder-1 trace of this cycle, if one is being logged.
    fn cam_torque(&mut self, s0: i64, cylinders: &[CylinderResult]) -> Option<camshaft::CamTorque> {
        let ch = (0..self.spec.channels.len())
            .find(|&ch| self.spec.channels[ch].kind == ChannelKind::CamTorque)?;
        let st = &self.angle.stream;
        let p0 = st.pos(s0)?;
        let values = st.values[ch].get(p0..p0 + self.n)?;
        let offset = cylinders
            .iter()
            .find(|c| c.cylinder == 1)
            .map_or(self.spec.tdc.offset_deg[0], |c| c.tdc_offset_deg);
        let theta0 = self.theta0_deg + offset;
        let step = self.angle.step_deg();
        if let Some(t) = self
            .cycle_traces
            .iter_mut()
            .find(|t| t.cycle == self.next_cycle && t.cylinder == 1)
        {
            let d = self.spec.traces.decimation.max(1) as usize;
            let closed = st.values[ch].get(p0..p0 + self.n + 1).unwrap_or(values);
            t.cam_torque_nm = closed.iter().step_by(d).map(|&v| v as f32).collect();
        }
        camshaft::cycle_means(
            values,
            theta0,
            step,
            &self.spec.camshaft,
            self.spec.engine.displacement_total_m3(),
        )
    }

    /// A slow channel's cycle mean and the standard uncertainty (channel unit) that the
    /// placement of its samples adds; flags a value outside its DBC range, and a gap or a held
    /// value (`slow_gap`); appends the channel's coverage to `slow`.
    fn slow_mean(
        &mut self,
        p: &Pending,
        ch: usize,
        flags: &mut Vec<Flag>,
        slow: &mut Vec<SlowCoverage>,
    ) -> (Option<f64>, f64) {
        let limit = self.spec.cycle.slow_gap_intervals;
        let name = self.spec.channels[ch].name.clone();
        match p.means.iter().find(|m| m.0 == ch).map(|m| m.1) {
            Some(SlowMean::Edge(m, c)) => {
                slow.push(edge_slow_coverage(name, &c, limit));
                if f64::from(c.max_gap_edges) > limit {
                    flags.push(Flag::SlowGap);
                }
                (m, 0.0)
            }
            Some(SlowMean::Scalar) | None => {
                let m = self.scalar_mean(ch, p.t_start, p.t_end);
                if m.out_of_range {
                    flags.push(Flag::OutOfRange);
                    if m.mean.is_none() {
                        // Out-of-range readings left the channel without a value for the
                        // cycle: for the operator, a dropout of that sensor.
                        flags.push(Flag::SensorDropout);
                    }
                }
                let gap = m
                    .nominal
                    .map(|(i, _)| m.coverage.max_gap_ns as f64 / i as f64);
                // A channel that never delivered anything is missing, not gappy: its value
                // is null (and, for the torque, the cycle is flagged `torque_missing`). Before
                // a channel's interval is known (its first few samples, without a config or
                // DBC interval) there is nothing to measure a gap in; a held value still
                // flags.
                let gappy = m.held || (m.seen && gap.is_some_and(|g| g > limit));
                if gappy {
                    flags.push(Flag::SlowGap);
                }
                slow.push(SlowCoverage {
                    channel: name,
                    samples: m.coverage.samples,
                    max_gap_intervals: if m.seen { gap } else { None },
                    nominal_interval_ms: m.nominal.map(|(i, _)| i as f64 * 1e-6),
                    interval_source: m.nominal.map(|(_, s)| s),
                    held: m.held,
                    slow_gap: gappy,
                });
                (m.mean, m.coverage.u_placement)
            }
        }
    }

    /// Completes a cycle with its slow channels: torque, friction, temperatures, validity
    /// and the rolling statistics.
    fn finalize(&mut self, p: Pending) -> CycleResult {
        let mut flags = p.flags.clone();
        let mut slow = Vec::new();
        let (speed_rpm, speed_min, speed_max) = p.speed;
        let (torque, torque_u_nm) = match self.spec.friction.torque_channel {
            Some(ch) => self.slow_mean(&p, ch as usize, &mut flags, &mut slow),
            None => (None, 0.0),
        };
        let torque = torque.map(|t| t * self.spec.friction.flange_sign);
        if self.spec.friction.torque_channel.is_some() && torque.is_none() {
            flags.push(Flag::TorqueMissing);
        }

        // Temperatures.
        let mut temperatures_c = BTreeMap::new();
        for ch in 0..self.spec.channels.len() {
            if self.spec.channels[ch].kind != ChannelKind::Temperature {
                continue;
            }
            let (value, _) = self.slow_mean(&p, ch, &mut flags, &mut slow);
            if let Some(v) = value {
                temperatures_c.insert(self.spec.channels[ch].name.clone(), v);
            }
        }

        // The intake and oil supply pressures: the cycle mean of the first channel of each
        // kind.
        let mut first_mean = |kind| {
            let ch =
                (0..self.spec.channels.len()).find(|&ch| self.spec.channels[ch].kind == kind)?;
            self.slow_mean(&p, ch, &mut flags, &mut slow).0
        };
        let intake_pressure_bar = first_mean(ChannelKind::ManifoldPressure);
        let oil_pressure_bar = first_mean(ChannelKind::OilPressure);
        if let Some((ch, c)) = p.cam_coverage {
            let limit = self.spec.cycle.slow_gap_intervals;
            let entry = edge_slow_coverage(self.spec.channels[ch].name.clone(), &c, limit);
            if entry.slow_gap {
                flags.push(Flag::SlowGap);
            }
            slow.push(entry);
        }

        let (imep_net, n_ind, cyl_results) = (p.imep_net, p.n_ind, p.cylinders);
        let vd_total = self.spec.engine.displacement_total_m3();
        let fr = match (imep_net, torque) {
            (Some(i), Some(t)) if speed_rpm.is_finite() => {
                Some(friction::friction(i, t, vd_total, speed_rpm))
            }
            _ => None,
        };
        // A motored or fired engine's friction is positive: a negative FMEP is a measurement
        // error (TDC, torque zero or sign), and "valid" would promise it.
        if fr.is_some_and(|f| f.fmep_bar < 0.0) {
            flags.push(Flag::NegativeFmep);
        }
        for c in &cyl_results {
            for f in &c.flags {
                if !flags.contains(f) {
                    flags.push(*f);
                }
            }
        }
        flags.sort();
        flags.dedup();
        let valid = n_ind > 0
            && fr.is_some()
            && flags.iter().all(|f| matches!(f, Flag::CylinderMissing))
            && cyl_results
                .iter()
                .all(|c| c.valid || c.imep_net_bar.is_none());
        if valid {
            if let (Some(f), Some(i)) = (fr, imep_net) {
                self.rolling.push(f.fmep_bar, i, f.bmep_bar, p.tdc_u_bar);
            }
        } else {
            self.counters.invalid_cycles += 1;
            for f in &flags {
                *self.counters.invalid_by_flag.entry(*f).or_default() += 1;
            }
            for c in slow.iter().filter(|c| c.slow_gap) {
                *self
                    .counters
                    .slow_gap_by_channel
                    .entry(c.channel.clone())
                    .or_default() += 1;
            }
        }
        self.counters.cycles += 1;
        for t in p.traces {
            // A driver that never takes the traces (analyze, tests) keeps only the latest.
            if self.traces.len() >= 256 {
                self.traces.remove(0);
            }
            self.traces.push(t);
        }
        let finite = |x: f64| x.is_finite().then_some(x);
        // This cycle's own FMEP uncertainty: where the torque samples lie in the window, the
        // flange class and the TDC, independent of each other. The rolling mean's U keeps the
        // statistics of the window instead of the placement term.
        let nm_per_bar = friction::fmep_to_torque_nm(1.0, vd_total);
        let fmep_u_bar = fr.map(|_| {
            let torque_u_bar = torque_u_nm / nm_per_bar;
            let flange_u_bar = self.flange_u_nm / nm_per_bar;
            (torque_u_bar.powi(2) + flange_u_bar.powi(2) + p.tdc_u_bar.powi(2)).sqrt()
        });
        CycleResult {
            cycle: p.cycle,
            t_end_ns: p.t_last,
            speed_rpm: finite(speed_rpm),
            speed_min_rpm: finite(speed_min),
            speed_max_rpm: finite(speed_max),
            valid,
            flags,
            imep_net_bar: imep_net,
            imep_gross_bar: p.imep_gross,
            pmep_bar: imep_net.zip(p.imep_gross).map(|(a, b)| a - b),
            bmep_bar: fr.map(|f| f.bmep_bar),
            fmep_bar: fr.map(|f| f.fmep_bar),
            fmep_u_bar,
            torque_nm: torque,
            friction_torque_nm: fr.map(|f| f.friction_torque_nm),
            friction_power_kw: fr.map(|f| f.friction_power_kw),
            pmax_bar: p.pmax,
            intake_pressure_bar,
            oil_pressure_bar,
            cam_torque_mean_nm: p.cam.map(|c| c.mean_nm),
            cam_torque_event_mean_nm: p.cam.map(|c| c.event_mean_nm),
            cam_drive_fmep_bar: p.cam.map(|c| c.drive_fmep_bar),
            tdc_sensitivity_bar_per_deg: p.sensitivity,
            cylinders: cyl_results,
            temperatures_c,
            slow,
            stats: self.rolling.stats(),
        }
    }

    /// The angle mean of a channel sampled per edge over cylinder 1's window starting at slot
    /// `s0` (work = integral of T dtheta), and the window's coverage by the channel, in one
    /// pass: [`Core::edge_cov`] and the plain sum, whose order it keeps.
    fn edge_mean_cov(&self, ch: usize, s0: i64, edge_ns: f64) -> (Option<f64>, EdgeCoverage) {
        let n = self.n;
        let st = &self.angle.stream;
        let Some(values) = st.pos(s0).and_then(|p0| st.values[ch].get(p0..p0 + n)) else {
            return (None, self.edge_cov(ch, s0, edge_ns));
        };
        // `Iterator::sum` starts from -0.0.
        let mut sum = -0.0;
        let (mut samples, mut run, mut longest) = (0u32, 0u32, 0u32);
        for &v in values {
            sum += v;
            if v.is_finite() {
                samples += 1;
                run = 0;
            } else {
                run += 1;
                longest = longest.max(run);
            }
        }
        let mean = sum / n as f64;
        let mut c = EdgeCoverage {
            samples,
            max_gap_edges: longest + 1,
            edge_ns,
        };
        if values.is_empty() {
            c.max_gap_edges = self.n as u32;
        }
        (mean.is_finite().then_some(mean), c)
    }

    /// Adds the cycle at slot `s0` of every TDC probe to its estimator: the raw samples of the
    /// probe cylinder's window, unfiltered (the estimator fits its own lines).
    fn probe_cycle(&mut self, s0: i64) {
        let Some(probe) = &mut self.probe else {
            return;
        };
        let n = self.n;
        let st = &self.angle.stream;
        let channels: Vec<(usize, usize)> = probe.channels().collect();
        for (k, ch) in channels {
            let start = s0 + self.cylinders[k].phase_slots;
            // Only a whole window has the angles the estimator assumes.
            let values = st.values[ch]
                .get(st.range(start, start + n as i64 + 1))
                .filter(|v| v.len() == n + 1);
            let w = tdc_probe::ProbeWindow {
                theta0_deg: self.theta0_deg,
                step_deg: self.angle.step_deg(),
                signal_v: values.unwrap_or(&[]),
            };
            // A refused cycle adds nothing; the estimate goes on from the others.
            let _ = probe.push(k, &w, &self.geometry, &self.spec.tdc);
        }
    }

    /// The coverage of cylinder 1's window starting at slot `s0` by a channel sampled per edge;
    /// a window the stream does not hold has no sample.
    fn edge_cov(&self, ch: usize, s0: i64, edge_ns: f64) -> EdgeCoverage {
        let st = &self.angle.stream;
        let values = st
            .pos(s0)
            .and_then(|p0| st.values[ch].get(p0..p0 + self.n))
            .unwrap_or(&[]);
        let mut c = edge_coverage(values, edge_ns);
        if values.is_empty() {
            c.max_gap_edges = self.n as u32;
        }
        c
    }

    /// (Re)designs the pressure filter for the cycle's speed.
    fn update_filter(&mut self, speed_rpm: f64) {
        let Some(spec) = &self.spec.filter else {
            return;
        };
        let samples_per_rev = self.angle.edges_per_rev() as u32;
        if let Some(f) = &self.filter {
            let moved = (speed_rpm - f.design_rpm).abs() / f.design_rpm * 100.0;
            if matches!(spec.cutoff, Cutoff::Orders(_)) || moved <= spec.redesign_tolerance_pct {
                return;
            }
        }
        let sos = match spec.cutoff {
            Cutoff::Hz(hz) => {
                butterworth::design_lowpass_for_speed(spec.order, hz, samples_per_rev, speed_rpm)
            }
            Cutoff::Orders(o) => butterworth::design_lowpass_orders(spec.order, o, samples_per_rev),
        };
        match sos {
            Ok(sos) => {
                let margin = sos.settle_len(1e-12).min(self.n);
                self.counters.filter_redesigns += 1;
                self.filter = Some(FilterState {
                    sos,
                    margin,
                    design_rpm: speed_rpm,
                });
            }
            // The cutoff lies above the Nyquist frequency at this speed: nothing to filter.
            Err(_) => self.filter = None,
        }
    }

    /// Gathers cylinder `k`'s window of the cycle at slot `s0`, with the filter's margins on
    /// both sides (an odd reflection where the stream ends), into `self.bufs[k]`.
    fn gather(&mut self, k: usize, s0: i64) -> Gather {
        let n = self.n;
        let Some(ch) = self.cylinders[k].channel else {
            return Gather::Missing;
        };
        let start = s0 + self.cylinders[k].phase_slots;
        let margin = self.filter.as_ref().map_or(0, |f| f.margin);
        let st = &self.angle.stream;
        let values = &st.values[ch];
        let buf = &mut self.bufs[k];
        buf.clear();
        let avail_lo = st.first;
        let avail_hi = st.first + values.len() as i64; // exclusive
        let lo = start - margin as i64;
        let total = n + 1 + 2 * margin;
        if avail_hi <= avail_lo {
            return Gather::Bad(vec![Flag::SensorDropout]);
        }
        let mut at = None;
        if lo >= avail_lo && lo + total as i64 <= avail_hi {
            // The usual case: the filter reads the stream itself, no copy.
            at = Some((lo - avail_lo) as usize);
        } else {
            let get = |s: i64| values[(s - avail_lo) as usize];
            let last = avail_hi - 1;
            for s in lo..lo + total as i64 {
                let v = if s < avail_lo {
                    2.0 * get(avail_lo) - get((2 * avail_lo - s).min(last))
                } else if s > last {
                    2.0 * get(last) - get((2 * last - s).max(avail_lo))
                } else {
                    get(s)
                };
                buf.push(v);
            }
            if start + n as i64 > last {
                // The stream ended one sample short: close the cycle periodically.
                buf[margin + n] = buf[margin];
            }
        }
        let window = match at {
            Some(p) => &values[p + margin..p + margin + n + 1],
            None => &buf[margin..margin + n + 1],
        };
        let mut flags = Vec::new();
        if st.faults_in(start, start + n as i64) & SLOT_DROPOUT != 0 {
            flags.push(Flag::SensorDropout);
        }
        let range = self.spec.channels[ch].range;
        let (finite, inside) = screen(window, range.unwrap_or([f64::NEG_INFINITY, f64::INFINITY]));
        if !finite {
            if !flags.contains(&Flag::SensorDropout) {
                flags.push(Flag::NonFinite);
            }
            return Gather::Bad(flags);
        }
        if range.is_some() && !inside {
            flags.push(Flag::OutOfRange);
        }
        Gather::Ready(flags, at)
    }

    /// Filters the gathered windows of the ready cylinders into `self.filtered`, four
    /// cylinders at a time so that their recursions overlap in the processor.
    fn filter_ready(&mut self, gathers: &[Gather]) {
        let n = self.n;
        let margin = self.filter.as_ref().map_or(0, |f| f.margin);
        let ready: Vec<usize> = (0..gathers.len())
            .filter(|&k| matches!(gathers[k], Gather::Ready(..)))
            .collect();
        let total = n + 1 + 2 * margin;
        let (stream, bufs, cylinders) = (&self.angle.stream, &self.bufs, &self.cylinders);
        let input = |k: usize| -> &[f64] {
            match (&gathers[k], cylinders[k].channel) {
                (Gather::Ready(_, Some(p)), Some(ch)) => &stream.values[ch][*p..*p + total],
                _ => bufs[k].as_slice(),
            }
        };
        for &k in &ready {
            self.filtered[k].resize(n + 1, 0.0);
        }
        let mut done = vec![false; gathers.len()];
        if let Some(f) = &self.filter {
            for group in ready.chunks(4) {
                if let [a, b, c, d] = *group {
                    let idx = [a, b, c, d];
                    let mut outs: [Vec<f64>; 4] =
                        std::array::from_fn(|i| std::mem::take(&mut self.filtered[idx[i]]));
                    let ins: [&[f64]; 4] = std::array::from_fn(|i| input(idx[i]));
                    let ok = f
                        .sos
                        .filtfilt_window_multi::<4>(
                            ins,
                            margin,
                            outs.each_mut().map(|v| v.as_mut_slice()),
                            &mut self.scratch,
                        )
                        .is_ok();
                    for (i, out) in outs.into_iter().enumerate() {
                        self.filtered[idx[i]] = out;
                        done[idx[i]] = ok;
                    }
                } else {
                    for &k in group {
                        done[k] = f
                            .sos
                            .filtfilt_window(
                                input(k),
                                margin,
                                &mut self.filtered[k],
                                &mut self.scratch,
                            )
                            .is_ok();
                    }
                }
            }
        }
        for &k in &ready {
            if !done[k] {
                let (buf, out) = (input(k), &mut self.filtered[k]);
                out.copy_from_slice(&buf[margin..margin + n + 1]);
            }
        }
    }

    /// Evaluates one gathered and filtered cylinder; returns its result and its TDC standard
    /// uncertainty (deg).
    fn evaluate(
        &mut self,
        k: usize,
        s0: i64,
        t_end_ns: i64,
        mut flags: Vec<Flag>,
        windows: &ExponentWindows,
    ) -> (CylinderResult, f64) {
        let n = self.n;
        let step = self.angle.step_deg();
        let number = self.cylinders[k].number;
        let prior = self.spec.tdc.offset_deg[k];
        let start = s0 + self.cylinders[k].phase_slots;

        // TDC.
        let trace = CycleTrace {
            theta0_deg: self.theta0_deg,
            step_deg: step,
            pressure_bar: &self.filtered[k],
        };
        // The rolling estimate of the automatic method (the probe's, or this cylinder's own,
        // fed with this cycle first); None for the static method.
        let spec = &self.spec.tdc;
        let estimate = match &mut self.cylinders[k].tdc {
            None => self.probe.as_ref().map(|p| p.offset(k, spec)),
            Some(est) => {
                est.push(match spec.method {
                    TdcMethod::LossAngle => tdc::loss_angle_cycle(&trace, spec.loss_angle_deg),
                    _ => tdc::model_fit(&trace, &self.geometry, prior),
                });
                Some(est.estimate())
            }
        };
        let (offset, offset_std, u_deg) = match estimate {
            Some(Some(e)) if e.cycles >= (spec.window_cycles as usize).min(10) => {
                let u = (spec.uncertainty_deg.powi(2) + e.std_deg.powi(2) / e.cycles as f64).sqrt();
                (e.offset_deg, e.std_deg, u)
            }
            // An automatic method that has too few cycles yet uses the prior, flagged.
            Some(_) => {
                flags.push(Flag::TdcUncalibrated);
                (prior, 0.0, spec.uncertainty_deg)
            }
            None => (prior, 0.0, spec.uncertainty_deg),
        };

        // Volumes at the true angles.
        let rebuild = match &self.cylinders[k].base {
            Some(b) => (offset - b.offset_deg).abs() > TAYLOR_LIMIT_DEG,
            None => true,
        };
        if rebuild {
            self.counters.volume_tables += 1;
            self.cylinders[k].base = Some(BaseVolumes::new(
                &self.geometry,
                self.theta0_deg,
                step,
                n + 1,
                offset,
            ));
        }
        let base = self.cylinders[k].base.as_ref().expect("built above");
        let vol: &VolumeTable = if base.offset_deg == offset {
            &base.table
        } else {
            base.shifted(
                offset,
                &mut self.vol,
                [windows.compression_deg, windows.expansion_deg],
            );
            &self.vol
        };

        // Pegging.
        let reference = match self.cylinders[k].reference {
            Some(rc) => {
                let st = &self.angle.stream;
                let v = &st.values[rc];
                self.reference_buf.clear();
                let r = st.range(start, start + n as i64 + 1);
                match v.get(r) {
                    Some(x) if x.len() == n + 1 => self.reference_buf.extend_from_slice(x),
                    // Where the stream starts late or ends early the reference is missing:
                    // pegging fails for this cycle.
                    _ => self.reference_buf.resize(n + 1, f64::NAN),
                }
                Some(self.reference_buf.as_slice())
            }
            None => None,
        };
        let peg = match &self.spec.pegging {
            Pegging::None => Some(pegging::Peg {
                offset_bar: 0.0,
                u_bar: None,
            }),
            method => match pegging::peg(method, &trace, vol, reference) {
                Ok(pg) if pg.offset_bar.is_finite() => Some(pg),
                _ => None,
            },
        };
        if peg.is_none() {
            flags.push(Flag::PeggingFailed);
        }
        let c = peg.map_or(0.0, |pg| pg.offset_bar);
        // Peg and find the extremes in one pass, in four lanes so that the comparisons do not
        // wait for each other (a NaN is skipped in every lane alike).
        let (mut lo, mut hi) = ([f64::INFINITY; 4], [f64::NEG_INFINITY; 4]);
        let mut lanes = self.filtered[k].chunks_exact_mut(4);
        for x in &mut lanes {
            for i in 0..4 {
                x[i] += c;
                lo[i] = if x[i] < lo[i] { x[i] } else { lo[i] };
                hi[i] = if x[i] > hi[i] { x[i] } else { hi[i] };
            }
        }
        for x in lanes.into_remainder() {
            *x += c;
            lo[0] = if *x < lo[0] { *x } else { lo[0] };
            hi[0] = if *x > hi[0] { *x } else { hi[0] };
        }
        let lo = lo
            .into_iter()
            .fold(f64::INFINITY, |m, x| if x < m { x } else { m });
        let hi = hi
            .into_iter()
            .fold(f64::NEG_INFINITY, |m, x| if x > m { x } else { m });
        let lim = &self.spec.limits;
        if (lo < lim.pressure_min_bar || hi > lim.pressure_max_bar)
            && !flags.contains(&Flag::OutOfRange)
        {
            flags.push(Flag::OutOfRange);
        }
        let ind = thermo::indicated(&self.filtered[k], vol, &self.geometry, windows);
        let every = self.spec.traces.every_cycles as u64;
        if every > 0 && self.next_cycle % every == 0 {
            let d = self.spec.traces.decimation.max(1) as usize;
            self.cycle_traces.push(ProcessedTrace {
                cycle: self.next_cycle,
                cylinder: self.cylinders[k].number,
                t_end_ns,
                angle_start_deg: vol.theta0_true_deg,
                angle_step_deg: vol.step_deg * d as f64,
                pressure_bar: self.filtered[k]
                    .iter()
                    .step_by(d)
                    .map(|&p| p as f32)
                    .collect(),
                volume_cm3: vol
                    .v_m3
                    .iter()
                    .step_by(d)
                    .map(|&v| (v * 1e6) as f32)
                    .collect(),
                cam_torque_nm: Vec::new(),
            });
        }
        let finite = |x: f64| x.is_finite().then_some(x);
        flags.sort();
        flags.dedup();
        (
            CylinderResult {
                cylinder: number,
                imep_net_bar: finite(ind.imep_net_bar),
                imep_gross_bar: finite(ind.imep_gross_bar),
                pmep_bar: finite(ind.pmep_bar),
                pmax_bar: finite(ind.pmax_bar),
                pmax_deg: finite(ind.pmax_deg),
                n_comp: ind.n_comp,
                n_exp: ind.n_exp,
                tdc_offset_deg: offset,
                tdc_offset_std_deg: offset_std,
                tdc_sensitivity_bar_per_deg: finite(ind.sensitivity_bar_per_deg),
                peg_offset_bar: peg.map(|pg| pg.offset_bar),
                peg_u_bar: peg.and_then(|pg| pg.u_bar),
                valid: flags.is_empty(),
                flags,
            },
            u_deg,
        )
    }
}
