//! The angle domain: encoder edges and sample blocks in, a gap-free stream of crank-angle
//! slots out.
//!
//! A *slot* is one nominal encoder position: `edges_per_rev` slots per revolution, `step_deg`
//! apart. Edges and angle-clocked samples are held per revolution until the next index pulse
//! closes it; a revolution with exactly `edges_per_rev` edges maps edge for edge onto slots.
//! One with missing or extra edges is mapped onto the nominal slots by linear interpolation
//! and every slot of it carries [`SLOT_ENCODER_FAULT`]; the next index resynchronises, so a
//! fault never shifts the angles of later revolutions. Time-based channels are resampled at
//! the slots' edge times. The 720 deg phase comes from the cam mark or, without a cam, from
//! the pressure trace (compression TDC has the higher peak).

use std::collections::VecDeque;

use super::spec::{ChannelKind, CoreSpec, Phase};
use crate::record::{mark, EncoderBlock, SampleBlock, SampleClock};

/// A slot lies in a revolution with missing or extra encoder edges.
pub const SLOT_ENCODER_FAULT: u8 = 1;
/// A channel delivered no sample for this slot.
pub const SLOT_DROPOUT: u8 = 2;
/// A sample block or encoder block before this slot arrived after a sequence gap.
pub const SLOT_SEQUENCE_GAP: u8 = 4;

/// Counters of the angle domain.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct AngleCounters {
    /// Edges dropped before the first index pulse or while the phase was unknown.
    pub unsynced_edges: u64,
    /// Revolutions whose edge count differed from `edges_per_rev`.
    pub faulty_revolutions: u64,
    /// Blocks that overlap or skip edge numbers or arrive with a sequence gap.
    pub sequence_gaps: u64,
    /// Malformed blocks (length mismatch, unknown channel, bad clock) that were dropped.
    pub malformed_blocks: u64,
    /// Samples that arrived for edges already committed.
    pub late_samples: u64,
    /// Revolutions committed with a channel missing (sensor dropout).
    pub dropouts: u64,
    /// Empty revolutions inserted after a gap to keep the 720 deg phase.
    pub padded_revolutions: u64,
    /// Times the index pulse stayed away for more than eight revolutions of edges.
    pub missing_index: u64,
    /// Times the edge numbers went back while the edge times went on: a new publisher (a
    /// restarted DAQ front end) counting from its own start. Each is also a sequence gap.
    pub edge_restarts: u64,
}

/// Samples of one time-based channel.
#[derive(Debug, Clone, Default)]
struct TimeSeries {
    /// (t_ns, value) in time order.
    samples: VecDeque<(i64, f64)>,
}

impl TimeSeries {
    fn latest_ns(&self) -> Option<i64> {
        self.samples.back().map(|s| s.0)
    }

    /// Linear interpolation at `t`; `None` outside the samples.
    fn at(&self, t: i64, cursor: &mut usize) -> Option<f64> {
        let s = &self.samples;
        if s.is_empty() || t < s[0].0 || t > s[s.len() - 1].0 {
            return None;
        }
        let mut i = (*cursor).min(s.len() - 1);
        while i > 0 && s[i].0 > t {
            i -= 1;
        }
        while i + 1 < s.len() && s[i + 1].0 <= t {
            i += 1;
        }
        *cursor = i;
        if i + 1 >= s.len() {
            return Some(s[i].1);
        }
        let (t0, v0) = s[i];
        let (t1, v1) = s[i + 1];
        Some(v0 + (v1 - v0) * (t - t0) as f64 / (t1 - t0) as f64)
    }

    fn drop_before(&mut self, t: i64) {
        while self.samples.len() > 2 && self.samples[1].0 < t {
            self.samples.pop_front();
        }
    }
}

/// The committed, gap-free stream of slots.
#[derive(Debug, Clone)]
pub struct SlotStream {
    /// Recorded cylinder-1 crank angle of slot 0 (deg).
    pub origin_deg: f64,
    /// Absolute slot number of the first element of the buffers.
    pub first: i64,
    pub t_ns: Vec<i64>,
    pub faults: Vec<u8>,
    /// Engineering values per config channel; empty for channels without samples.
    pub values: Vec<Vec<f64>>,
}

impl SlotStream {
    /// One past the last committed slot.
    pub fn end(&self) -> i64 {
        self.first + self.t_ns.len() as i64
    }

    /// Buffer position of absolute slot `s`, when present.
    pub fn pos(&self, s: i64) -> Option<usize> {
        (s >= self.first && s < self.end()).then(|| (s - self.first) as usize)
    }

    /// Buffer positions of the absolute slots `[lo, hi)` that are present.
    pub fn range(&self, lo: i64, hi: i64) -> std::ops::Range<usize> {
        let a = (lo - self.first).clamp(0, self.t_ns.len() as i64) as usize;
        let b = (hi - self.first).clamp(0, self.t_ns.len() as i64) as usize;
        a..b.max(a)
    }

    /// The union of the fault bits of the absolute slots `[lo, hi)`.
    pub fn faults_in(&self, lo: i64, hi: i64) -> u8 {
        self.faults[self.range(lo, hi)]
            .iter()
            .fold(0, |acc, &f| acc | f)
    }

    /// Lets go of every slot before `s`: the slots stay readable until the buffers are
    /// compacted, which they are once the slots let go outnumber those kept three to one.
    /// Compacting moves the kept slots to the front, so doing it every cycle moved the whole
    /// look-ahead every cycle; now each slot moves about a third of a time on average.
    pub fn drain_before(&mut self, s: i64) {
        let n = (s - self.first).clamp(0, self.t_ns.len() as i64) as usize;
        if n == 0 || n < 3 * (self.t_ns.len() - n) {
            return;
        }
        self.t_ns.drain(..n);
        self.faults.drain(..n);
        for v in &mut self.values {
            if !v.is_empty() {
                v.drain(..n.min(v.len()));
            }
        }
        self.first += n as i64;
    }
}

/// The angle-domain state machine.
#[derive(Debug, Clone)]
pub struct AngleDomain {
    edges_per_rev: usize,
    step_deg: f64,
    index_deg: f64,
    phase: Phase,
    cam_deg: f64,
    /// (channel, firing TDC in cylinder 1's angle) of a cylinder pressure channel for the
    /// pressure phase method.
    phase_channel: Option<(usize, f64)>,
    gains: Vec<(f64, f64)>,
    n_channels: usize,

    /// Edge number of `edge_t[0]`.
    pend_base: u64,
    /// Next edge number expected.
    next_edge: Option<u64>,
    /// Time of the latest edge received.
    latest_edge_ns: Option<i64>,
    edge_t: VecDeque<i64>,
    edge_marks: VecDeque<u8>,
    edge_gap: VecDeque<bool>,
    /// Angle-clocked samples per channel aligned to `pend_base`.
    pend_samples: Vec<VecDeque<f64>>,
    /// Whether each pending sample arrived (a NaN *sample* is data, a missing one a dropout).
    pend_present: Vec<VecDeque<bool>>,
    /// Whether a channel has ever delivered angle-clocked samples.
    angle_active: Vec<bool>,
    /// One past the highest edge number with an angle-clocked sample, per channel.
    filled_to: Vec<u64>,
    time_series: Vec<TimeSeries>,
    time_active: Vec<bool>,
    /// Whether the pending edges start at an index pulse.
    synced: bool,
    /// Recorded cylinder-1 angle of the next revolution to commit, once the phase is known.
    next_rev_deg: Option<f64>,
    last_seq: Vec<Option<u64>>,
    pending_gap: bool,
    pub stream: SlotStream,
    pub counters: AngleCounters,
}

impl AngleDomain {
    pub fn new(spec: &CoreSpec) -> Self {
        let n = spec.channels.len();
        let phase_channel = (1..=spec.engine.cylinders).find_map(|k| {
            spec.channel_of(ChannelKind::CylinderPressure, Some(k))
                .map(|c| (c as usize, spec.engine.tdc_phase_deg[k as usize - 1]))
        });
        AngleDomain {
            edges_per_rev: spec.encoder.edges_per_rev as usize,
            step_deg: spec.encoder.step_deg,
            index_deg: spec.encoder.index_deg,
            phase: spec.encoder.phase,
            cam_deg: spec.encoder.cam_deg,
            phase_channel,
            gains: spec.channels.iter().map(|c| (c.gain, c.offset)).collect(),
            n_channels: n,
            pend_base: 0,
            next_edge: None,
            latest_edge_ns: None,
            edge_t: VecDeque::new(),
            edge_marks: VecDeque::new(),
            edge_gap: VecDeque::new(),
            pend_samples: vec![VecDeque::new(); n],
            pend_present: vec![VecDeque::new(); n],
            angle_active: vec![false; n],
            filled_to: vec![0; n],
            time_series: vec![TimeSeries::default(); n],
            time_active: vec![false; n],
            synced: false,
            next_rev_deg: None,
            last_seq: vec![None; n],
            pending_gap: false,
            stream: SlotStream {
                origin_deg: 0.0,
                first: 0,
                t_ns: Vec::new(),
                faults: Vec::new(),
                values: vec![Vec::new(); n],
            },
            counters: AngleCounters::default(),
        }
    }

    pub fn step_deg(&self) -> f64 {
        self.step_deg
    }

    pub fn edges_per_rev(&self) -> usize {
        self.edges_per_rev
    }

    /// Whether slot 0 has been committed and `stream.origin_deg` is meaningful.
    pub fn started(&self) -> bool {
        self.stream.end() > 0
    }

    /// Whether any channel is time-based.
    pub fn has_time_channels(&self) -> bool {
        self.time_active.iter().any(|&a| a)
    }

    pub fn push_edges(&mut self, block: &EncoderBlock) {
        if block.marks.len() != block.t_ns.len() {
            self.counters.malformed_blocks += 1;
            return;
        }
        let mut first = block.first_edge;
        let mut skip = 0usize;
        let mut gap = false;
        let restarted = block
            .t_ns
            .first()
            .zip(self.latest_edge_ns)
            .is_some_and(|(&t, latest)| t > latest);
        if let Some(next) = self.next_edge {
            if first < next && restarted {
                // The edge numbers went back but time went on: a new publisher counts its
                // edges from its own start. Resynchronise as after a gap; the samples of the
                // old numbering that still wait are dropped with their edges.
                self.counters.sequence_gaps += 1;
                self.counters.edge_restarts += 1;
                self.counters.unsynced_edges += self.edge_t.len() as u64;
                self.reset_pending(first);
                self.filled_to.fill(first);
                self.next_rev_deg = None;
                gap = true;
            } else if first < next {
                // Overlap: drop what we have already.
                skip = ((next - first) as usize).min(block.t_ns.len());
                first = next;
                self.counters.sequence_gaps += 1;
            } else if first > next {
                // Edges were lost between blocks (not on the wire): resynchronise, and find the
                // 720 deg phase again, since whole revolutions may be missing.
                self.counters.sequence_gaps += 1;
                self.counters.unsynced_edges += self.edge_t.len() as u64;
                self.reset_pending(first);
                self.next_rev_deg = None;
                gap = true;
            }
        } else {
            self.reset_pending(first);
        }
        let added = block.t_ns.len() - skip;
        self.edge_t.extend(&block.t_ns[skip..]);
        self.edge_marks.extend(&block.marks[skip..]);
        if added > 0 {
            self.edge_gap.push_back(gap);
            self.edge_gap.extend(std::iter::repeat_n(false, added - 1));
        }
        self.next_edge = Some(first + added as u64);
        if let Some(&t) = block.t_ns.last() {
            self.latest_edge_ns = Some(self.latest_edge_ns.map_or(t, |l| l.max(t)));
        }
        self.pending_gap |= gap;
    }

    fn reset_pending(&mut self, base: u64) {
        self.pend_base = base;
        self.edge_t.clear();
        self.edge_marks.clear();
        self.edge_gap.clear();
        for s in &mut self.pend_samples {
            s.clear();
        }
        for s in &mut self.pend_present {
            s.clear();
        }
        self.synced = false;
    }

    pub fn push_samples(&mut self, block: &SampleBlock) {
        let spc = block.samples_per_channel;
        if block.data.len() != block.channels.len() * spc
            || block
                .channels
                .iter()
                .any(|&c| c as usize >= self.n_channels)
        {
            self.counters.malformed_blocks += 1;
            return;
        }
        // A publisher numbers the blocks of one stream; the first channel names the stream.
        if let Some(&first) = block.channels.first() {
            let key = first as usize;
            if let Some(last) = self.last_seq[key] {
                if block.seq != last.wrapping_add(1) {
                    self.counters.sequence_gaps += 1;
                    self.pending_gap = true;
                }
            }
            self.last_seq[key] = Some(block.seq);
        }
        for (k, &ch) in block.channels.iter().enumerate() {
            let ch = ch as usize;
            let (gain, offset) = self.gains[ch];
            let data = block.channel(k);
            match block.clock {
                SampleClock::Angle { first_edge } => {
                    self.angle_active[ch] = true;
                    let buf = &mut self.pend_samples[ch];
                    let present = &mut self.pend_present[ch];
                    // The usual case: the block continues the pending samples exactly.
                    if first_edge >= self.pend_base
                        && (first_edge - self.pend_base) as usize == buf.len()
                        && buf.len() + data.len() <= 64 * self.edges_per_rev
                    {
                        extend_scaled(buf, data, gain, offset);
                        present.resize(present.len() + data.len(), true);
                        self.filled_to[ch] = self.filled_to[ch].max(first_edge + data.len() as u64);
                        continue;
                    }
                    for (i, &raw) in data.iter().enumerate() {
                        let e = first_edge + i as u64;
                        if e < self.pend_base {
                            self.counters.late_samples += 1;
                            continue;
                        }
                        let pos = (e - self.pend_base) as usize;
                        if pos > 64 * self.edges_per_rev {
                            // Far ahead of every edge: the block cannot belong here.
                            self.counters.malformed_blocks += 1;
                            break;
                        }
                        while buf.len() <= pos {
                            buf.push_back(f64::NAN);
                            present.push_back(false);
                        }
                        buf[pos] = raw as f64 * gain + offset;
                        present[pos] = true;
                        self.filled_to[ch] = self.filled_to[ch].max(e + 1);
                    }
                }
                SampleClock::Time { t0_ns, dt_ns } => {
                    if dt_ns <= 0 {
                        self.counters.malformed_blocks += 1;
                        return;
                    }
                    self.time_active[ch] = true;
                    let ts = &mut self.time_series[ch];
                    // Without encoder edges nothing consumes the samples: keep a bounded tail.
                    while ts.samples.len() > 4_000_000 {
                        ts.samples.pop_front();
                    }
                    for (i, &raw) in data.iter().enumerate() {
                        let t = t0_ns + i as i64 * dt_ns;
                        if ts.latest_ns().is_some_and(|l| t <= l) {
                            self.counters.late_samples += 1;
                            continue;
                        }
                        ts.samples.push_back((t, raw as f64 * gain + offset));
                    }
                }
            }
        }
    }

    /// Commits every revolution that is complete. Returns whether slots were added.
    pub fn advance(&mut self, flush: bool) -> bool {
        let mut added = false;
        loop {
            if !self.synced {
                // Drop everything before the first index pulse.
                match self.edge_marks.iter().position(|m| m & mark::INDEX != 0) {
                    Some(i) => {
                        self.counters.unsynced_edges += i as u64;
                        self.pop_front_edges(i);
                        self.synced = true;
                    }
                    None => {
                        let n = self.edge_t.len();
                        self.counters.unsynced_edges += n as u64;
                        self.pop_front_edges(n);
                        return added;
                    }
                }
            }
            // The pending edges start at an index; find the next one.
            let Some(end) = first_marked(&self.edge_marks, 1, mark::INDEX) else {
                // At the end of the stream a last whole revolution needs no closing index.
                let whole = self.edges_per_rev;
                if flush
                    && self.edge_t.len() >= whole
                    && (self.next_rev_deg.is_some() || self.find_phase(whole))
                {
                    self.commit(whole);
                    added = true;
                    continue;
                }
                if self.edge_t.len() > 8 * whole {
                    // The index pulse has stopped: drop what waits for it and find the index
                    // and the phase again, instead of holding edges without bound.
                    self.counters.missing_index += 1;
                    self.counters.unsynced_edges += self.edge_t.len() as u64;
                    let n = self.edge_t.len();
                    self.pop_front_edges(n);
                    self.synced = false;
                    self.next_rev_deg = None;
                    self.pending_gap = true;
                }
                return added;
            };
            if self.next_rev_deg.is_none() && !self.find_phase(end) {
                if self.pending_revolutions() > 6 {
                    // No phase information: drop a revolution and try again.
                    self.counters.unsynced_edges += end as u64;
                    self.pop_front_edges(end);
                    continue;
                }
                return added;
            }
            if !flush && !self.samples_ready(end) {
                return added;
            }
            self.commit(end);
            added = true;
        }
    }

    fn pending_revolutions(&self) -> usize {
        self.edge_marks
            .iter()
            .filter(|m| *m & mark::INDEX != 0)
            .count()
    }

    /// Whether every active channel has delivered samples up to edge `end` (exclusive), or the
    /// wait has become long enough to call the rest a dropout.
    fn samples_ready(&self, end: usize) -> bool {
        let stalled = self.edge_t.len() > end + 2 * self.edges_per_rev;
        if stalled {
            return true;
        }
        let angle_ok = (0..self.n_channels)
            .filter(|&c| self.angle_active[c])
            .all(|c| self.filled_to[c] >= self.pend_base + end as u64);
        let t_last = self.edge_t[end - 1];
        let time_ok = (0..self.n_channels)
            .filter(|&c| self.time_active[c])
            .all(|c| self.time_series[c].latest_ns().is_some_and(|l| l >= t_last));
        angle_ok && time_ok
    }

    /// Determines the 720 deg phase of the revolution that starts at the first pending edge.
    fn find_phase(&mut self, end: usize) -> bool {
        let rev = self.edges_per_rev as f64;
        let candidates = [self.index_deg, self.index_deg + 360.0];
        let chosen = match self.phase {
            Phase::Cam => {
                let Some(c) = self.edge_marks.iter().position(|m| m & mark::CAM != 0) else {
                    return false;
                };
                // Angle of the cam edge under each candidate, compared with cam_deg mod 720.
                let dist = |a0: f64| {
                    let a =
                        a0 + c as f64 * self.step_deg * (self.edges_per_rev as f64 / end as f64);
                    let d = (a - self.cam_deg).rem_euclid(720.0);
                    d.min(720.0 - d)
                };
                if dist(candidates[0]) <= dist(candidates[1]) {
                    candidates[0]
                } else {
                    candidates[1]
                }
            }
            Phase::Pressure => {
                let Some((ch, tdc_deg)) = self.phase_channel else {
                    return false;
                };
                if self.pending_revolutions() < 3 {
                    return false;
                }
                let two_revs = 2 * self.edges_per_rev;
                // A time-based channel is taken at the pending edges' times, as its slots will
                // be once committed.
                let p: VecDeque<f64> = if self.time_active[ch] {
                    let series = &self.time_series[ch];
                    let covered = self.edge_t.len() >= two_revs
                        && series
                            .latest_ns()
                            .is_some_and(|l| l >= self.edge_t[two_revs - 1]);
                    if !covered {
                        return false;
                    }
                    let mut cursor = 0;
                    (0..two_revs)
                        .map(|s| series.at(self.edge_t[s], &mut cursor).unwrap_or(f64::NAN))
                        .collect()
                } else {
                    self.pend_samples[ch].range(..).copied().collect()
                };
                if p.len() < two_revs {
                    return false;
                }
                // Peak of the pressure within +/-30 deg of a slot.
                let half = (30.0 / self.step_deg) as i64;
                let peak_near = |slot: f64| {
                    let c = slot.round() as i64;
                    (c - half..=c + half)
                        .map(|s| s.rem_euclid(two_revs as i64) as usize)
                        .map(|s| p[s])
                        .filter(|x| x.is_finite())
                        .fold(f64::MIN, f64::max)
                };
                // Under candidate 0 the firing TDC lies at this slot of the two revolutions.
                let slot0 = (tdc_deg - candidates[0]).rem_euclid(720.0) / self.step_deg;
                let p0 = peak_near(slot0);
                let p1 = peak_near(slot0 + rev);
                if p0 == f64::MIN && p1 == f64::MIN {
                    return false;
                }
                if p0 >= p1 {
                    candidates[0]
                } else {
                    candidates[1]
                }
            }
        };
        if self.stream.end() == 0 {
            self.stream.origin_deg = chosen;
        } else {
            // After a gap: the stream continues at the next slot; when that slot's angle is a
            // revolution off the phase just found, a revolution of empty slots keeps every
            // later angle right (the cycles it touches are flagged).
            let next = self.stream.origin_deg + self.stream.end() as f64 * self.step_deg;
            let off = (chosen - next).rem_euclid(720.0);
            if (off - 360.0).abs() < 1.0 {
                self.pad_revolution();
            }
        }
        self.next_rev_deg = Some(chosen);
        true
    }

    /// Appends one revolution of empty slots (no samples, times interpolated to the next
    /// pending edge), flagged as a sequence gap and a dropout.
    fn pad_revolution(&mut self) {
        let slots = self.edges_per_rev;
        let stream = &mut self.stream;
        let t0 = stream.t_ns.last().copied().unwrap_or(0);
        let t1 = self.edge_t.front().copied().unwrap_or(t0);
        for i in 0..slots {
            let f = (i + 1) as f64 / (slots + 1) as f64;
            stream.t_ns.push(t0 + ((t1 - t0) as f64 * f).round() as i64);
            stream.faults.push(SLOT_SEQUENCE_GAP | SLOT_DROPOUT);
        }
        let len = stream.t_ns.len();
        for v in &mut stream.values {
            if !v.is_empty() {
                v.resize(len, f64::NAN);
            }
        }
        self.counters.padded_revolutions += 1;
    }

    fn pop_front_edges(&mut self, n: usize) {
        let n = n.min(self.edge_t.len());
        self.edge_t.drain(..n);
        self.edge_marks.drain(..n);
        self.edge_gap.drain(..n);
        for s in &mut self.pend_samples {
            let k = n.min(s.len());
            s.drain(..k);
        }
        for s in &mut self.pend_present {
            let k = n.min(s.len());
            s.drain(..k);
        }
        self.pend_base += n as u64;
    }

    /// Moves the revolution of pending edges `[0, end)` onto the slot stream.
    fn commit(&mut self, end: usize) {
        let slots = self.edges_per_rev;
        let faulty = end != slots;
        if faulty {
            self.counters.faulty_revolutions += 1;
        }
        let mut base_fault = if faulty { SLOT_ENCODER_FAULT } else { 0 };
        if self.pending_gap || any_set(&self.edge_gap, end) {
            base_fault |= SLOT_SEQUENCE_GAP;
            self.pending_gap = false;
        }
        let stream = &mut self.stream;
        let start = stream.t_ns.len();
        // Fractional edge position of slot i.
        let ratio = end as f64 / slots as f64;
        let at = |i: usize| -> (usize, f64) {
            if !faulty {
                return (i, 0.0);
            }
            let x = i as f64 * ratio;
            let j = (x.floor() as usize).min(end - 1);
            (j, x - j as f64)
        };
        if !faulty {
            // Edge for edge: the times are the edges' own, and only a time that does not
            // increase marks its slot.
            let (a, b) = self.edge_t.as_slices();
            let in_a = slots.min(a.len());
            stream.t_ns.extend_from_slice(&a[..in_a]);
            stream.t_ns.extend_from_slice(&b[..slots - in_a]);
            stream.faults.resize(start + slots, base_fault);
            let t = &stream.t_ns;
            for i in start.max(1)..start + slots {
                if t[i] <= t[i - 1] {
                    stream.faults[i] |= SLOT_ENCODER_FAULT;
                }
            }
        } else {
            let mut prev_t = stream.t_ns.last().copied();
            for i in 0..slots {
                let (j, f) = at(i);
                let t = if f == 0.0 || j + 1 >= end {
                    self.edge_t[j]
                } else {
                    let (a, b) = (self.edge_t[j], self.edge_t[j + 1]);
                    a + ((b - a) as f64 * f).round() as i64
                };
                let mut fault = base_fault;
                if prev_t.is_some_and(|p| t <= p) {
                    fault |= SLOT_ENCODER_FAULT;
                }
                prev_t = Some(t);
                stream.t_ns.push(t);
                stream.faults.push(fault);
            }
        }
        let mut dropped = false;
        for c in 0..self.n_channels {
            if self.angle_active[c] {
                let src = &self.pend_samples[c];
                let present = &self.pend_present[c];
                let dst = &mut stream.values[c];
                // Pad a channel that started late so all buffers stay aligned.
                dst.resize(start, f64::NAN);
                if !faulty && src.len() >= slots && all_present(present, slots) {
                    // Edge for edge, every sample present: a plain copy.
                    let (a, b) = src.as_slices();
                    let in_a = slots.min(a.len());
                    dst.extend_from_slice(&a[..in_a]);
                    dst.extend_from_slice(&b[..slots - in_a]);
                    continue;
                }
                for i in 0..slots {
                    let (j, f) = at(i);
                    let get = |k: usize| src.get(k).copied().unwrap_or(f64::NAN);
                    let here = |k: usize| present.get(k).copied().unwrap_or(false);
                    let (v, arrived) = if f == 0.0 || j + 1 >= end {
                        (get(j), here(j))
                    } else {
                        (get(j) * (1.0 - f) + get(j + 1) * f, here(j) && here(j + 1))
                    };
                    if !arrived {
                        stream.faults[start + i] |= SLOT_DROPOUT;
                        dropped = true;
                    }
                    dst.push(v);
                }
            } else if self.time_active[c] {
                let dst = &mut stream.values[c];
                dst.resize(start, f64::NAN);
                let mut cursor = 0;
                for i in 0..slots {
                    let v = self.time_series[c]
                        .at(stream.t_ns[start + i], &mut cursor)
                        .unwrap_or(f64::NAN);
                    if v.is_nan() {
                        stream.faults[start + i] |= SLOT_DROPOUT;
                        dropped = true;
                    }
                    dst.push(v);
                }
                let t_keep = stream.t_ns[start + slots - 1];
                self.time_series[c].drop_before(t_keep);
            }
        }
        if dropped {
            self.counters.dropouts += 1;
        }
        self.next_rev_deg = self.next_rev_deg.map(|a| a + 360.0);
        self.pop_front_edges(end);
    }
}

/// Appends `raw * gain + offset` of every raw sample to `buf`, written through the deque's
/// two slices so that the conversion runs in lanes (an element-wise push does not).
fn extend_scaled(buf: &mut VecDeque<f64>, data: &[f32], gain: f64, offset: f64) {
    let old = buf.len();
    buf.resize(old + data.len(), 0.0);
    let (a, b) = buf.as_mut_slices();
    let (in_a, in_b) = if old >= a.len() {
        (&mut [][..], &mut b[old - a.len()..])
    } else {
        (&mut a[old..], b)
    };
    let (d_a, d_b) = data.split_at(in_a.len());
    for (out, raw) in [(in_a, d_a), (in_b, d_b)] {
        for (o, &r) in out.iter_mut().zip(raw) {
            *o = r as f64 * gain + offset;
        }
    }
}

/// Whether the first `n` pending samples all arrived.
fn all_present(present: &VecDeque<bool>, n: usize) -> bool {
    let (a, b) = present.as_slices();
    let in_a = n.min(a.len());
    all_true(&a[..in_a]) && all_true(&b[..(n - in_a).min(b.len())])
}

/// Whether any of the first `n` flags is set.
fn any_set(flags: &VecDeque<bool>, n: usize) -> bool {
    let (a, b) = flags.as_slices();
    let in_a = n.min(a.len());
    any_true(&a[..in_a]) || any_true(&b[..(n - in_a).min(b.len())])
}

// The scans below fold whole chunks without an early exit inside one, so that they vectorise;
// a revolution's flags are a couple of thousand bytes.
const SCAN_CHUNK: usize = 64;

fn all_true(flags: &[bool]) -> bool {
    flags
        .chunks(SCAN_CHUNK)
        .all(|c| c.iter().fold(true, |acc, &f| acc & f))
}

fn any_true(flags: &[bool]) -> bool {
    flags
        .chunks(SCAN_CHUNK)
        .any(|c| c.iter().fold(false, |acc, &f| acc | f))
}

/// The position of the first mark at or after `from` with any of the `bits`.
fn first_marked(marks: &VecDeque<u8>, from: usize, bits: u8) -> Option<usize> {
    let (a, b) = marks.as_slices();
    let find = |slice: &[u8], from: usize| -> Option<usize> {
        let mut base = from.min(slice.len());
        for c in slice[base..].chunks(SCAN_CHUNK) {
            if c.iter().fold(0, |acc, &m| acc | m) & bits != 0 {
                return c.iter().position(|m| m & bits != 0).map(|i| base + i);
            }
            base += c.len();
        }
        None
    };
    find(a, from).or_else(|| find(b, from.saturating_sub(a.len())).map(|i| a.len() + i))
}

/// The latest of a block's edge times, in four lanes so that the comparisons do not wait for
/// each other (a block holds a revolution's edges or more).
pub(super) fn latest_edge_ns(t_ns: &[i64]) -> Option<i64> {
    let first = *t_ns.first()?;
    let mut m = [first; 4];
    let mut lanes = t_ns.chunks_exact(4);
    for x in &mut lanes {
        for l in 0..4 {
            m[l] = m[l].max(x[l]);
        }
    }
    let tail = lanes.remainder().iter().copied();
    Some(m.into_iter().chain(tail).fold(first, i64::max))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A deque holding `items` with its storage wrapped after `front` of them, as a deque
    /// that was drained from the front and refilled at the back is.
    fn wrapped<T: Clone>(items: &[T], front: usize) -> VecDeque<T> {
        let half = front % (items.len() + 1);
        let mut d: VecDeque<T> = VecDeque::with_capacity(items.len());
        // Pushed at the front of an empty deque, these items wrap to the end of its storage.
        d.extend(items[half..].iter().cloned());
        for x in items[..half].iter().rev() {
            d.push_front(x.clone());
        }
        d
    }

    proptest! {
        /// The chunked scans give what a plain walk over the deque gives, wrapped or not.
        #[test]
        fn scans_agree_with_a_plain_walk(
            marks in proptest::collection::vec(0u8..4, 0..300),
            flags in proptest::collection::vec(proptest::bool::weighted(0.02), 0..300),
            front in 0usize..300,
            from in 0usize..310,
            n in 0usize..310,
        ) {
            let m = wrapped(&marks, front);
            prop_assert_eq!(m.iter().copied().collect::<Vec<_>>(), marks.clone());
            let plain = m.iter().skip(from).position(|&x| x & mark::INDEX != 0).map(|i| i + from);
            prop_assert_eq!(first_marked(&m, from, mark::INDEX), plain);
            let f = wrapped(&flags, front);
            let n = n.min(f.len());
            prop_assert_eq!(any_set(&f, n), f.iter().take(n).any(|&x| x));
            prop_assert_eq!(all_present(&f, n), f.iter().take(n).all(|&x| x));
        }
    }
}
