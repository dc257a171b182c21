//! Results to the test-bed automation over CAN.
//!
//! [`run_result_sender`] is the async task that puts the frames of
//! [`ResultFrames`](crate::can_codec::results::ResultFrames) on a [`CanPort`]. The core
//! side publishes each result with a non-blocking `watch::Sender::send_replace` of an
//! `Arc<CycleResult>`; the task sends the latest result, at most once per `[can_out]
//! period_ms`, and counts frames and errors in [`ResultSenderCounters`].

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::can_codec::dbc::Dbc;
use crate::can_codec::results::ResultFrames;
use crate::result::CycleResult;
use crate::shutdown::Shutdown;
use crate::sources::can::{CanError, CanPort, CanTx};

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
    /// The `[can_out]` table's sender, or `None` when no interface is set (results are not
    /// sent). The table has been validated ([`can_out_problems`]).
    pub fn new(raw: &RawCanOut) -> Option<CanOut> {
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
