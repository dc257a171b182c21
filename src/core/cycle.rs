//! The angle-domain part of an engine cycle: speed, encoder faults, every cylinder's
//! window through the stages, and the means of the channels sampled per edge.

use crate::result::{CylinderResult, Flag, ProcessedTrace};

use super::angle::{SLOT_ENCODER_FAULT, SLOT_SEQUENCE_GAP};
use super::camshaft;
use super::cylinder::empty_cylinder;
use super::slow::{EdgeCoverage, SlowMean};
use super::spec::ChannelKind;
use super::speed;
use super::tdc_probe;
use super::thermo::ExponentWindows;
use super::window::Gather;
use super::Core;

/// A cycle whose angle-domain part is evaluated and whose slow channels (torque,
/// temperatures) may still be arriving.
pub(super) struct Pending {
    pub(super) cycle: u64,
    pub(super) t_start: i64,
    pub(super) t_last: i64,
    /// The end of the slow channels' window `[t_start, t_end)`.
    pub(super) t_end: i64,
    pub(super) speed: (f64, f64, f64),
    pub(super) flags: Vec<Flag>,
    pub(super) cylinders: Vec<CylinderResult>,
    pub(super) n_ind: usize,
    pub(super) imep_net: Option<f64>,
    pub(super) imep_gross: Option<f64>,
    pub(super) pmax: Option<f64>,
    pub(super) sensitivity: Option<f64>,
    pub(super) tdc_u_bar: f64,
    /// The torque channel's and each temperature channel's mean, by channel.
    pub(super) means: Vec<(usize, SlowMean)>,
    /// The camshaft drive torque over cylinder 1's window, and the coverage of its channel.
    pub(super) cam: Option<camshaft::CamTorque>,
    pub(super) cam_coverage: Option<(usize, EdgeCoverage)>,
    pub(super) traces: Vec<ProcessedTrace>,
}

/// A cycle is released regardless of its slow channels when this many wait (a stream whose
/// encoder time stands still while a slow channel has stopped).
pub(super) const MAX_PENDING: usize = 64;

impl Core {
    /// Evaluates the angle-domain part of the engine cycle whose cylinder-1 window starts at
    /// absolute slot `s0`; [`Core::finalize`] adds the slow channels.
    pub(super) fn cycle(&mut self, s0: i64) -> Pending {
        let n = self.n;
        let step = self.angle.step_deg();
        let mut flags = Vec::new();

        // Speed from cylinder 1's window.
        let st = &self.angle.stream;
        let t_at = |s: i64| st.pos(s).map(|p| st.t_ns[p]);
        let t_start = t_at(s0).unwrap_or(0);
        let t_last = t_at(s0 + n as i64 - 1).unwrap_or(t_start);
        let t_close = t_at(s0 + n as i64);
        let (speed_rpm, speed_min, speed_max) = speed::of_window(
            &st.t_ns[st.range(s0, s0 + n as i64 + 1)],
            (t_start, t_last, t_close),
            n,
            step,
        );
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
        if self.after_misfire(&cyl_results) {
            flags.push(Flag::AfterMisfire);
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

        let t_end = t_close.unwrap_or(t_last);
        let edge_ns = (t_end - t_start) as f64 / n as f64;
        let means = self.slow_means(s0, edge_ns);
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

    /// Whether the last cycle left a misfire's missing work in this cycle's torque; notes
    /// whether this one, of `cylinders`, leaves one in the next. The torque of the cycle that
    /// holds a cylinder's expansion stroke lacks its work, and where that is the next cycle,
    /// the next cycle is invalid for friction too.
    fn after_misfire(&mut self, cylinders: &[CylinderResult]) -> bool {
        let burn_fault = |c: &CylinderResult| {
            c.flags
                .iter()
                .any(|f| matches!(f, Flag::Misfire | Flag::PartialBurn))
        };
        let carries = (cylinders.iter().zip(&self.cylinders))
            .any(|(r, c)| c.expands_into_next && burn_fault(r));
        std::mem::replace(&mut self.combustion.carries_to_next, carries)
    }

    /// The camshaft torque channel's means over cylinder 1's window starting at slot `s0`, at
    /// the true angles of cylinder 1's TDC offset this cycle; the same samples go into the
    /// cylinder-1 trace of this cycle, if one is being logged.
    pub(super) fn cam_torque(
        &mut self,
        s0: i64,
        cylinders: &[CylinderResult],
    ) -> Option<camshaft::CamTorque> {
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
            t.cam_torque_nm = super::cylinder::decimated(closed, d, |v| v as f32);
        }
        camshaft::cycle_means(
            values,
            theta0,
            step,
            &self.spec.camshaft,
            self.spec.engine.displacement_total_m3(),
        )
    }

    /// Adds the cycle at slot `s0` of every TDC probe to its estimator: the raw samples of the
    /// probe cylinder's window, unfiltered (the estimator fits its own lines).
    pub(super) fn probe_cycle(&mut self, s0: i64) {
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
}
