//! Operator commands to a running daemon: mark an operating point, stop or start the
//! recording.
//!
//! The HTTP server's control endpoints (off by default, token-protected) send a
//! [`ControlRequest`] over a bounded channel; the core thread takes them between two records,
//! acts, and answers on the request's own reply channel. A mark becomes an operator event
//! record, so it is sequenced, recorded and replayed like every other record.

use std::path::PathBuf;

use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};
use tokio::sync::oneshot;

/// Requests that may wait for the core thread.
pub const CONTROL_QUEUE: usize = 16;

/// What an operator asks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    /// An operator event of kind `mark` with this text.
    Mark { text: String },
    /// Close the recording's current file and record nothing until started again.
    StopRecording,
    /// Record again, into a new file of the run's record folder.
    StartRecording,
}

/// What the core thread did.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "done", rename_all = "snake_case")]
pub enum Done {
    /// The mark is the record with this sequence number, at this record time.
    Marked {
        seq: u64,
        t_ns: i64,
    },
    /// The recording is closing; these files are finished in the background.
    RecordingStopped {
        file: Option<PathBuf>,
    },
    RecordingStarted {
        dir: PathBuf,
    },
    /// Nothing to do: the recording was already in that state.
    Unchanged {
        recording: bool,
    },
}

/// Why the core thread could not do it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    #[error("this run does not record (started with --no-record)")]
    NotRecording,
    #[error("cannot start the recording: {0}")]
    Start(String),
    #[error("the daemon is busy: {CONTROL_QUEUE} commands are waiting")]
    Busy,
    #[error("the daemon is stopping")]
    Stopping,
}

/// One command and where its answer goes.
#[derive(Debug)]
pub struct ControlRequest {
    pub command: Command,
    pub reply: oneshot::Sender<Result<Done, Refused>>,
}

/// The sending end, for the HTTP server.
#[derive(Debug, Clone)]
pub struct ControlSender(Sender<ControlRequest>);

/// The receiving end, for the daemon's core thread.
#[derive(Debug, Clone)]
pub struct ControlReceiver(pub(crate) Receiver<ControlRequest>);

/// A new control channel.
pub fn channel() -> (ControlSender, ControlReceiver) {
    let (tx, rx) = bounded(CONTROL_QUEUE);
    (ControlSender(tx), ControlReceiver(rx))
}

impl ControlSender {
    /// Queues `command` without waiting; the answer comes on the returned receiver.
    pub fn send(
        &self,
        command: Command,
    ) -> Result<oneshot::Receiver<Result<Done, Refused>>, Refused> {
        let (reply, answer) = oneshot::channel();
        match self.0.try_send(ControlRequest { command, reply }) {
            Ok(()) => Ok(answer),
            Err(TrySendError::Full(_)) => Err(Refused::Busy),
            Err(TrySendError::Disconnected(_)) => Err(Refused::Stopping),
        }
    }
}
