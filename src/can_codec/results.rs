//! Results as CAN frames: [`ResultFrames`] turns one [`CycleResult`] into the `RESULTS_*`
//! frames of the shipped DBC (`config/frictiond.dbc`), the per-cycle values in `RESULTS_MEP`
//! (0x500) and `RESULTS_STATE` (0x501) and the rolling statistics in `RESULTS_FMEP_STATS`
//! (0x502), `RESULTS_TORQUE_STATS` (0x503) and `RESULTS_MEP_STATS` (0x504).
//!
//! A value the result does not have (`None`, or rolling statistics not yet available) is sent
//! as the DBC's "not available" raw value: the lowest raw value of a signed signal (0x8000 for
//! 16 bits) and all ones of an unsigned one (0xFFFF). Both lie outside the signal's DBC range,
//! so a receiver that checks the range rejects them too. A value beyond the range is sent at
//! the nearest limit of the range, so that it never collides with the reserved raw value.

use super::dbc::{Dbc, DbcError, SignalMap, SignalSpec};
use crate::record::CanFrame;
use crate::result::{CycleResult, Flag, RollingStats};

/// Reads one value of a result; `None` when the result does not have it.
type Get = fn(&CycleResult) -> Option<f64>;

/// Where a signal's value comes from.
#[derive(Debug, Clone, Copy)]
pub enum Source {
    /// A value the result may lack; the signal reserves a raw value for "not available".
    Value(Get),
    /// A value every result has (the counter, the validity); every raw value is a value.
    Always(fn(&CycleResult) -> f64),
}

/// One rolling statistic of a result.
fn stat(r: &CycleResult, f: fn(&RollingStats) -> f64) -> Option<f64> {
    r.stats.as_ref().map(f)
}

/// The code of `RESULTS_STATE.InvalidReason`: 0 for a valid cycle, otherwise one plus the
/// index of the cycle's first flag in [`Flag`]'s order, or 127 for an invalid cycle with no
/// flag. The DBC's `VAL_` table names the codes.
pub fn invalid_reason(r: &CycleResult) -> u8 {
    if r.valid {
        return 0;
    }
    let Some(first) = r.flags.first() else {
        return 127;
    };
    1 + match first {
        Flag::EncoderFault => 0,
        Flag::SensorDropout => 1,
        Flag::NonFinite => 2,
        Flag::OutOfRange => 3,
        Flag::SpeedLow => 4,
        Flag::TorqueMissing => 5,
        Flag::PeggingFailed => 6,
        Flag::TdcUncalibrated => 7,
        Flag::SequenceGap => 8,
        Flag::CylinderMissing => 9,
        Flag::SlowGap => 10,
        Flag::NegativeFmep => 11,
        Flag::Misfire => 12,
        Flag::PartialBurn => 13,
        Flag::AfterMisfire => 14,
    }
}

/// The messages sent for every result, in identifier order, with the value of each signal.
pub const RESULT_MESSAGES: &[(&str, &[(&str, Source)])] = &[
    (
        "RESULTS_MEP",
        &[
            ("FMEP", Source::Value(|r| r.fmep_bar)),
            ("IMEPn", Source::Value(|r| r.imep_net_bar)),
            ("BMEP", Source::Value(|r| r.bmep_bar)),
            (
                "CycleCounter",
                Source::Always(|r| (r.cycle & 0xFFFF) as f64),
            ),
        ],
    ),
    (
        "RESULTS_STATE",
        &[
            ("FrictionTorque", Source::Value(|r| r.friction_torque_nm)),
            ("ResultSpeed", Source::Value(|r| r.speed_rpm)),
            ("Valid", Source::Always(|r| f64::from(u8::from(r.valid)))),
            (
                "InvalidReason",
                Source::Always(|r| f64::from(invalid_reason(r))),
            ),
        ],
    ),
    (
        "RESULTS_FMEP_STATS",
        &[
            ("FMEPMean", Source::Value(|r| stat(r, |s| s.fmep_mean_bar))),
            ("FMEPCI95", Source::Value(|r| stat(r, |s| s.fmep_ci95_bar))),
            (
                "FMEPUncertainty",
                Source::Value(|r| stat(r, |s| s.fmep_uncertainty_bar)),
            ),
            (
                "WindowCycles",
                Source::Value(|r| stat(r, |s| f64::from(s.cycles))),
            ),
        ],
    ),
    (
        "RESULTS_TORQUE_STATS",
        &[
            (
                "FrictionTorqueMean",
                Source::Value(|r| stat(r, |s| s.friction_torque_mean_nm)),
            ),
            (
                "FrictionTorqueCI95",
                Source::Value(|r| stat(r, |s| s.friction_torque_ci95_nm)),
            ),
            (
                "FrictionTorqueUncertainty",
                Source::Value(|r| stat(r, |s| s.friction_torque_uncertainty_nm)),
            ),
        ],
    ),
    (
        "RESULTS_MEP_STATS",
        &[
            (
                "IMEPnMean",
                Source::Value(|r| stat(r, |s| s.imep_net_mean_bar)),
            ),
            ("BMEPMean", Source::Value(|r| stat(r, |s| s.bmep_mean_bar))),
            ("FMEPStd", Source::Value(|r| stat(r, |s| s.fmep_std_bar))),
            ("FMEPCoV", Source::Value(|r| stat(r, |s| s.fmep_cov_pct))),
        ],
    ),
];

/// One signal as the encoder sends it.
#[derive(Debug, Clone)]
struct Slot {
    signal: &'static str,
    source: Source,
    spec: SignalSpec,
    /// The physical value of the reserved "not available" raw value (for an
    /// [`Source::Always`] signal, which reserves none, the lowest raw value's).
    not_available: f64,
    /// The raw values a real value is clamped to, which leave out the reserved one.
    raw_lo: i128,
    raw_hi: i128,
}

impl Slot {
    fn new(
        message: &str,
        signal: &'static str,
        source: Source,
        dbc: &Dbc,
    ) -> Result<Slot, DbcError> {
        let spec =
            dbc.signal_spec(message, signal)
                .ok_or_else(|| DbcError::EncodeUnknownSignal {
                    message: message.to_owned(),
                    signal: signal.to_owned(),
                })?;
        let fail = |reason: &str| DbcError::Encode {
            message: message.to_owned(),
            signal: signal.to_owned(),
            reason: reason.to_owned(),
        };
        if !(spec.factor.is_finite() && spec.factor > 0.0 && spec.offset.is_finite()) {
            return Err(fail("a results signal needs a positive, finite factor"));
        }
        let reserves = matches!(source, Source::Value(_));
        let least = if reserves { 2 } else { 1 };
        if spec.size < least || spec.size > 53 {
            return Err(fail(&format!(
                "a results signal needs {least} to 53 bits (a raw value must be exact in a \
                 double, and one is reserved for \"not available\")"
            )));
        }
        let (lo, hi) = spec.raw_limits();
        // The reserved raw value is the lowest of a signed signal and all ones of an unsigned
        // one; real values use the others.
        let (reserved, mut raw_lo, mut raw_hi) = match (reserves, spec.signed) {
            (false, _) => (lo, lo, hi),
            (true, true) => (lo, lo + 1, hi),
            (true, false) => (hi, lo, hi - 1),
        };
        // Within that, a real value is kept inside the DBC's range when it gives one.
        if spec.max > spec.min {
            let to_raw = |v: f64| ((v - spec.offset) / spec.factor).round() as i128;
            raw_lo = raw_lo.max(to_raw(spec.min));
            raw_hi = raw_hi.min(to_raw(spec.max));
        }
        Ok(Slot {
            signal,
            source,
            spec,
            not_available: spec.physical(reserved),
            raw_lo,
            raw_hi,
        })
    }

    /// The physical value to encode for a result.
    fn value(&self, r: &CycleResult) -> f64 {
        let v = match self.source {
            Source::Value(get) => get(r),
            Source::Always(get) => Some(get(r)),
        };
        match v {
            Some(v) if v.is_finite() => {
                let raw = ((v - self.spec.offset) / self.spec.factor).round();
                let raw = raw.clamp(self.raw_lo as f64, self.raw_hi as f64) as i128;
                self.spec.physical(raw)
            }
            _ => self.not_available,
        }
    }
}

/// The pure encoder of results into the `RESULTS_*` frames of a DBC.
#[derive(Debug, Clone)]
pub struct ResultFrames {
    map: SignalMap,
    messages: Vec<(&'static str, Vec<Slot>)>,
}

impl ResultFrames {
    /// Builds the encoder from DBC files that define every message and signal of
    /// [`RESULT_MESSAGES`]; a trial encoding of each message proves that every later one
    /// succeeds.
    pub fn new(dbc: &Dbc) -> Result<ResultFrames, DbcError> {
        let map = SignalMap::encoder(dbc);
        let mut messages = Vec::with_capacity(RESULT_MESSAGES.len());
        for &(message, signals) in RESULT_MESSAGES {
            if dbc.signal_names(message).is_none() {
                return Err(DbcError::EncodeUnknownMessage(message.to_owned()));
            }
            let slots = signals
                .iter()
                .map(|&(signal, source)| Slot::new(message, signal, source, dbc))
                .collect::<Result<Vec<_>, _>>()?;
            let trial: Vec<(&str, f64)> =
                slots.iter().map(|s| (s.signal, s.not_available)).collect();
            map.encode(message, &trial)?;
            messages.push((message, slots));
        }
        Ok(ResultFrames { map, messages })
    }

    /// Frames per result.
    pub fn frames_per_result(&self) -> usize {
        self.messages.len()
    }

    /// Appends the frames of one result to `out`, in identifier order, stamped with the
    /// result's `t_end_ns`. Every value is finite and within its signal's width, so encoding
    /// cannot fail after [`ResultFrames::new`]; should it ever, that frame is left out.
    pub fn frames(&self, r: &CycleResult, out: &mut Vec<CanFrame>) {
        let mut values: Vec<(&str, f64)> = Vec::with_capacity(4);
        for (message, slots) in &self.messages {
            values.clear();
            values.extend(slots.iter().map(|s| (s.signal, s.value(r))));
            if let Ok(mut frame) = self.map.encode(message, &values) {
                frame.t_ns = r.t_end_ns;
                out.push(frame);
            }
        }
    }
}
