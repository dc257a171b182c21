//! The MCAP logger on its own thread, behind a bounded queue.
//!
//! The live path hands every sequenced raw record to the logger *before* the core sees it
//! (architecture invariant 3, raw first), and every result after. A full queue never blocks
//! the live path: the item is counted as an overflow and reported.
//!
//! A failing disk stops the recording, never the results, and only for as long as it fails.
//! The logger keeps the items of the open chunk until the chunk is on disk. On a write error
//! it cuts the file ([`Recorder::abandon`]: truncated to its complete chunks), puts the items
//! of the failed chunk back at the head of a backlog (counted in `requeued_messages`),
//! reports the error, and every [`RETRY_EVERY`] (wall-clock, on this thread) tries to start
//! the next file, once the disk has room for what is held (up to 16 MiB of it) plus 1 MiB;
//! the error is cleared when all that was held is written. Meanwhile it holds the items that arrive, up to [`BACKLOG_BYTES`]
//! (estimated); once a file opens, the backlog is written first. So an outage that the
//! backlog spans loses nothing and duplicates nothing; items that do not fit, and what is
//! held when the run ends on a failing disk, are counted as not logged.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender, TrySendError};

use crate::cpus::CpuSet;
use crate::record::Record;
use crate::recording::writer::{Recorder, RecordingSummary};
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};
use crate::sequencer::Sequenced;

/// How often a failed recording tries to start a new file.
pub const RETRY_EVERY: Duration = Duration::from_secs(1);
/// The most the logger holds in memory (estimated payload bytes) while the disk fails.
pub const BACKLOG_BYTES: u64 = 64 << 20;

enum Item {
    Raw(Sequenced),
    Result(Box<CycleResult>),
    Trace(Box<ProcessedTrace>),
    Point(Box<OperatingPoint>),
    Flush,
}

impl Item {
    /// About how many bytes the item occupies (for the backlog's bound).
    fn size_bytes(&self) -> u64 {
        let payload = match self {
            Item::Raw(s) => match &s.record {
                Record::Encoder(b) => b.t_ns.len() * 9,
                Record::Samples(b) => b.data.len() * 4 + b.channels.len() * 2,
                Record::Can(_) | Record::Scalar(_) | Record::Event(_) => 128,
            },
            Item::Trace(t) => (t.pressure_bar.len() + t.volume_cm3.len()) * 4,
            Item::Result(_) | Item::Point(_) => 2048,
            Item::Flush => 0,
        };
        payload as u64 + 128
    }
}

/// Counters shared between the live path and the logger thread.
#[derive(Debug, Default)]
struct Shared {
    overflow: AtomicU64,
    written: AtomicU64,
    not_logged: AtomicU64,
    write_failures: AtomicU64,
    resumed: AtomicU64,
    requeued_messages: AtomicU64,
    backlog_items: AtomicU64,
    /// The file being written and the errors, as the logger thread last saw them.
    state: Mutex<FileState>,
}

#[derive(Debug, Default, Clone)]
struct FileState {
    file: Option<PathBuf>,
    error: Option<String>,
    last_error: Option<String>,
}

/// What the logger did, at the end: its last status, with the recording's summary.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LoggerReport {
    /// The counters and errors as of the end; `error` is the error the recording ended
    /// with, if it was failing at the end.
    #[serde(flatten)]
    pub status: crate::status::LoggerStatus,
    pub summary: Option<RecordingSummary>,
}

/// The logger thread's side: the recorder and what it does when the disk fails.
struct Worker {
    recorder: Recorder,
    counters: Arc<Shared>,
    /// The file being written, as last published to the status.
    file: Option<PathBuf>,
    /// While the recording fails: when to try to start a new file next.
    retry_at: Option<Instant>,
    backlog: VecDeque<Item>,
    backlog_bytes: u64,
    /// The items in the recorder's open chunk, oldest first (not on disk yet).
    pending: VecDeque<Item>,
}

impl Worker {
    fn run(mut self, rx: Receiver<Item>) -> Worker {
        loop {
            let item = match self.retry_at {
                None => match rx.recv() {
                    Ok(item) => Some(item),
                    Err(_) => break,
                },
                Some(at) => match rx.recv_timeout(at.saturating_duration_since(Instant::now())) {
                    Ok(item) => Some(item),
                    Err(RecvTimeoutError::Timeout) => None,
                    Err(RecvTimeoutError::Disconnected) => break,
                },
            };
            if self.retry_at.is_some_and(|at| Instant::now() >= at) {
                self.retry();
            }
            match item {
                Some(item) if self.retry_at.is_some() => self.hold(item),
                Some(item) => self.write(item),
                None => {}
            }
            self.publish_file();
        }
        // The run ends: one last try to write what is held.
        if self.retry_at.is_some() {
            self.retry();
        }
        let held = self.backlog.len() as u64;
        self.counters.not_logged.fetch_add(held, Ordering::Relaxed);
        self.backlog.clear();
        self.counters.backlog_items.store(0, Ordering::Relaxed);
        self
    }

    /// Writes one item. On an error cuts the file, starts retrying, and puts the items of the
    /// failed chunk and this one at the head of the backlog: none of them is in a file.
    fn write(&mut self, item: Item) {
        let r = match &item {
            Item::Raw(s) => self.recorder.write_raw(s.seq, &s.record),
            Item::Result(r) => self.recorder.write_result(r),
            Item::Trace(t) => self.recorder.write_trace(t),
            Item::Point(p) => self.recorder.write_point(p),
            Item::Flush => self.recorder.flush(),
        };
        match r {
            Ok(()) => {
                let open = self.recorder.open_chunk_messages() as usize;
                if matches!(item, Item::Flush) {
                    self.pending.clear();
                } else {
                    self.counters.written.fetch_add(1, Ordering::Relaxed);
                    self.pending.push_back(item);
                }
                while self.pending.len() > open {
                    self.pending.pop_front();
                }
            }
            Err(e) => {
                let requeue = self.recorder.abandon() as usize;
                while self.pending.len() > requeue {
                    self.pending.pop_front();
                }
                self.counters
                    .requeued_messages
                    .fetch_add(self.pending.len() as u64, Ordering::Relaxed);
                self.counters.write_failures.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(error = %e, requeued = self.pending.len(), "recording: write failed, file cut; retrying every second");
                self.failed(error_text(&e));
                let mut front = std::mem::take(&mut self.pending);
                if !matches!(item, Item::Flush) {
                    front.push_back(item);
                }
                for item in front.into_iter().rev() {
                    self.backlog_bytes += item.size_bytes();
                    self.backlog.push_front(item);
                }
                self.counters
                    .backlog_items
                    .store(self.backlog.len() as u64, Ordering::Relaxed);
            }
        }
    }

    fn failed(&mut self, error: String) {
        let mut state = lock(&self.counters.state);
        state.error = Some(error.clone());
        state.last_error = Some(error);
        drop(state);
        self.retry_at = Some(Instant::now() + RETRY_EVERY);
    }

    /// Keeps an item while the recording fails, if the backlog has room.
    fn hold(&mut self, item: Item) {
        if matches!(item, Item::Flush) {
            return;
        }
        let n = item.size_bytes();
        if self.backlog_bytes + n > BACKLOG_BYTES {
            self.counters.not_logged.fetch_add(1, Ordering::Relaxed);
            return;
        }
        self.backlog_bytes += n;
        self.backlog.push_back(item);
        self.counters
            .backlog_items
            .store(self.backlog.len() as u64, Ordering::Relaxed);
    }

    /// Tries to start a new file and to write the backlog into it.
    fn retry(&mut self) {
        // A new file only once the disk has room for what is held (up to 16 MiB of it) and
        // 1 MiB more: the space a cut file's truncation gives back would otherwise start a
        // file that fills up again at once.
        let need = (1 << 20) + self.backlog_bytes.min(16 << 20);
        let free = crate::sinks::http::alarms::disk_space(self.recorder.dir());
        if free.is_some_and(|d| d.free_bytes < need) {
            self.retry_at = Some(Instant::now() + RETRY_EVERY);
            return;
        }
        if let Err(e) = self.recorder.resume() {
            self.failed(error_text(&e));
            return;
        }
        self.retry_at = None;
        self.counters.resumed.fetch_add(1, Ordering::Relaxed);
        tracing::info!(
            held = self.backlog.len(),
            "recording: resumed in a new file"
        );
        while self.retry_at.is_none() {
            let Some(item) = self.backlog.pop_front() else {
                break;
            };
            self.backlog_bytes = self.backlog_bytes.saturating_sub(item.size_bytes());
            // On a new failure the item, and those of its chunk, go back to the front.
            self.write(item);
        }
        if self.retry_at.is_none() {
            // Recording again, with all that was held written.
            lock(&self.counters.state).error = None;
        }
        self.counters
            .backlog_items
            .store(self.backlog.len() as u64, Ordering::Relaxed);
    }

    fn publish_file(&mut self) {
        if self.recorder.current_path() != self.file.as_deref() {
            self.file = self.recorder.current_path().map(Path::to_owned);
            lock(&self.counters.state).file = self.file.clone();
        }
    }
}

/// A running logger.
pub struct Logger {
    tx: Option<Sender<Item>>,
    shared: Arc<Shared>,
    handle: Option<JoinHandle<(Option<String>, Option<RecordingSummary>)>>,
}

impl Logger {
    /// Starts the logger thread with a queue of `capacity` items, on `cpus` where given (see
    /// [`crate::cpus`]).
    pub fn spawn(recorder: Recorder, capacity: usize, cpus: Option<CpuSet>) -> Logger {
        let (tx, rx) = bounded::<Item>(capacity.max(1));
        let shared = Arc::new(Shared::default());
        let counters = shared.clone();
        let handle = std::thread::Builder::new()
            .name("frictiond-logger".into())
            .spawn(move || {
                if let Some(set) = cpus {
                    if let Err(e) = set.pin_this_thread() {
                        tracing::warn!(error = %e, cpus = ?set, "the logger thread stays where the scheduler puts it");
                    }
                }
                let worker = Worker {
                    recorder,
                    counters: counters.clone(),
                    file: None,
                    retry_at: None,
                    backlog: VecDeque::new(),
                    backlog_bytes: 0,
                    pending: VecDeque::new(),
                };
                let worker = worker.run(rx);
                let error = lock(&counters.state).error.clone();
                match worker.recorder.finish() {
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
    pub fn status(&self) -> crate::status::LoggerStatus {
        let state = lock(&self.shared.state).clone();
        let c = &self.shared;
        crate::status::LoggerStatus {
            file: state.file,
            error: state.error,
            last_error: state.last_error,
            written: c.written.load(Ordering::Relaxed),
            overflow: c.overflow.load(Ordering::Relaxed),
            not_logged: c.not_logged.load(Ordering::Relaxed),
            write_failures: c.write_failures.load(Ordering::Relaxed),
            resumed: c.resumed.load(Ordering::Relaxed),
            requeued_messages: c.requeued_messages.load(Ordering::Relaxed),
            backlog_items: c.backlog_items.load(Ordering::Relaxed),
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
        let status = crate::status::LoggerStatus {
            error,
            ..self.status()
        };
        LoggerReport { status, summary }
    }
}

/// An error with its causes (the `mcap` crate's I/O error names no cause itself: "No space
/// left on device" is in its source).
fn error_text(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let part = s.to_string();
        if !text.contains(&part) {
            text += ": ";
            text += &part;
        }
        source = s.source();
    }
    text
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}
