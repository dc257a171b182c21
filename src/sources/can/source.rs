//! The CAN source loop: receive, pass on, survive the link going away.

use std::future::Future;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::{interface_exists, realtime_now_ns, CanError, CanPort, CanRx, CanSourceCounters};
use crate::can_codec::error_class::classify_error;
use crate::record::{can_flag, OperatorEvent, Record};

/// The first wait before reopening a lost link.
pub const BACKOFF_START: Duration = Duration::from_millis(100);
/// The longest wait between reopen attempts.
pub const BACKOFF_MAX: Duration = Duration::from_secs(5);
/// The event kind reported when the link is lost.
pub const EVENT_LINK_DOWN: &str = "can_link_down";
/// The event kind reported when the link is back.
pub const EVENT_LINK_UP: &str = "can_link_up";

/// Receives frames from `port` until `shutdown` resolves and passes each on to `out` as
/// [`Record::Can`], counting them in `counters`.
///
/// When the link is lost (the interface goes down, is removed, or is missing or down at the
/// start), it reports `Record::Event { kind: "can_link_down", text: "<iface>: <reason>" }`,
/// waits with exponential backoff from [`BACKOFF_START`] doubling to [`BACKOFF_MAX`] until
/// the interface is up again, reopens and reports `can_link_up`. Malformed frames are counted
/// and dropped. It returns `Ok(())` on shutdown, and an error only when retrying cannot help:
/// the kernel has no CAN, or the process lacks the permission.
pub async fn run_can_source(
    port: CanPort,
    counters: Arc<CanSourceCounters>,
    mut out: impl FnMut(Record) + Send,
    shutdown: impl Future<Output = ()>,
) -> Result<(), CanError> {
    tokio::pin!(shutdown);
    let interface = port.interface().to_string();
    // When the link went away and how many opens were tried since, while it is away.
    let mut lost: Option<(Instant, u64)> = None;
    let mut backoff = BACKOFF_START;
    loop {
        if lost.is_some() {
            // Wait out the backoff, then only try to open once the interface is up.
            tokio::select! {
                biased;
                _ = &mut shutdown => return Ok(()),
                _ = tokio::time::sleep(backoff) => {}
            }
            backoff = (backoff * 2).min(BACKOFF_MAX);
            if !port.is_up() {
                tracing::debug!(interface = %interface, "CAN interface still not up");
                continue;
            }
            counters.reopen_attempts.fetch_add(1, Ordering::Relaxed);
            if let Some((_, attempts)) = &mut lost {
                *attempts += 1;
            }
        }
        let rx = match port.open_rx().await {
            Ok(rx) => {
                counters.opens.fetch_add(1, Ordering::Relaxed);
                rx
            }
            Err(e) if e.is_fatal() => {
                tracing::error!(interface = %interface, error = %e, "CAN source cannot open");
                return Err(e);
            }
            Err(e) => {
                if lost.is_none() {
                    report_down(&port, &counters, &mut out, &e);
                    lost = Some((Instant::now(), 0));
                    backoff = BACKOFF_START;
                } else {
                    tracing::debug!(interface = %interface, error = %e, "CAN reopen failed");
                }
                continue;
            }
        };
        if let Some((since, attempts)) = lost.take() {
            let text = format!(
                "{interface}: up again after {:.1} s, {attempts} reopen attempt(s)",
                since.elapsed().as_secs_f64()
            );
            tracing::info!(interface = %interface, "CAN link up again");
            counters.link_up.fetch_add(1, Ordering::Relaxed);
            out(event(EVENT_LINK_UP, text));
        } else {
            tracing::info!(interface = %interface, "CAN source open");
        }
        backoff = BACKOFF_START;
        match receive(rx, &counters, &mut out, &mut shutdown).await {
            None => return Ok(()),
            Some(e) if e.is_fatal() => return Err(e),
            Some(e) => {
                report_down(&port, &counters, &mut out, &e);
                lost = Some((Instant::now(), 0));
            }
        }
    }
}

/// Receives until shutdown (`None`) or until the receiver fails (`Some(error)`).
async fn receive<F: Future<Output = ()>>(
    mut rx: CanRx,
    counters: &CanSourceCounters,
    out: &mut (impl FnMut(Record) + Send),
    shutdown: &mut std::pin::Pin<&mut F>,
) -> Option<CanError> {
    // Drop counts are cumulative per receiver; the counters are cumulative over reopens.
    let mut drops = DropCounts::default();
    loop {
        let result = tokio::select! {
            biased;
            _ = shutdown.as_mut() => return None,
            result = rx.recv() => result,
        };
        drops.update(&rx, counters);
        match result {
            Ok(frame) => pass_on(frame, counters, out),
            Err(CanError::InvalidFrame { interface, reason }) => {
                counters.malformed.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(interface = %interface, reason = %reason, "malformed CAN frame dropped");
            }
            Err(e) => {
                // The kernel reports a downed interface before the frames still queued: pass
                // those on before the socket is closed. Deleting an interface reports twice
                // (ENETDOWN, then ENODEV), so a few more errors are read past.
                let mut errors = 0;
                while let Some(next) = rx.try_recv() {
                    match next {
                        Ok(frame) => pass_on(frame, counters, out),
                        Err(CanError::InvalidFrame { .. }) => {
                            counters.malformed.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(_) if errors < 4 => errors += 1,
                        Err(_) => break,
                    }
                }
                drops.update(&rx, counters);
                return Some(e);
            }
        }
    }
}

/// The drop counts of one receiver already added to the counters.
#[derive(Default)]
struct DropCounts {
    overflow: u64,
    lagged: u64,
}

impl DropCounts {
    fn update(&mut self, rx: &CanRx, counters: &CanSourceCounters) {
        let (overflow, lagged) = (rx.rx_overflow(), rx.lagged());
        if overflow > self.overflow {
            counters
                .rx_overflow
                .fetch_add(overflow - self.overflow, Ordering::Relaxed);
            tracing::warn!(interface = %rx.interface(), dropped = overflow - self.overflow,
                "the kernel dropped CAN frames: the receive queue was full");
            self.overflow = overflow;
        }
        if lagged > self.lagged {
            counters
                .lagged
                .fetch_add(lagged - self.lagged, Ordering::Relaxed);
            self.lagged = lagged;
        }
    }
}

fn pass_on(
    frame: crate::record::CanFrame,
    counters: &CanSourceCounters,
    out: &mut (impl FnMut(Record) + Send),
) {
    counters.count_frame(&frame);
    if frame.flags & can_flag::ERROR != 0 {
        let class = classify_error(&frame);
        tracing::debug!(interface = %frame.interface, class = ?class.names(), "CAN error frame");
    }
    out(Record::Can(frame));
}

fn report_down(
    port: &CanPort,
    counters: &CanSourceCounters,
    out: &mut (impl FnMut(Record) + Send),
    error: &CanError,
) {
    let interface = port.interface();
    let mut reason = match error {
        CanError::LinkDown { reason, .. } => reason.clone(),
        other => other.to_string(),
    };
    // Deleting an interface first takes it down, so the socket reports ENETDOWN before
    // ENODEV; say whether it is gone altogether.
    if matches!(port, CanPort::Kernel { .. })
        && !reason.contains("ENODEV")
        && !interface_exists(interface)
    {
        reason.push_str("; the interface no longer exists");
    }
    tracing::warn!(interface = %interface, reason = %reason, "CAN link lost; waiting for it to come back");
    counters.link_down.fetch_add(1, Ordering::Relaxed);
    out(event(EVENT_LINK_DOWN, format!("{interface}: {reason}")));
}

fn event(kind: &str, text: String) -> Record {
    Record::Event(OperatorEvent {
        t_ns: realtime_now_ns(),
        kind: kind.to_string(),
        text,
    })
}
