//! The pressure filter stage: the Butterworth design for the engine's speed and the
//! zero-phase pass over each cylinder's window, four cylinders at a time.

use super::butterworth::{self, Sos};
use super::spec::Cutoff;
use super::window::Gather;
use super::Core;

/// The filter designed for the current speed and its look-ahead (samples).
pub(super) struct FilterState {
    pub(super) sos: Sos,
    pub(super) margin: usize,
    pub(super) design_rpm: f64,
}

impl Core {
    /// (Re)designs the pressure filter for the cycle's speed.
    pub(super) fn update_filter(&mut self, speed_rpm: f64) {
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

    /// Filters the gathered windows of the ready cylinders into `self.filtered`, four
    /// cylinders at a time so that their recursions overlap in the processor.
    pub(super) fn filter_ready(&mut self, gathers: &[Gather]) {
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
                    let ins: [&[f64]; 4] = idx.map(input);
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
}
