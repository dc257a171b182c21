//! The slow channels (torque, temperatures, intake and oil pressure): decoded CAN signals
//! and slow samples in, each channel's cycle mean and its coverage out.

use crate::record::{can_flag, CanFrame, ScalarSample};
use crate::result::{Flag, IntervalSource, SlowCoverage};

use super::coverage;
use super::cycle::Pending;
use super::spec::ChannelKind;
use super::Core;

/// How a slow channel's cycle mean is taken.
#[derive(Debug, Clone, Copy)]
pub(super) enum SlowMean {
    /// Sampled per edge: the angle mean, taken while the stream held the cycle, and the
    /// window's coverage.
    Edge(Option<f64>, EdgeCoverage),
    /// Slow samples: the time mean over the cycle, taken when the cycle is released.
    Scalar,
}

/// How the finite samples of a channel sampled per edge cover a cycle window.
#[derive(Debug, Clone, Copy)]
pub(super) struct EdgeCoverage {
    pub(super) samples: u32,
    /// The longest stretch without a finite sample, in edges (1 when every edge has one).
    pub(super) max_gap_edges: u32,
    /// The mean time between two edges in the window (ns).
    pub(super) edge_ns: f64,
}

/// A slow channel's time mean over a window and how its samples cover the window.
#[derive(Debug, Clone, Copy)]
pub(super) struct ScalarMean {
    pub(super) mean: Option<f64>,
    /// A sample in the window lay outside its range.
    pub(super) out_of_range: bool,
    /// The last value was held over the window's end.
    pub(super) held: bool,
    /// The channel has delivered a sample at some time.
    pub(super) seen: bool,
    pub(super) coverage: coverage::WindowCoverage,
    pub(super) nominal: Option<(i64, IntervalSource)>,
}

/// The finite samples of a window sampled per edge and its longest stretch without one,
/// counted sample by sample.
#[derive(Default)]
struct FiniteRuns {
    samples: u32,
    run: u32,
    longest: u32,
}

impl FiniteRuns {
    fn push(&mut self, v: f64) {
        if v.is_finite() {
            self.samples += 1;
            self.run = 0;
        } else {
            self.run += 1;
            self.longest = self.longest.max(self.run);
        }
    }

    fn coverage(&self, edge_ns: f64) -> EdgeCoverage {
        EdgeCoverage {
            samples: self.samples,
            max_gap_edges: self.longest + 1,
            edge_ns,
        }
    }
}

/// The coverage entry of a channel sampled per edge.
pub(super) fn edge_slow_coverage(channel: String, c: &EdgeCoverage, limit: f64) -> SlowCoverage {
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

/// How long a slow value (torque, temperature) is held when no new sample arrives (ns).
pub(super) const HOLD_NS: i64 = 2_000_000_000;

impl Core {
    /// The torque channel's and each temperature, intake and oil pressure channel's mean
    /// over cylinder 1's window starting at slot `s0`: the angle mean when sampled per edge
    /// (work = integral of T dtheta), taken now while the stream holds the window; for slow
    /// samples, the time mean within the cycle, taken when the cycle is released.
    pub(super) fn slow_means(&self, s0: i64, edge_ns: f64) -> Vec<(usize, SlowMean)> {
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
        means
    }

    /// Decodes a CAN frame through the config's DBC mapping into slow samples.
    pub(super) fn push_can(&mut self, frame: &CanFrame) {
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

    pub(super) fn push_scalar(&mut self, s: &ScalarSample, out_of_range: bool) {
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
    pub(super) fn scalar_mean(&mut self, ch: usize, t0: i64, t1: i64) -> ScalarMean {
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

    /// A slow channel's cycle mean and the standard uncertainty (channel unit) that the
    /// placement of its samples adds; flags a value outside its DBC range, and a gap or a held
    /// value (`slow_gap`); appends the channel's coverage to `slow`.
    pub(super) fn slow_mean(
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

    /// The angle mean of a channel sampled per edge over cylinder 1's window starting at slot
    /// `s0` (work = integral of T dtheta), and the window's coverage by the channel, in one
    /// pass: [`Core::edge_cov`] and the plain sum, whose order it keeps.
    pub(super) fn edge_mean_cov(
        &self,
        ch: usize,
        s0: i64,
        edge_ns: f64,
    ) -> (Option<f64>, EdgeCoverage) {
        let values = self.edge_window(ch, s0);
        if values.is_empty() {
            return (None, self.edge_cov(ch, s0, edge_ns));
        }
        // `Iterator::sum` starts from -0.0.
        let mut sum = -0.0;
        let mut runs = FiniteRuns::default();
        for &v in values {
            sum += v;
            runs.push(v);
        }
        let mean = sum / values.len() as f64;
        (mean.is_finite().then_some(mean), runs.coverage(edge_ns))
    }

    /// The coverage of cylinder 1's window starting at slot `s0` by a channel sampled per edge;
    /// a window the stream does not hold has no sample.
    pub(super) fn edge_cov(&self, ch: usize, s0: i64, edge_ns: f64) -> EdgeCoverage {
        let values = self.edge_window(ch, s0);
        let mut runs = FiniteRuns::default();
        for &v in values {
            runs.push(v);
        }
        let mut c = runs.coverage(edge_ns);
        if values.is_empty() {
            c.max_gap_edges = self.n as u32;
        }
        c
    }

    /// Cylinder 1's window starting at slot `s0` of a channel sampled per edge; empty where
    /// the stream does not hold it whole.
    fn edge_window(&self, ch: usize, s0: i64) -> &[f64] {
        let st = &self.angle.stream;
        st.pos(s0)
            .and_then(|p0| st.values[ch].get(p0..p0 + self.n))
            .unwrap_or(&[])
    }
}
