//! The pipeline core: a pure, deterministic state machine from raw records to per-cycle results.
//!
//! This file is the orchestrator: [`Core::push`] hands each record to its stage and cuts a
//! cycle when the slot stream holds one whole; the stages live in files of their own:
//!
//! ```text
//! Record ─► angle.rs ─► cycle.rs ─► per cylinder: window.rs ─► filter.rs ─► cylinder.rs ─► finalize.rs
//!  slow samples, CAN ─► slow.rs (means when a cycle is released)  (tdc, volumes, pegging, thermo, combustion)
//! ```
//!
//! Each cycle's samples are walked once per stage that needs them, with no buffer where a
//! running sum will do: the filter reads the slot stream in place and writes the window once;
//! pegging adds its offset and finds the extremes in one pass; both work integrals share one.
//! Combustion is one call after the indicated values. `cargo bench --bench core` shows costs.
//!
//! **Architecture invariant:** nothing below this module does I/O or reads a clock. Time comes
//! only from the records' own timestamps, so the same records always give the same results,
//! bit for bit, live or replayed.

pub mod angle;
pub mod butterworth;
pub mod camshaft;
pub mod can;
pub mod combustion;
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

mod cycle;
mod cylinder;
mod filter;
mod finalize;
mod simd;
mod slow;
mod speed;
mod volumes;
mod window;

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

use thiserror::Error;

use crate::can_codec::dbc::SignalMap;
use crate::record::{Record, ScalarSample};
use crate::result::{CycleResult, Flag, OperatingPoint, ProcessedTrace};
use angle::AngleDomain;
pub use can::{CanCounters, Notice};
use cycle::{Pending, MAX_PENDING};
use cylinder::Cylinder;
use filter::FilterState;
use kinematics::Geometry;
use slow::SlowMean;
use spec::{CoreSpec, TdcMethod};
use tdc::TdcEstimator;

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
    /// Cycles emitted when `cycle.scalar_wait_ms` ran out before a slow channel caught up.
    pub scalar_wait_timeouts: u64,
    pub filter_redesigns: u64,
    /// Volume tables built (per cylinder, and when the TDC offset moves past the Taylor step).
    pub volume_tables: u64,
    pub angle: angle::AngleCounters,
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
    /// How far (slots) the latest cylinder's window reaches beyond cylinder 1's.
    max_phase_slots: i64,
    /// Absolute slot of cylinder 1's window start of the next cycle.
    next_start: Option<i64>,
    /// Recorded angle (cylinder frame) of every window's first sample.
    theta0_deg: f64,
    next_cycle: u64,
    filter: Option<FilterState>,
    /// Slow samples per channel: time, value (engineering unit), outside its DBC range.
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
    reference_buf: Vec<f64>,
    /// The combustion stage's scratch and IMEPn window (fired engines).
    combustion: combustion::Stage,
}

impl Core {
    pub fn new(spec: &CoreSpec) -> Result<Core, CoreError> {
        let angle = AngleDomain::new(spec);
        let step = angle.step_deg();
        let n = angle.edges_per_rev() * 2;
        let cylinders = (1..=spec.engine.cylinders)
            .map(|k| Cylinder::new(spec, k, step))
            .collect::<Result<Vec<_>, _>>()?;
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
            reference_buf: Vec::new(),
            combustion: combustion::Stage::default(),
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
                if let Some(t) = angle::latest_edge_ns(&b.t_ns) {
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
}
