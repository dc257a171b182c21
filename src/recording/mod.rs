//! MCAP recording: raw records and per-cycle results written to, and read back from, MCAP
//! files.
//!
//! - [`codec`] is the sans-IO part: topics, schemas and the payload of every message; [`proto`]
//!   is its protobuf half, the raw topics' messages and their descriptor.
//! - [`writer`] is the [`Recorder`]: chunked, zstd-compressed files that are flushed at least
//!   once a second of record time and rotated by size and by duration.
//! - [`reader`] reads one file or a campaign of files in the order they were written, which
//!   is the order the core processed the records.
//! - [`recover()`] rewrites what can be read from a broken file into a complete, indexed one.
//!
//! The recorder does no threading and reads no clock: every timestamp comes from the
//! records. The caller runs it on its own thread and calls [`Recorder::finish`] itself, since
//! the `mcap` crate's writer swallows errors when it is dropped unfinished.

pub mod codec;
pub mod proto;
pub mod reader;
pub mod recover;
pub mod writer;

pub use codec::CodecError;
pub use reader::{Item, ReadError, Reader};
pub use recover::{recover, RecoverError, RecoverReport};
pub use writer::{Metadata, Recorder, RecorderOptions, RecordingError, RecordingSummary};
