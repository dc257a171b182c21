//! One cylinder's cycle: its TDC offset, the volumes at the true angles, pegging, the
//! extremes and the indicated values, and its processed trace.

//!
//! The stages run in this order on the filtered window, each a function of its own with only
//! the state it needs: [`tdc_offset`], [`volumes_at`], [`peg`], [`peg_in_place`], then the
//! indicated values ([`thermo::indicated`]), on a fired engine the combustion
//! ([`combustion::analyze`]), and the trace. A further stage on the pegged pressure and the
//! volumes is one more call here and one more part of the result; the others do not change.

use crate::result::{CylinderResult, Flag, ProcessedTrace};

use super::combustion::{self, Burn, BurnHistory, CombustionSpec, HeatRelease};
use super::kinematics::Geometry;
use super::pegging;
use super::simd::avx2_dispatch;
use super::spec::{ChannelKind, CoreSpec, Pegging, TdcMethod, TdcSpec};
use super::tdc::{self, TdcEstimator};
use super::tdc_probe::ProbeTdc;
use super::thermo::{self, ExponentWindows};
use super::trace::{CycleTrace, Volumes};
use super::volumes::{BaseVolumes, TAYLOR_LIMIT_DEG};
use super::{Core, CoreError};

/// One cylinder of the engine: where its pressure and pegging reference come from, where its
/// firing TDC lies, and the state its stages keep from cycle to cycle.
pub(super) struct Cylinder {
    pub(super) number: u32,
    pub(super) channel: Option<usize>,
    /// Firing TDC in cylinder 1's angle, in slots.
    pub(super) phase_slots: i64,
    pub(super) reference: Option<usize>,
    pub(super) tdc: Option<TdcEstimator>,
    pub(super) base: Option<BaseVolumes>,
    /// The heat released by the last cycles, for the partial-burn test of a fired engine.
    pub(super) burns: BurnHistory,
    /// The expansion stroke (to 180 deg after firing TDC) ends past the cycle's window in
    /// cylinder 1's angle, which is the flange torque's window: part of this cylinder's work
    /// is in the next cycle's torque.
    pub(super) expands_into_next: bool,
}

impl Cylinder {
    /// Cylinder `k` (from 1) of the engine: its pressure channel, its firing TDC on the slot
    /// grid of `step` deg, its pegging reference and its TDC estimator.
    pub(super) fn new(spec: &CoreSpec, k: u32, step: f64) -> Result<Cylinder, CoreError> {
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
        Ok(Cylinder {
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
            burns: BurnHistory::default(),
            expands_into_next: phase + 180.0 - spec.cycle.start_deg > 720.0 + 1e-9,
        })
    }
}

/// The result of a cylinder that could not be evaluated.
pub(super) fn empty_cylinder(c: &Cylinder, spec: &CoreSpec, flags: Vec<Flag>) -> CylinderResult {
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
        soc_deg: None,
        mfb5_deg: None,
        mfb10_deg: None,
        mfb50_deg: None,
        mfb90_deg: None,
        burn_10_90_deg: None,
        heat_release_j: None,
        dpdtheta_max_bar_per_deg: None,
        dpdtheta_max_deg: None,
        valid: false,
        flags,
    }
}

impl Core {
    /// Evaluates one gathered and filtered cylinder; returns its result and its TDC standard
    /// uncertainty (deg).
    pub(super) fn evaluate(
        &mut self,
        k: usize,
        s0: i64,
        t_end_ns: i64,
        mut flags: Vec<Flag>,
        windows: &ExponentWindows,
    ) -> (CylinderResult, f64) {
        let n = self.n;
        let step = self.angle.step_deg();
        let start = s0 + self.cylinders[k].phase_slots;
        let trace = CycleTrace {
            theta0_deg: self.theta0_deg,
            step_deg: step,
            pressure_bar: &self.filtered[k],
        };
        let (offset, offset_std, u_deg) = tdc_offset(
            &mut self.cylinders[k],
            k,
            self.probe.as_ref(),
            &self.spec.tdc,
            &trace,
            &self.geometry,
            &mut flags,
        );
        let (number, reference_channel) = (self.cylinders[k].number, self.cylinders[k].reference);
        let layout = WindowLayout {
            theta0_deg: self.theta0_deg,
            step_deg: step,
            len: n + 1,
        };
        let vol = volumes_at(
            &mut self.cylinders[k].base,
            &self.geometry,
            layout,
            offset,
            &mut self.counters.volume_tables,
        );
        let reference = reference_channel.map(|rc| {
            let st = &self.angle.stream;
            self.reference_buf.clear();
            match st.values[rc].get(st.range(start, start + n as i64 + 1)) {
                Some(x) if x.len() == n + 1 => self.reference_buf.extend_from_slice(x),
                // Where the stream starts late or ends early the reference is missing:
                // pegging fails for this cycle.
                _ => self.reference_buf.resize(n + 1, f64::NAN),
            }
            self.reference_buf.as_slice()
        });
        let peg = peg(&self.spec.pegging, &trace, &vol, reference);
        if peg.is_none() {
            flags.push(Flag::PeggingFailed);
        }
        let (lo, hi) = peg_in_place(&mut self.filtered[k], peg.map_or(0.0, |pg| pg.offset_bar));
        let lim = &self.spec.limits;
        if (lo < lim.pressure_min_bar || hi > lim.pressure_max_bar)
            && !flags.contains(&Flag::OutOfRange)
        {
            flags.push(Flag::OutOfRange);
        }
        let ind = thermo::indicated(&self.filtered[k], &vol, &self.geometry, windows);
        let burn = self.spec.combustion.as_ref().and_then(|spec| {
            let heat = &mut self.combustion.heat;
            combustion::analyze(&self.filtered[k], &vol, ind.n_comp, spec, heat)
        });
        let every = self.spec.traces.every_cycles as u64;
        if every > 0 && self.next_cycle % every == 0 {
            let heat = burn.is_some().then_some(&self.combustion.heat);
            let id = (self.next_cycle, number, t_end_ns);
            let t = processed_trace(
                &self.filtered[k],
                &vol,
                heat,
                self.spec.traces.decimation,
                id,
            );
            self.cycle_traces.push(t);
        }
        if let (Some(b), Some(spec)) = (&burn, &self.spec.combustion) {
            burn_flags(b, spec, &mut self.cylinders[k].burns, &mut flags);
        }
        let finite = |x: f64| x.is_finite().then_some(x);
        let mfb = |i: usize| burn.and_then(|b| b.mfb_deg[i]);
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
                soc_deg: burn.and_then(|b| b.soc_deg),
                mfb5_deg: mfb(0),
                mfb10_deg: mfb(1),
                mfb50_deg: mfb(2),
                mfb90_deg: mfb(3),
                burn_10_90_deg: burn.and_then(|b| b.burn_10_90_deg()),
                heat_release_j: burn.and_then(|b| finite(b.heat_release_j)),
                dpdtheta_max_bar_per_deg: burn.and_then(|b| finite(b.dpdtheta_max_bar_per_deg)),
                dpdtheta_max_deg: burn.map(|b| b.dpdtheta_max_deg),
                valid: flags.is_empty(),
                flags,
            },
            u_deg,
        )
    }
}

/// Flags a misfire, or a burn that released less than the cylinder's recent ones (`history`)
/// allow.
fn burn_flags(
    burn: &Burn,
    spec: &CombustionSpec,
    history: &mut BurnHistory,
    flags: &mut Vec<Flag>,
) {
    if burn.misfire {
        flags.push(Flag::Misfire);
    } else if history.partial_burn(burn, spec) {
        flags.push(Flag::PartialBurn);
    }
}

/// The TDC offset of cylinder `k` this cycle, its spread over the estimator's window and its
/// standard uncertainty (deg): the rolling estimate of the automatic method (the probe's, or
/// the cylinder's own, fed with this cycle first), or the prior of the static method; an
/// automatic method with too few cycles yet uses the prior, flagged `tdc_uncalibrated`.
fn tdc_offset(
    cylinder: &mut Cylinder,
    k: usize,
    probe: Option<&ProbeTdc>,
    spec: &TdcSpec,
    trace: &CycleTrace,
    geometry: &Geometry,
    flags: &mut Vec<Flag>,
) -> (f64, f64, f64) {
    let prior = spec.offset_deg[k];
    let estimate = match &mut cylinder.tdc {
        None => probe.map(|p| p.offset(k, spec)),
        Some(est) => {
            est.push(match spec.method {
                TdcMethod::LossAngle => tdc::loss_angle_cycle(trace, spec.loss_angle_deg),
                _ => tdc::model_fit(trace, geometry, prior),
            });
            Some(est.estimate())
        }
    };
    match estimate {
        Some(Some(e)) if e.cycles >= (spec.window_cycles as usize).min(10) => {
            let u = (spec.uncertainty_deg.powi(2) + e.std_deg.powi(2) / e.cycles as f64).sqrt();
            (e.offset_deg, e.std_deg, u)
        }
        Some(_) => {
            flags.push(Flag::TdcUncalibrated);
            (prior, 0.0, spec.uncertainty_deg)
        }
        None => (prior, 0.0, spec.uncertainty_deg),
    }
}

/// Where a cylinder's window lies on the recorded angle grid.
#[derive(Debug, Clone, Copy)]
struct WindowLayout {
    theta0_deg: f64,
    step_deg: f64,
    len: usize,
}

/// The volumes of the window at the true angles of `offset`: the cylinder's base table, read
/// through a Taylor step when the offset is near its own, and a new base (counted) when it is
/// not.
fn volumes_at<'a>(
    base: &'a mut Option<BaseVolumes>,
    geometry: &Geometry,
    layout: WindowLayout,
    offset: f64,
    built: &mut u64,
) -> Volumes<'a> {
    let rebuild = match base {
        Some(b) => (offset - b.offset_deg).abs() > TAYLOR_LIMIT_DEG,
        None => true,
    };
    if rebuild {
        *built += 1;
        *base = Some(BaseVolumes::new(
            geometry,
            layout.theta0_deg,
            layout.step_deg,
            layout.len,
            offset,
        ));
    }
    base.as_ref().expect("built above").at(offset)
}

/// The pegging offset of the window by the configured method; None when it fails or is not
/// finite.
fn peg(
    method: &Pegging,
    trace: &CycleTrace,
    vol: &Volumes,
    reference: Option<&[f64]>,
) -> Option<pegging::Peg> {
    match method {
        Pegging::None => Some(pegging::Peg {
            offset_bar: 0.0,
            u_bar: None,
        }),
        method => match pegging::peg(method, trace, vol, reference) {
            Ok(pg) if pg.offset_bar.is_finite() => Some(pg),
            _ => None,
        },
    }
}

avx2_dispatch! {
    /// Adds the pegging offset `c` to every sample and returns the extremes, in one pass and in
    /// four lanes so that the comparisons do not wait for each other (a NaN is skipped in every
    /// lane alike).
    fn peg_in_place = peg_in_place_lanes(p: &mut [f64], c: f64) -> (f64, f64)
}

#[inline(always)]
fn peg_in_place_lanes(p: &mut [f64], c: f64) -> (f64, f64) {
    let (mut lo, mut hi) = ([f64::INFINITY; 4], [f64::NEG_INFINITY; 4]);
    let mut lanes = p.chunks_exact_mut(4);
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
    (lo, hi)
}

/// The processed trace of a cylinder's window, every `d`-th sample.
/// `heat`, a fired engine's heat release, goes beside the pressure, on the trace's grid: the
/// window's samples at multiples of the decimation. `id` is the cycle, the cylinder and the
/// cycle's end.
fn processed_trace(
    p: &[f64],
    vol: &Volumes,
    heat: Option<&HeatRelease>,
    decimation: u32,
    (cycle, cylinder, t_end_ns): (u64, u32, i64),
) -> ProcessedTrace {
    let d = decimation.max(1) as usize;
    let (heat_release_start_deg, heat_release_j_per_deg) = match heat {
        Some(h) => {
            let skip = h.first.next_multiple_of(d) - h.first;
            let rate = h.rate_j_per_deg.get(skip..).unwrap_or(&[]);
            (
                Some(vol.angle_deg(h.first + skip)),
                decimated(rate, d, |x| x as f32),
            )
        }
        None => (None, Vec::new()),
    };
    ProcessedTrace {
        cycle,
        cylinder,
        t_end_ns,
        angle_start_deg: vol.theta0_true_deg,
        angle_step_deg: vol.step_deg * d as f64,
        pressure_bar: decimated(p, d, |x| x as f32),
        volume_cm3: match vol.parts() {
            (t, None) => decimated(&t.v_m3, d, |v| (v * 1e6) as f32),
            _ => (0..vol.len())
                .step_by(d)
                .map(|j| (vol.v(j) * 1e6) as f32)
                .collect(),
        },
        cam_torque_nm: Vec::new(),
        heat_release_start_deg,
        heat_release_j_per_deg,
    }
}

/// Every `d`-th value of `x`, mapped. Without decimation a plain map, which vectorizes where
/// `step_by` does not.
pub(super) fn decimated(x: &[f64], d: usize, f: impl Fn(f64) -> f32) -> Vec<f32> {
    if d == 1 {
        x.iter().map(|&v| f(v)).collect()
    } else {
        x.iter().step_by(d).map(|&v| f(v)).collect()
    }
}
