//! One cylinder's cycle: its TDC offset, the volumes at the true angles, pegging, the
//! extremes and the indicated values, and its processed trace.

use crate::result::CylinderResult;
use crate::result::Flag;
use crate::result::ProcessedTrace;

use super::pegging;
use super::spec::CoreSpec;
use super::spec::Pegging;
use super::spec::TdcMethod;
use super::tdc;
use super::tdc::TdcEstimator;
use super::thermo;
use super::thermo::ExponentWindows;
use super::trace::CycleTrace;
use super::trace::VolumeTable;
use super::volumes::{BaseVolumes, TAYLOR_LIMIT_DEG};
use super::Core;

pub(super) struct Cylinder {
    pub(super) number: u32,
    pub(super) channel: Option<usize>,
    /// Firing TDC in cylinder 1's angle, in slots.
    pub(super) phase_slots: i64,
    pub(super) reference: Option<usize>,
    pub(super) tdc: Option<TdcEstimator>,
    pub(super) base: Option<BaseVolumes>,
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
