//! The status of a live run as the viewers see it (the operator page, `/metrics`, the
//! summaries): the core's and the transports' counters and the logger's. A leaf below the
//! sinks, which read it, and the daemon, which fills it.

use std::path::PathBuf;

use crate::core::Counters;
use crate::sources::can::CanCountsSnapshot;
use crate::sources::shm::ShmCounters;

/// The counters of a running daemon, as the core thread sees them now. Each count is read
/// on its own (relaxed), so the set is not one atomic snapshot.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LiveStatus {
    pub cycles: u64,
    pub records: u64,
    /// Records the sources could not queue because the core's queue was full.
    pub dropped: u64,
    pub counters: Counters,
    /// The shared-memory subscriber's counts, as of its last update (every 100 ms).
    pub shm: Option<ShmCounters>,
    pub can: Vec<CanStatus>,
    pub logger: Option<LoggerStatus>,
    /// The folder the run records into, if it records.
    pub record_dir: Option<PathBuf>,
}

/// One CAN source's counts, by interface.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CanStatus {
    pub interface: String,
    pub counters: CanCountsSnapshot,
}

/// The MCAP logger's counts so far.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LoggerStatus {
    /// The file being written, as of the logger's last flush (at least once a second).
    pub file: Option<PathBuf>,
    /// The write error the recording is failing with now (it retries every second); `None`
    /// while it records.
    pub error: Option<String>,
    /// The latest write error, kept after the recording resumed.
    pub last_error: Option<String>,
    pub written: u64,
    pub overflow: u64,
    pub not_logged: u64,
    /// Write errors, each of which cut a file.
    pub write_failures: u64,
    /// Times the recording started a new file after a write error.
    pub resumed: u64,
    /// Messages of the failed chunks of cut files, held again for the next file.
    pub requeued_messages: u64,
    /// Items held in memory now, waiting for the disk.
    pub backlog_items: u64,
}
