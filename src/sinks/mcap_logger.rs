//! The MCAP logger on its own thread, behind a bounded queue.
//!
//! The live path hands every sequenced raw record to the logger *before* the core sees it
//! (architecture invariant 3, raw first), and every result after. A full queue never blocks
//! the live path: the item is counted as an overflow and reported. A failing disk stops the
//! recording, not the results: the error is kept and reported, later items are counted as not
//! logged.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;

use crossbeam_channel::{bounded, Sender, TrySendError};

use crate::recording::writer::{Recorder, RecordingSummary};
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};
use crate::sequencer::Sequenced;

enum Item {
    Raw(Sequenced),
    Result(Box<CycleResult>),
    Trace(Box<ProcessedTrace>),
    Point(Box<OperatingPoint>),
    Flush,
}

/// Counters shared between the live path and the logger thread.
#[derive(Debug, Default)]
struct Shared {
    overflow: AtomicU64,
    written: AtomicU64,
    not_logged: AtomicU64,
    /// The file being written and the first error, as the logger thread last saw them.
    state: Mutex<FileState>,
}

#[derive(Debug, Default, Clone)]
struct FileState {
    file: Option<PathBuf>,
    error: Option<String>,
}

/// What the logger did, at the end.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LoggerReport {
    /// Messages written (raw and results).
    pub written: u64,
    /// Items dropped because the queue was full.
    pub overflow: u64,
    /// Items not written because the recording had failed.
    pub not_logged: u64,
    /// The first error, if the recording failed.
    pub error: Option<String>,
    pub summary: Option<RecordingSummary>,
}

/// A running logger.
pub struct Logger {
    tx: Option<Sender<Item>>,
    shared: Arc<Shared>,
    handle: Option<JoinHandle<(Option<String>, Option<RecordingSummary>)>>,
}

impl Logger {
    /// Starts the logger thread with a queue of `capacity` items.
    pub fn spawn(mut recorder: Recorder, capacity: usize) -> Logger {
        let (tx, rx) = bounded::<Item>(capacity.max(1));
        let shared = Arc::new(Shared::default());
        let counters = shared.clone();
        let handle = std::thread::Builder::new()
            .name("frictiond-logger".into())
            .spawn(move || {
                let mut error: Option<String> = None;
                // The file being written, as last published to the status.
                let mut file: Option<PathBuf> = None;
                for item in rx {
                    if error.is_some() {
                        counters.not_logged.fetch_add(1, Ordering::Relaxed);
                        continue;
                    }
                    let r = match &item {
                        Item::Raw(s) => recorder.write_raw(s.seq, &s.record),
                        Item::Result(r) => recorder.write_result(r),
                        Item::Trace(t) => recorder.write_trace(t),
                        Item::Point(p) => recorder.write_point(p),
                        Item::Flush => recorder.flush(),
                    };
                    match r {
                        Ok(()) => {
                            if !matches!(item, Item::Flush) {
                                counters.written.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                        Err(e) => {
                            error = Some(e.to_string());
                            lock(&counters.state).error = error.clone();
                        }
                    }
                    if recorder.current_path() != file.as_deref() {
                        file = recorder.current_path().map(Path::to_owned);
                        lock(&counters.state).file = file.clone();
                    }
                }
                match recorder.finish() {
                    Ok(summary) => (error, Some(summary)),
                    Err(e) => (error.or(Some(e.to_string())), None),
                }
            })
            .ok();
        Logger {
            tx: Some(tx),
            shared,
            handle,
        }
    }

    fn send(&self, item: Item) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(item) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                self.shared.overflow.fetch_add(1, Ordering::Relaxed);
            }
            Err(TrySendError::Disconnected(_)) => {
                self.shared.not_logged.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Queues a raw record.
    pub fn raw(&self, record: Sequenced) {
        self.send(Item::Raw(record));
    }

    /// Queues a result.
    pub fn result(&self, result: &CycleResult) {
        self.send(Item::Result(Box::new(result.clone())));
    }

    /// Queues a processed cycle trace.
    pub fn trace(&self, trace: ProcessedTrace) {
        self.send(Item::Trace(Box::new(trace)));
    }

    /// Queues an operating point.
    pub fn point(&self, point: &OperatingPoint) {
        self.send(Item::Point(Box::new(point.clone())));
    }

    /// Asks the logger to close the current chunk.
    pub fn flush(&self) {
        self.send(Item::Flush);
    }

    /// Items dropped so far because the queue was full.
    pub fn overflow(&self) -> u64 {
        self.shared.overflow.load(Ordering::Relaxed)
    }

    /// The counts so far (for the live status).
    pub fn status(&self) -> crate::daemon::LoggerStatus {
        let state = lock(&self.shared.state).clone();
        crate::daemon::LoggerStatus {
            file: state.file,
            error: state.error,
            written: self.shared.written.load(Ordering::Relaxed),
            overflow: self.shared.overflow.load(Ordering::Relaxed),
            not_logged: self.shared.not_logged.load(Ordering::Relaxed),
        }
    }

    /// Ends the recording: drains the queue, finishes the files and reports.
    pub fn finish(mut self) -> LoggerReport {
        self.tx = None;
        let (error, summary) = match self.handle.take().map(|h| h.join()) {
            Some(Ok(x)) => x,
            Some(Err(_)) => (Some("the logger thread panicked".into()), None),
            None => (Some("the logger thread could not be started".into()), None),
        };
        LoggerReport {
            written: self.shared.written.load(Ordering::Relaxed),
            overflow: self.shared.overflow.load(Ordering::Relaxed),
            not_logged: self.shared.not_logged.load(Ordering::Relaxed),
            error,
            summary,
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}
