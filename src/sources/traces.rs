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
    let mut map: Vec<(usize, u16)> = Vec::new();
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
            Some(ch) => map.push((c, ch)),
            None => ignored.push(name.clone()),
        }
    }
    if !map
        .iter()
        .any(|&(_, ch)| spec.channels[ch as usize].kind == ChannelKind::CylinderPressure)
    {
        return Err(TraceError::NoPressure {
            path,
            columns: traces.columns.join(", "),
        });
    }
    let torque_fill = match (spec.friction.torque_channel, torque_nm) {
        (Some(ch), Some(t)) if !map.iter().any(|&(_, c)| c == ch) => Some((ch, t)),
        _ => None,
    };
    let edges_per_rev = spec.encoder.edges_per_rev as usize;
    let dt_ns = step / 360.0 / (speed_rpm / 60.0) * 1e9;
    let mut records = Vec::with_capacity(traces.cycles.len() * 4);
    let mut edge: u64 = 0;
    let mut seq = 0;
    for cycle in &traces.cycles {
        for rev in 0..per_cycle.div_ceil(edges_per_rev) {
            let lo = rev * edges_per_rev;
            let hi = (lo + edges_per_rev).min(per_cycle);
            let len = hi - lo;
            let t_ns: Vec<i64> = (0..len)
                .map(|i| ((edge + i as u64) as f64 * dt_ns).round() as i64)
                .collect();
            let mut marks = vec![0u8; len];
            marks[0] = mark::INDEX | if rev % 2 == 0 { mark::CAM } else { 0 };
            records.push(Record::Encoder(EncoderBlock {
                first_edge: edge,
                t_ns,
                marks,
            }));
            let mut channels = Vec::new();
            let mut data = Vec::new();
            for &(c, ch) in &map {
                channels.push(ch);
                let col = &cycle.data[c];
                data.extend(col[lo..hi].iter().map(|&x| inverse(spec, ch, x)));
            }
            if let Some((ch, t)) = torque_fill {
                channels.push(ch);
                let raw = inverse(spec, ch, t * spec.friction.flange_sign);
                data.extend(std::iter::repeat_n(raw, len));
            }
            records.push(Record::Samples(SampleBlock {
                seq,
                clock: SampleClock::Angle { first_edge: edge },
                channels,
                samples_per_channel: len,
                data,
            }));
            seq += 1;
            edge += len as u64;
        }
    }
    Ok((records, Mapping { ignored }))
}

/// The raw value that the channel's gain and offset turn into `value`.
fn inverse(spec: &CoreSpec, ch: u16, value: f64) -> f32 {
    let c = &spec.channels[ch as usize];
    ((value - c.offset) / c.gain) as f32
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
