//! Angle-resolved traces (CSV) as raw records: a synthetic encoder at the given speed and
//! angle-clocked sample blocks, so that files enter the same core as live data.

use thiserror::Error;

use super::csv::Traces;
use crate::core::spec::{ChannelKind, CoreSpec};
use crate::record::{mark, EncoderBlock, Record, SampleBlock, SampleClock};

#[derive(Debug, Error, PartialEq)]
pub enum TraceError {
    #[error("{path}: the file's angle step {file_deg} deg differs from the encoder's {encoder_deg} deg (set encoder.ppr = {ppr})")]
    Step {
        path: String,
        file_deg: f64,
        encoder_deg: f64,
        ppr: f64,
    },
    #[error("{path}: a cycle covers {covered_deg} deg: a wide or long trace must cover 720 deg per cycle")]
    Coverage { path: String, covered_deg: f64 },
    #[error("{path}: no column feeds a cylinder_pressure channel (columns: {columns})")]
    NoPressure { path: String, columns: String },
    #[error("speed {speed_rpm} rpm: give a positive speed (--speed-rpm or csv.speed_rpm)")]
    Speed { speed_rpm: f64 },
}

/// What the conversion did with the file's columns.
#[derive(Debug, Clone, PartialEq)]
pub struct Mapping {
    /// Columns that feed no channel.
    pub ignored: Vec<String>,
}

/// Converts traces into records. Wide files feed cylinder 1's pressure channel; long files
/// feed the channel named like each column. A constant `torque_nm` fills the torque channel
/// when no column does. The encoder runs at `speed_rpm`; its index and cam marks sit on the
/// first sample of every revolution and cycle, so the caller sets `encoder.index_deg` and
/// `encoder.cam_deg` to the file's first angle (see [`encoder_overrides`]).
pub fn to_records(
    traces: &Traces,
    spec: &CoreSpec,
    speed_rpm: f64,
    torque_nm: Option<f64>,
) -> Result<(Vec<Record>, Mapping), TraceError> {
    let (mut stream, mapping) = TraceRecords::new(traces, spec, speed_rpm, torque_nm)?;
    let mut records = Vec::with_capacity(traces.cycles.len() * 4);
    while let Some(record) = stream.next_record(traces) {
        records.push(record.clone());
    }
    Ok((records, mapping))
}

/// The records of [`to_records`] one at a time, each built in the same two buffers: a caller
/// that pushes them straight into a core holds one revolution of records, not the whole file.
/// The traces are given to each call, so that cycles may still be arriving: the records stop
/// at the last cycle there is and go on when more have come.
pub struct TraceRecords {
    /// Rows per cycle.
    per_cycle: usize,
    /// (column, channel, offset, gain) of every column that feeds a channel.
    columns: Vec<(usize, u16, f64, f64)>,
    /// The torque channel and its constant raw value, when a constant fills it.
    torque_fill: Option<(u16, f32)>,
    edges_per_rev: usize,
    dt_ns: f64,
    cycle: usize,
    rev: usize,
    edge: u64,
    seq: u64,
    encoder: Record,
    samples: Record,
    /// Whether the sample block of the revolution whose encoder block went out is next.
    samples_next: bool,
}

impl TraceRecords {
    /// Checks the file against the encoder and maps its columns onto channels.
    pub fn new(
        traces: &Traces,
        spec: &CoreSpec,
        speed_rpm: f64,
        torque_nm: Option<f64>,
    ) -> Result<(Self, Mapping), TraceError> {
        let path = traces.path.display().to_string();
        if !(speed_rpm.is_finite() && speed_rpm > 0.0) {
            return Err(TraceError::Speed { speed_rpm });
        }
        let step = spec.encoder.step_deg;
        if (traces.step_deg - step).abs() > 1e-6 * step {
            return Err(TraceError::Step {
                path,
                file_deg: traces.step_deg,
                encoder_deg: step,
                ppr: 360.0 / traces.step_deg,
            });
        }
        let per_cycle = traces.angles_deg.len();
        let covered = per_cycle as f64 * step;
        if (covered - 720.0).abs() > 1e-6 {
            return Err(TraceError::Coverage {
                path,
                covered_deg: covered,
            });
        }
        // Column -> channel.
        let mut columns = Vec::new();
        let mut ignored = Vec::new();
        let wide = traces.columns.len() == 1 && traces.columns[0] == "pressure";
        for (c, name) in traces.columns.iter().enumerate() {
            let ch = if wide {
                spec.channel_of(ChannelKind::CylinderPressure, Some(1))
            } else {
                spec.channels
                    .iter()
                    .position(|ch| &ch.name == name)
                    .map(|i| i as u16)
            };
            match ch {
                Some(ch) => {
                    let channel = &spec.channels[ch as usize];
                    columns.push((c, ch, channel.offset, channel.gain));
                }
                None => ignored.push(name.clone()),
            }
        }
        if !columns
            .iter()
            .any(|&(_, ch, ..)| spec.channels[ch as usize].kind == ChannelKind::CylinderPressure)
        {
            return Err(TraceError::NoPressure {
                path,
                columns: traces.columns.join(", "),
            });
        }
        let torque_fill = match (spec.friction.torque_channel, torque_nm) {
            (Some(ch), Some(t)) if !columns.iter().any(|&(_, c, ..)| c == ch) => {
                let c = &spec.channels[ch as usize];
                Some((ch, to_raw(t * spec.friction.flange_sign, c.offset, c.gain)))
            }
            _ => None,
        };
        let stream = TraceRecords {
            per_cycle,
            columns,
            torque_fill,
            edges_per_rev: spec.encoder.edges_per_rev as usize,
            dt_ns: step / 360.0 / (speed_rpm / 60.0) * 1e9,
            cycle: 0,
            rev: 0,
            edge: 0,
            seq: 0,
            encoder: Record::Encoder(EncoderBlock {
                first_edge: 0,
                t_ns: Vec::new(),
                marks: Vec::new(),
            }),
            samples: Record::Samples(SampleBlock {
                seq: 0,
                clock: SampleClock::Angle { first_edge: 0 },
                channels: Vec::new(),
                samples_per_channel: 0,
                data: Vec::new(),
            }),
            samples_next: false,
        };
        Ok((stream, Mapping { ignored }))
    }

    /// The cycles whose records have all been made.
    pub fn cycles_done(&self) -> usize {
        self.cycle
    }

    /// The next record: a revolution's encoder block, then its sample block; None at the end
    /// of the cycles in `traces`, which are those given to [`TraceRecords::new`] and any that
    /// have arrived since.
    pub fn next_record(&mut self, traces: &Traces) -> Option<&Record> {
        let per_cycle = self.per_cycle;
        let lo = self.rev * self.edges_per_rev;
        let hi = (lo + self.edges_per_rev).min(per_cycle);
        let len = hi - lo;
        if self.samples_next {
            self.samples_next = false;
            let Record::Samples(block) = &mut self.samples else {
                unreachable!("the sample buffer holds a sample block");
            };
            let cycle = &traces.cycles[self.cycle];
            block.seq = self.seq;
            self.seq += 1;
            block.clock = SampleClock::Angle {
                first_edge: self.edge,
            };
            block.samples_per_channel = len;
            block.channels.clear();
            block.data.clear();
            for &(c, ch, offset, gain) in &self.columns {
                block.channels.push(ch);
                let values = &cycle.data[c][lo..hi];
                if is_identity(offset, gain) {
                    // `(x - 0) / 1` is `x` for every value the reader gives (-0 and NaN
                    // included), without a division per sample.
                    block.data.extend(values.iter().map(|&x| x as f32));
                } else {
                    block
                        .data
                        .extend(values.iter().map(|&x| to_raw(x, offset, gain)));
                }
            }
            if let Some((ch, raw)) = self.torque_fill {
                block.channels.push(ch);
                block.data.extend(std::iter::repeat_n(raw, len));
            }
            self.edge += len as u64;
            self.rev += 1;
            if self.rev == per_cycle.div_ceil(self.edges_per_rev) {
                self.rev = 0;
                self.cycle += 1;
            }
            return Some(&self.samples);
        }
        if self.cycle >= traces.cycles.len() {
            return None;
        }
        let Record::Encoder(block) = &mut self.encoder else {
            unreachable!("the encoder buffer holds an encoder block");
        };
        let (edge, dt_ns) = (self.edge, self.dt_ns);
        block.first_edge = edge;
        block.t_ns.clear();
        block.t_ns.resize(len, 0);
        edge_times(edge, dt_ns, &mut block.t_ns);
        block.marks.clear();
        block.marks.resize(len, 0);
        block.marks[0] = mark::INDEX | if self.rev % 2 == 0 { mark::CAM } else { 0 };
        self.samples_next = true;
        Some(&self.encoder)
    }
}

/// `t_ns[i] = round_ns(edge_index(first + i) * dt_ns)`: the times of the edges from `first`
/// on, at `dt_ns` a step.
fn edge_times(first: u64, dt_ns: f64, t_ns: &mut [i64]) {
    // Below 2^52 ns (52 days) every step is exact in f64: the edge index counted as a float,
    // the truncation, and the integer read from the bits of `x + 2^52`. Those lanes build
    // for AVX2 and give the same values as the plain loop.
    let last = first.saturating_add(t_ns.len() as u64);
    let fits = dt_ns >= 0.0 && edge_index(last) * dt_ns < TWO_52 - 2.0 && last < 1 << 52;
    #[cfg(target_arch = "x86_64")]
    if fits && std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor has AVX2, the only feature `edge_times_avx2` is built for.
        unsafe { edge_times_avx2(edge_index(first), dt_ns, t_ns) };
        return;
    }
    if fits {
        edge_times_lanes(edge_index(first), dt_ns, t_ns);
        return;
    }
    for (i, t) in t_ns.iter_mut().enumerate() {
        *t = round_ns(edge_index(first + i as u64) * dt_ns);
    }
}

const TWO_52: f64 = (1u64 << 52) as f64;

/// [`edge_times_lanes`] compiled for AVX2. Unsafe to call unless the processor has it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn edge_times_avx2(first: f64, dt_ns: f64, t_ns: &mut [i64]) {
    edge_times_lanes(first, dt_ns, t_ns)
}

/// The edge times for indices and times below 2^52: [`round_ns`] of each, in operations that
/// vectorize.
#[inline(always)]
fn edge_times_lanes(first: f64, dt_ns: f64, t_ns: &mut [i64]) {
    let bias = TWO_52.to_bits() as i64;
    for (i, out) in t_ns.iter_mut().enumerate() {
        let t = (first + i as f64) * dt_ns;
        let whole = t.trunc();
        let r = if t - whole >= 0.5 { whole + 1.0 } else { whole };
        *out = (r + TWO_52).to_bits() as i64 - bias;
    }
}

/// An edge's index as a float, through `i64`: the same value below 2^53 (any trace), in one
/// instruction where `u64` takes several on x86-64.
fn edge_index(edge: u64) -> f64 {
    i64::try_from(edge).map_or(edge as f64, |e| e as f64)
}

/// `t.round() as i64` for a time `0 <= t < 2^53`, without the library call that `round` is
/// on baseline x86-64 (3 % of `analyze`). The truncation and the difference `t - trunc(t)`
/// are exact in that range, so the result is the same, halves rounded up.
fn round_ns(t: f64) -> i64 {
    let whole = t as i64;
    if t - whole as f64 >= 0.5 {
        whole + 1
    } else {
        whole
    }
}

/// Whether [`to_raw`] is the plain conversion: an offset of +0 (not -0, which turns -0 into
/// +0) and a gain of 1.
fn is_identity(offset: f64, gain: f64) -> bool {
    offset.to_bits() == 0 && gain == 1.0
}

/// The raw value that a channel's `gain` and `offset` turn into `value`.
fn to_raw(value: f64, offset: f64, gain: f64) -> f32 {
    ((value - offset) / gain) as f32
}

/// The `--set` overrides that make the config's encoder match a trace file: its resolution,
/// and index and cam marks at its first angle.
pub fn encoder_overrides(traces: &Traces) -> Vec<String> {
    let a0 = traces.angles_deg.first().copied().unwrap_or(0.0);
    let ppr = (360.0 / traces.step_deg).round();
    vec![
        format!("encoder.ppr={ppr}"),
        "encoder.edges_per_pulse=1".into(),
        format!("encoder.index_deg={}", a0.rem_euclid(360.0)),
        format!("encoder.cam_deg={}", a0.rem_euclid(720.0)),
        "encoder.phase=\"cam\"".into(),
        format!("cycle.start_deg={a0}"),
    ]
}

#[cfg(test)]
mod tests {
    use super::{edge_index, edge_times, is_identity, round_ns, to_raw};

    #[test]
    fn the_edge_times_in_lanes_are_those_of_the_plain_loop() {
        // Speeds whose step hits every fraction and exact halves, from the first edge and from
        // far on, up to where the lanes give way to the plain loop (2^52 ns).
        let cases = [
            (0u64, 1e9 / 54_000.0),
            (12_345, 1e9 / 5_400_000.0),
            (1 << 40, 33333.333333333336),
            (7, 0.5),
            (3, 2.5),
            (1 << 30, 4.0e6),
            (0, 0.0),
            (5, f64::NAN),
        ];
        for (first, dt) in cases {
            let mut t = vec![0i64; 5003];
            edge_times(first, dt, &mut t);
            for (i, &x) in t.iter().enumerate() {
                let want = round_ns(edge_index(first + i as u64) * dt);
                assert_eq!(x, want, "first {first}, dt {dt}, edge {i}");
            }
        }
    }

    #[test]
    fn the_identity_conversion_equals_to_raw_on_every_kind_of_value() {
        let values = [
            0.0,
            -0.0,
            1.5,
            -2.25,
            1e300,
            -1e-300,
            5e-324,
            f64::MAX,
            f64::INFINITY,
        ];
        let values = values
            .iter()
            .copied()
            .chain([f64::NEG_INFINITY, f64::NAN, 3.4e38, 3.5e38]);
        for x in values.chain((0..10_000).map(|k| (k as f64 - 5000.0) * 0.012345678901)) {
            assert_eq!((x as f32).to_bits(), to_raw(x, 0.0, 1.0).to_bits(), "{x:?}");
        }
        assert!(is_identity(0.0, 1.0));
        assert!(!is_identity(-0.0, 1.0), "-0 offset turns -0 into +0");
        assert_ne!(to_raw(-0.0, -0.0, 1.0).to_bits(), (-0.0f32).to_bits());
        assert!(!is_identity(0.0, 2.0) && !is_identity(1e-300, 1.0));
    }

    #[test]
    fn round_ns_equals_round_on_halves_edges_and_the_trace_grid() {
        let mut xs = vec![0.0, 0.49999999999999994, 0.5, 1.5, 2.5, 4503599627370495.5];
        xs.extend((0..60).map(|k| 2f64.powi(k) + 0.5));
        xs.extend((0..60).map(|k| 2f64.powi(k) - 0.5));
        xs.extend(
            (0..60)
                .map(|k| 2f64.powi(k))
                .map(|x| f64::from_bits(x.to_bits() - 1)),
        );
        // The edge times of a trace at odd speeds: every fraction occurs.
        for dt in [1e9 / 54_000.0, 1e9 / 5_400_000.0, 33333.333333333336, 0.3] {
            xs.extend((0..200_000u64).map(|i| i as f64 * dt));
        }
        for x in xs
            .into_iter()
            .filter(|&x| (0.0..9007199254740992.0).contains(&x))
        {
            assert_eq!(round_ns(x), x.round() as i64, "{x:?}");
        }
    }
}
