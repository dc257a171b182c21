//! Results to the test-bed automation over CAN.
//!
//! [`ResultFrames`] is the pure encoder: it turns one [`CycleResult`] into the `RESULTS_*`
//! frames of the shipped DBC (`config/frictiond.dbc`), the per-cycle values in `RESULTS_MEP`
//! (0x500) and `RESULTS_STATE` (0x501) and the rolling statistics in `RESULTS_FMEP_STATS`
//! (0x502), `RESULTS_TORQUE_STATS` (0x503) and `RESULTS_MEP_STATS` (0x504).
//!
//! A value the result does not have (`None`, or rolling statistics not yet available) is sent
//! as the DBC's "not available" raw value: the lowest raw value of a signed signal (0x8000 for
//! 16 bits) and all ones of an unsigned one (0xFFFF). Both lie outside the signal's DBC range,
//! so a receiver that checks the range rejects them too. A value beyond the range is sent at
//! the nearest limit of the range, so that it never collides with the reserved raw value.
//!
//! [`run_result_sender`] is the async task that puts the frames on a [`CanPort`]. The core
//! side publishes each result with a non-blocking `watch::Sender::send_replace` of an
//! `Arc<CycleResult>`; the task sends the latest result, at most once per `[can_out]
//! period_ms`, and counts frames and errors in [`ResultSenderCounters`].

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::config::Config;
use crate::record::CanFrame;
use crate::result::{CycleResult, Flag, RollingStats};
use crate::shutdown::Shutdown;
use crate::sources::can::{CanError, CanPort, CanTx};
use crate::sources::dbc::{Dbc, DbcError, SignalMap, SignalSpec};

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

    /// Builds the encoder from the DBC texts a config carries ([`Config::dbc`]).
    pub fn from_config(config: &Config) -> Result<ResultFrames, DbcError> {
        let mut dbc = Dbc::default();
        for src in &config.dbc {
            dbc.merge(Dbc::parse(&src.text, &src.origin)?)?;
        }
        ResultFrames::new(&dbc)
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

/// The `[can_out]` table: where and how often results go out as CAN frames.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawCanOut {
    /// The CAN interface to send on (`can0`, `vcan0`); left out, no results are sent.
    #[serde(default)]
    pub interface: Option<String>,
    /// Send the latest result at most this often (ms); 0 sends every cycle.
    #[serde(default)]
    pub period_ms: u64,
}

/// The longest `period_ms`: a minute.
pub const MAX_PERIOD_MS: u64 = 60_000;

/// The longest interface name Linux allows (IFNAMSIZ less the terminating zero).
const MAX_INTERFACE_NAME: usize = 15;

/// The validated `[can_out]` table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CanOut {
    pub interface: String,
    /// Zero sends every cycle.
    pub period: Duration,
}

impl CanOut {
    /// The config's `[can_out]` table, or `None` when no interface is set (results are not
    /// sent). The config has been validated ([`can_out_problems`]).
    pub fn from_config(config: &Config) -> Option<CanOut> {
        let raw = &config.raw.can_out;
        Some(CanOut {
            interface: raw.interface.clone()?,
            period: Duration::from_millis(raw.period_ms),
        })
    }
}

/// The problems of a `[can_out]` table, as (key, message) pairs. `dbc` is the config's
/// parsed DBC set when its texts were supplied; `dbc_files` is how many the config names.
pub fn can_out_problems(
    raw: &RawCanOut,
    dbc_files: usize,
    dbc: Option<&Dbc>,
) -> Vec<(String, String)> {
    let mut p = Vec::new();
    if raw.period_ms > MAX_PERIOD_MS {
        p.push((
            "can_out.period_ms".to_string(),
            format!(
                "= {}: must be between 0 (every cycle) and {MAX_PERIOD_MS} ms",
                raw.period_ms
            ),
        ));
    }
    let Some(interface) = &raw.interface else {
        return p;
    };
    if interface.is_empty()
        || interface.len() > MAX_INTERFACE_NAME
        || interface.contains(['/', ' ', '\t', '\n'])
    {
        p.push((
            "can_out.interface".to_string(),
            format!(
                "= {interface:?}: must name a CAN interface (can0, vcan0) of at most \
                 {MAX_INTERFACE_NAME} characters without '/' or spaces, or be left out to send \
                 no results"
            ),
        ));
    }
    if dbc_files == 0 {
        p.push((
            "can_out.interface".to_string(),
            "sends results as the RESULTS_* messages of the shipped DBC, but can.dbc_files \
             names no DBC file: add \"frictiond.dbc\" to can.dbc_files"
                .to_string(),
        ));
    } else if let Some(dbc) = dbc {
        if let Err(e) = ResultFrames::new(dbc) {
            p.push((
                "can_out".to_string(),
                format!("the DBC files of can.dbc_files cannot carry the results: {e}"),
            ));
        }
    }
    p
}

/// What the result sender did. Read with `Ordering::Relaxed`; each counter only grows.
#[derive(Debug, Default, serde::Serialize)]
pub struct ResultSenderCounters {
    /// Results taken from the channel and encoded.
    pub results: AtomicU64,
    /// Frames the port accepted.
    pub frames_sent: AtomicU64,
    /// Frames the port refused (the rest of that result's frames are not tried).
    pub send_errors: AtomicU64,
    /// Failed attempts to open the port.
    pub open_errors: AtomicU64,
}

impl ResultSenderCounters {
    fn add(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }
}

/// How long the sender waits before it reopens a port that failed.
pub const REOPEN_WAIT: Duration = Duration::from_millis(500);

/// Why the result sender stopped before the shutdown.
#[derive(Debug, thiserror::Error)]
pub enum ResultSenderError {
    /// Retrying cannot help: no CAN in the kernel, or no permission.
    #[error("CAN results sender: {0}")]
    Fatal(#[source] CanError),
}

/// Waits `d`, or less when the shutdown comes first; returns whether it came.
async fn sleep_or_shutdown(d: Duration, shutdown: &Shutdown) -> bool {
    tokio::select! {
        _ = tokio::time::sleep(d) => false,
        _ = shutdown.wait() => true,
    }
}

/// Sends results as CAN frames until `shutdown` is triggered or every publisher of `rx` is
/// gone. Each time a new result is published, the latest one is encoded and its frames sent;
/// after a send, the task waits `period` before it looks again, so results go out at most
/// once per period (every result when `period` is zero and the port keeps up; a result
/// replaced before the task took it is skipped, never queued). The publisher never waits: it
/// calls `send_replace`. A port that fails is reopened after [`REOPEN_WAIT`]; a fatal error
/// (no CAN in the kernel, no permission) ends the task. A result that arrives while the port
/// cannot be opened is dropped (the next one is sent once the port opens).
pub async fn run_result_sender(
    port: CanPort,
    encoder: ResultFrames,
    mut rx: watch::Receiver<Option<Arc<CycleResult>>>,
    period: Duration,
    shutdown: Shutdown,
    counters: Arc<ResultSenderCounters>,
) -> Result<(), ResultSenderError> {
    let mut tx: Option<CanTx> = None;
    let mut frames = Vec::with_capacity(encoder.frames_per_result());
    loop {
        tokio::select! {
            changed = rx.changed() => {
                if changed.is_err() {
                    return Ok(());
                }
            }
            _ = shutdown.wait() => return Ok(()),
        }
        // Only the `Arc` is cloned under the channel's lock, so the publisher's
        // `send_replace` never waits behind the encoding.
        let latest = rx.borrow_and_update().clone();
        frames.clear();
        if let Some(r) = latest {
            encoder.frames(&r, &mut frames);
        }
        if frames.is_empty() {
            continue;
        }
        ResultSenderCounters::add(&counters.results);
        if tx.is_none() {
            match port.open_tx().await {
                Ok(t) => tx = Some(t),
                Err(e) if e.is_fatal() => return Err(ResultSenderError::Fatal(e)),
                Err(e) => {
                    ResultSenderCounters::add(&counters.open_errors);
                    tracing::warn!("CAN results: {e}");
                    if sleep_or_shutdown(REOPEN_WAIT, &shutdown).await {
                        return Ok(());
                    }
                    continue;
                }
            }
        }
        if let Some(t) = tx.as_mut() {
            for f in &frames {
                match t.send(f).await {
                    Ok(()) => ResultSenderCounters::add(&counters.frames_sent),
                    Err(e) => {
                        ResultSenderCounters::add(&counters.send_errors);
                        if e.is_fatal() {
                            return Err(ResultSenderError::Fatal(e));
                        }
                        tracing::warn!("CAN results: {e}");
                        // The port is opened again for the next result.
                        tx = None;
                        break;
                    }
                }
            }
        }
        if !period.is_zero() && sleep_or_shutdown(period, &shutdown).await {
            return Ok(());
        }
    }
}
