//! How well a slow channel's samples cover a cycle window: the number of samples, the largest
//! gap in nominal intervals, and the part of the time mean's uncertainty that comes from where
//! the samples lie (the cut at the window's edges and gaps inside it).
//!
//! A slow sample stands for the interval since the channel's previous sample (a measuring
//! amplifier sends the mean over its interval). The window's time mean weighs each sample by
//! the part of its interval inside the window; this module does not change that mean, it says
//! how far to trust it.

use std::collections::VecDeque;

use crate::result::IntervalSource;

/// Intervals kept for the learned nominal interval.
const LEARN_INTERVALS: usize = 64;
/// Intervals needed before a learned nominal interval is trusted.
const LEARN_MIN: usize = 2;

/// The recent sample intervals of one channel, for a nominal interval learned from the stream.
#[derive(Debug, Clone, Default)]
pub struct IntervalLearner {
    recent: VecDeque<i64>,
}

impl IntervalLearner {
    /// Adds the interval between two consecutive samples (ns); zero and negative intervals (two
    /// frames with one timestamp, a timestamp that went back) say nothing about the rate.
    pub fn push(&mut self, dt_ns: i64) {
        if dt_ns <= 0 {
            return;
        }
        if self.recent.len() == LEARN_INTERVALS {
            self.recent.pop_front();
        }
        self.recent.push_back(dt_ns);
    }

    /// The median of the recent intervals (ns): robust against a few late or bunched samples,
    /// which are what the gaps are measured against. `None` with too few intervals.
    pub fn median_ns(&self) -> Option<i64> {
        if self.recent.len() < LEARN_MIN {
            return None;
        }
        let mut v: Vec<i64> = self.recent.iter().copied().collect();
        v.sort_unstable();
        let m = v.len() / 2;
        Some(if v.len() % 2 == 1 {
            v[m]
        } else {
            (v[m - 1] + v[m]) / 2
        })
    }
}

/// The nominal interval of a channel, in order of precedence: the config's, the DBC's, the
/// learned one.
pub fn nominal_interval(
    config_ns: Option<i64>,
    dbc_ns: Option<i64>,
    learned: &IntervalLearner,
) -> Option<(i64, IntervalSource)> {
    config_ns
        .filter(|&i| i > 0)
        .map(|i| (i, IntervalSource::Config))
        .or_else(|| dbc_ns.filter(|&i| i > 0).map(|i| (i, IntervalSource::Dbc)))
        .or_else(|| learned.median_ns().map(|i| (i, IntervalSource::Learned)))
}

/// One sample that touches a window: its time, its value (engineering unit) and the time of
/// the channel's sample before it, if any. Out-of-range samples take part with no value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Touch {
    pub t_ns: i64,
    pub prev_ns: Option<i64>,
    pub value: Option<f64>,
}

/// The coverage of one window by one channel's samples.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WindowCoverage {
    /// Samples with a time in `[t0, t1)`.
    pub samples: u32,
    /// The largest time between consecutive points of: the window's start, the samples' times
    /// in the window, the window's end (ns).
    pub max_gap_ns: i64,
    /// Standard uncertainty of the window's time mean from the edge cut and the gaps, in the
    /// channel's unit.
    pub u_placement: f64,
}

/// Assesses a window `[t0, t1)` from the samples that touch it, in time order: those whose
/// interval overlaps it, and the first one after it whose interval reaches into it (when it
/// has arrived). `value_before` is the value of the sample just before the first touch, for
/// the slope at the window's start; `nominal_ns` the channel's nominal interval.
///
/// Edge cut: a sample whose interval `h` straddles an edge counts with the fraction `f` of its
/// interval inside. Were the signal linear over that interval with a change `d` from one
/// sample to the next, the inside part's true mean would differ from the sample's by
/// `d (1 - f) / 2`, so the window mean by `d h f (1 - f) / (2 T)`: too low at the start of a
/// rising signal, too high at its end. The two edges' errors are summed with their signs (a
/// cycle-periodic pulsation cut at the same phase at both ends cancels), with `d` the change
/// from the sample before the straddling one to it at both edges (only samples already
/// received, so the value does not depend on when the next one arrives). Curvature within the interval can
/// add as much again, so the standard uncertainty taken is twice the magnitude of the sum.
///
/// Gaps: a sample whose interval is longer than nominal stands for time it did not measure;
/// over the unmeasured part the signal may have moved by as much as it moves from the sample
/// before the gap to the one after, so that part, as a fraction of the window, times that
/// difference is taken as the standard uncertainty of each gap; the gaps are independent.
pub fn assess(
    touches: &[Touch],
    value_before: Option<f64>,
    t0: i64,
    t1: i64,
    nominal_ns: Option<i64>,
) -> WindowCoverage {
    let span = (t1 - t0).max(1) as f64;
    let mut samples = 0u32;
    let mut last_point = t0;
    let mut max_gap = 0i64;
    let mut u2 = 0.0;
    let mut edge_error = 0.0;
    for (k, s) in touches.iter().enumerate() {
        if s.t_ns >= t0 && s.t_ns < t1 {
            samples += 1;
            max_gap = max_gap.max(s.t_ns - last_point);
            last_point = s.t_ns;
        }
        let Some(p) = s.prev_ns.filter(|&p| p < s.t_ns) else {
            continue;
        };
        let h = (s.t_ns - p) as f64;
        let inside = (s.t_ns.min(t1) - p.max(t0)).max(0) as f64;
        if inside <= 0.0 {
            continue;
        }
        let before = if k == 0 {
            value_before
        } else {
            touches[k - 1].value
        };
        let Some(v) = s.value else { continue };
        let f = inside / h;
        if f < 1.0 {
            // The change from the sample before, at both edges: a pulsation that repeats
            // every cycle then gives the same change at both ends.
            if let Some(b) = before {
                let sign = if p < t0 { -1.0 } else { 1.0 };
                edge_error += sign * (v - b) * h * f * (1.0 - f) / (2.0 * span);
            }
        }
        if let (Some(nom), Some(b)) = (nominal_ns, before) {
            let nom = nom as f64;
            if h > nom {
                let unmeasured = inside * (1.0 - nom / h);
                let e = (v - b).abs() * unmeasured / span;
                u2 += e * e;
            }
        }
    }
    max_gap = max_gap.max(t1 - last_point);
    WindowCoverage {
        samples,
        max_gap_ns: max_gap,
        u_placement: (u2 + (2.0 * edge_error).powi(2)).sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touches(times: &[i64], value: impl Fn(i64) -> f64) -> Vec<Touch> {
        times
            .iter()
            .enumerate()
            .skip(1)
            .map(|(k, &t)| Touch {
                t_ns: t,
                prev_ns: Some(times[k - 1]),
                value: Some(value(t)),
            })
            .collect()
    }

    #[test]
    fn regular_stream_has_gaps_below_one_interval() {
        let times: Vec<i64> = (0..=12).map(|k| k * 10).collect();
        let c = assess(&touches(&times, |_| 1.0), Some(1.0), 5, 115, Some(10));
        assert_eq!(c.samples, 11);
        assert_eq!(c.max_gap_ns, 10);
        // A constant signal has no edge-cut error.
        assert_eq!(c.u_placement, 0.0);
    }

    #[test]
    fn edges_and_gaps_count() {
        let times = [0, 10, 20, 70, 80, 90, 100, 110];
        let c = assess(&touches(&times, |_| 1.0), Some(1.0), 5, 100, Some(10));
        assert_eq!(c.samples, 5);
        assert_eq!(c.max_gap_ns, 50);
        // Nothing after 40 inside a window [5, 45): the end edge counts.
        let c = assess(&touches(&times[..4], |_| 1.0), Some(1.0), 5, 45, Some(10));
        assert_eq!(c.max_gap_ns, 25);
    }

    #[test]
    fn edge_cut_of_a_ramp_is_covered_by_its_uncertainty() {
        // A ramp sampled as interval means: the window mean with fractional edge weights
        // against the ramp's exact mean over the window.
        let h = 10i64;
        let times: Vec<i64> = (0..=20).map(|k| k * h).collect();
        let ramp_mean = |a: f64, b: f64| 0.5 * (a + b) * 3.0;
        let tv = touches(&times, |t| ramp_mean((t - h) as f64, t as f64));
        // The window starts on a sample and ends 70 % into an interval.
        let (t0, t1) = (10, 157);
        let (mut sum, mut w) = (0.0, 0.0);
        for s in &tv {
            let p = s.prev_ns.unwrap();
            let inside = (s.t_ns.min(t1) - p.max(t0)).max(0) as f64 / (s.t_ns - p) as f64;
            sum += inside * s.value.unwrap();
            w += inside;
        }
        let exact = ramp_mean(t0 as f64, t1 as f64);
        let err = (sum / w - exact).abs();
        let c = assess(&tv, None, t0, t1, Some(h));
        assert!(err > 0.0);
        assert!(
            err <= c.u_placement,
            "error {err} above u {}",
            c.u_placement
        );
        assert!(
            c.u_placement <= 3.0 * err,
            "u {} far above {err}",
            c.u_placement
        );
    }

    #[test]
    fn a_pulsation_cut_at_the_same_phase_at_both_edges_cancels() {
        // A sine of period 60 sampled as 1 ms interval means, window [0.3, 60.3) ms: the
        // start and end cuts meet the same phase, so the window mean is exact to the
        // curvature, and the stated uncertainty stays far below a single edge's.
        let h = 1_000_000i64;
        let w = 2.0 * std::f64::consts::PI / 60e6;
        let mean = |a: i64, b: i64| {
            let (a, b) = (a as f64, b as f64);
            100.0 * ((w * a).cos() - (w * b).cos()) / (w * (b - a))
        };
        let times: Vec<i64> = (0..=62).map(|k| k * h).collect();
        let tv = touches(&times, |t| mean(t - h, t));
        let (t0, t1) = (300_000, 60_300_000);
        let c = assess(&tv, Some(mean(-h, 0)), t0, t1, Some(h));
        let single = 100.0 * w * h as f64 * 0.21 / 2.0 / 60.0;
        assert!(
            c.u_placement < 0.05 * single,
            "{} vs {single}",
            c.u_placement
        );
    }

    #[test]
    fn learned_interval_is_the_median() {
        let mut l = IntervalLearner::default();
        for dt in [10, 0, -5] {
            l.push(dt);
        }
        assert_eq!(l.median_ns(), None);
        for dt in [10, 50, 10, 9, 11] {
            l.push(dt);
        }
        assert_eq!(l.median_ns(), Some(10));
        assert_eq!(
            nominal_interval(None, Some(20), &l),
            Some((20, IntervalSource::Dbc))
        );
        assert_eq!(
            nominal_interval(Some(5), Some(20), &l),
            Some((5, IntervalSource::Config))
        );
        assert_eq!(
            nominal_interval(None, None, &l),
            Some((10, IntervalSource::Learned))
        );
    }
}
