//! Completing a cycle once its slow channels are in: torque, friction, validity, the
//! cycle's uncertainty and the rolling statistics.

use std::collections::BTreeMap;

use crate::result::{CycleResult, Flag, ProcessedTrace, SlowCoverage};

use super::cycle::Pending;
use super::friction;
use super::slow::edge_slow_coverage;
use super::spec::ChannelKind;
use super::Core;

impl Core {
    /// Completes a cycle with its slow channels: torque, friction, temperatures, validity
    /// and the rolling statistics.
    pub(super) fn finalize(&mut self, p: Pending) -> CycleResult {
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
        let stability = self
            .spec
            .combustion
            .as_ref()
            .and_then(|c| self.combustion.stability.push(imep_net, c.window_cycles));
        let vd_total = self.spec.engine.displacement_total_m3();
        let fr = match (imep_net, torque) {
            (Some(i), Some(t)) if speed_rpm.is_finite() => {
                Some(friction::friction(i, t, vd_total, speed_rpm))
            }
            _ => None,
        };
        if fr.is_some_and(|f| f.fmep_bar < 0.0) && !burn_flagged(&cyl_results) {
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
            self.count_invalid(&flags, &slow);
        }
        self.counters.cycles += 1;
        self.keep_traces(p.traces);
        let finite = |x: f64| x.is_finite().then_some(x);
        let fmep_u_bar = fr.map(|_| self.fmep_u_bar(torque_u_nm, p.tdc_u_bar));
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
            imep_net_cov_pct: stability.map(|s| s.0),
            imep_net_lnv_pct: stability.map(|s| s.1),
            cylinders: cyl_results,
            temperatures_c,
            slow,
            stats: self.rolling.stats(),
        }
    }

    /// This cycle's own FMEP standard uncertainty (bar): where the torque samples lie in the
    /// window, the flange class and the TDC, independent of each other. The rolling mean's U
    /// keeps the statistics of the window instead of the placement term.
    fn fmep_u_bar(&self, torque_u_nm: f64, tdc_u_bar: f64) -> f64 {
        let nm_per_bar = friction::fmep_to_torque_nm(1.0, self.spec.engine.displacement_total_m3());
        let torque_u_bar = torque_u_nm / nm_per_bar;
        let flange_u_bar = self.flange_u_nm / nm_per_bar;
        (torque_u_bar.powi(2) + flange_u_bar.powi(2) + tdc_u_bar.powi(2)).sqrt()
    }

    /// Counts an invalid cycle under each of its flags, and under each slow channel that had
    /// a gap.
    fn count_invalid(&mut self, flags: &[Flag], slow: &[SlowCoverage]) {
        self.counters.invalid_cycles += 1;
        for f in flags {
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

    /// Keeps a cycle's processed traces for the driver to take.
    fn keep_traces(&mut self, traces: Vec<ProcessedTrace>) {
        for t in traces {
            // A driver that never takes the traces (analyze, tests) keeps only the latest.
            if self.traces.len() >= 256 {
                self.traces.remove(0);
            }
            self.traces.push(t);
        }
    }
}

/// Whether a cylinder misfired or burnt only partly. Friction is positive, so a negative FMEP
/// is otherwise a measurement error (TDC, torque zero or sign) that "valid" would promise;
/// such a cycle's FMEP is below zero for a known reason, flagged already.
fn burn_flagged(cylinders: &[crate::result::CylinderResult]) -> bool {
    cylinders.iter().any(|c| {
        c.flags
            .iter()
            .any(|f| matches!(f, Flag::Misfire | Flag::PartialBurn))
    })
}
