//! The [`Recorder`]: writes raw records and per-cycle results to a series of MCAP files.
//!
//! Files are `DIR/PREFIX-0001.mcap`, `DIR/PREFIX-0002.mcap`, ... Each one is self-contained:
//! its own header, schemas, channels, metadata records and attachments, and, once finished,
//! a summary section with chunk and message indexes. A record goes to exactly one file, in
//! the order of the calls, so the files concatenated in name order are the whole recording.
//!
//! Chunks are zstd-compressed and buffered in memory until they are closed (the `mcap`
//! writer's non-seeking mode), so a file on disk only ever holds whole chunks plus, at worst,
//! the start of one being written. A chunk is closed when it reaches
//! [`RecorderOptions::chunk_size_bytes`] uncompressed, on [`Recorder::flush`], and before a
//! message whose record time is [`RecorderOptions::flush_interval_ns`] (1 s) or more past the
//! oldest message of the open chunk. So after any write, every message at least one second
//! of record time older than that write has reached the operating system: a killed process
//! loses at most the last second. (A power loss can lose more: the recorder does not fsync
//! except when a file is finished.)
//!
//! Every closed chunk goes to the operating system at once (the buffer is flushed with it),
//! so at the start of each write everything written before is on disk in whole records. A
//! write error (a full disk) cuts the file: [`Recorder::abandon`] truncates it to where the
//! failed write began and closes it without another byte, so it ends with its last complete
//! chunk and holds none of the failed chunk's messages; it returns how many messages that
//! chunk had, so a caller that kept them can write them again into the next file without
//! duplicating any. [`Recorder::resume`] starts the next file; a file whose header cannot be
//! written is removed again, so retries leave no empty files.
//!
//! Record time is the record's own timestamp: the first edge of an encoder block, `t0_ns` of a
//! time-based sample block, `t_ns` of a scalar, CAN frame or event, and `t_end_ns` of a
//! result. An angle-clocked sample block takes the time of its first edge from the latest
//! encoder block (exact when the block starts at that block's first edge, as the simulator's
//! and the DAQ's blocks do; interpolated or extrapolated otherwise; the previous message's
//! time before any encoder block). MCAP's `log_time` and `publish_time` are that time
//! (negative times are written as 0; the payload keeps the exact value).

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use mcap::records::MessageHeader;
use thiserror::Error;

use super::codec::{self, TOPICS};
use crate::record::{Record, SampleClock};
use crate::result::CycleResult;

/// How a [`Recorder`] chunks, flushes and rotates.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderOptions {
    /// A new file is started before the next message once the current one has reached this
    /// size (bytes). A file ends at most one compressed chunk plus its summary past it.
    pub max_file_bytes: u64,
    /// A new file is started before a message whose record time is this far (ns) or more past
    /// the first message of the current file.
    pub max_file_duration_ns: i64,
    /// The longest stretch of record time (ns) a chunk may cover before it is closed.
    pub flush_interval_ns: i64,
    /// Uncompressed chunk size (bytes) at which a chunk is closed regardless of time.
    pub chunk_size_bytes: u64,
    /// zstd level (0 is zstd's default, 3). The default, 1, keeps a recording thread above 20 M
    /// samples/s on this class of machine at about 73 % of the raw size (level 3: 59 %, 15 to 19 M
    /// samples/s).
    pub zstd_level: u32,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            max_file_bytes: 1 << 30,
            max_file_duration_ns: 3600 * 1_000_000_000,
            flush_interval_ns: 1_000_000_000,
            chunk_size_bytes: 4 << 20,
            zstd_level: 1,
        }
    }
}

/// Metadata records written at the start of every file: name → key/value map.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Metadata {
    pub records: BTreeMap<String, BTreeMap<String, String>>,
}

impl Metadata {
    /// The metadata every recording carries: `frictiond`, the software version and the raw
    /// format ([`codec::RAW_FORMAT`]; files of raw format 1 have `encoder_format_version` and
    /// `samples_format_version` instead). The caller adds what the recording was made with
    /// (the config layer: `config`, `engine_geometry`, `tdc_calibration`).
    pub fn with_versions() -> Metadata {
        let mut m = Metadata::default();
        m.insert(
            "frictiond",
            [
                ("software_version", env!("CARGO_PKG_VERSION")),
                (codec::RAW_FORMAT_KEY, codec::RAW_FORMAT),
            ],
        );
        m
    }

    /// Adds (or replaces) one metadata record.
    pub fn insert<K: Into<String>, V: Into<String>>(
        &mut self,
        name: &str,
        entries: impl IntoIterator<Item = (K, V)>,
    ) {
        self.records.insert(
            name.to_string(),
            entries
                .into_iter()
                .map(|(k, v)| (k.into(), v.into()))
                .collect(),
        );
    }
}

/// The fields of a serde struct as key → JSON text.
pub fn json_fields<T: serde::Serialize>(value: &T) -> BTreeMap<String, String> {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::Object(map)) => {
            map.into_iter().map(|(k, v)| (k, v.to_string())).collect()
        }
        Ok(other) => [("value".to_string(), other.to_string())].into(),
        Err(e) => [("error".to_string(), e.to_string())].into(),
    }
}

/// Why recording failed. Every variant names the file.
#[derive(Debug, Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}: MCAP writer: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error("{dir}: more than 9999 files with prefix {prefix:?}")]
    TooManyFiles { dir: PathBuf, prefix: String },
    #[error("the recorder has already failed or finished; no more messages are accepted")]
    Closed,
}

/// What a finished recording consists of.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RecordingSummary {
    /// The files in order, each with its size (bytes) and message count.
    pub files: Vec<FileSummary>,
    /// Messages per topic over all files.
    pub messages_per_topic: BTreeMap<String, u64>,
    /// Total size of all files (bytes).
    pub bytes: u64,
    /// Files cut by a write error ([`Recorder::abandon`]): not indexed, readable up to their
    /// last complete chunk (`recover` indexes them).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub cut_files: Vec<PathBuf>,
}

/// One finished file.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FileSummary {
    pub path: PathBuf,
    pub bytes: u64,
    pub messages: u64,
}

/// The file under the buffer. After its first failed write (or once the file is abandoned) it
/// refuses every further write, so a cut file ends where the failure happened: the buffer and
/// the `mcap` writer's summary, which both try again when dropped, add nothing to it.
struct FileSink {
    file: Arc<File>,
    failed: Arc<AtomicBool>,
    /// Bytes the operating system has taken.
    on_disk: Arc<AtomicU64>,
}

impl Write for FileSink {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if self.failed.load(Ordering::Relaxed) {
            return Err(io::Error::other(
                "an earlier write to this recording file failed",
            ));
        }
        match (&*self.file).write(buf) {
            Ok(n) => {
                self.on_disk.fetch_add(n as u64, Ordering::Relaxed);
                Ok(n)
            }
            Err(e) => {
                self.failed.store(true, Ordering::Relaxed);
                Err(e)
            }
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        (&*self.file).flush()
    }
}

/// A `Write + Seek` over a buffered file that counts what it has written. The `mcap` writer in
/// its non-seeking mode only asks for the stream position, which this answers from the count
/// (without the flush a `BufWriter` would do); any real seek is refused.
struct CountingWriter {
    inner: BufWriter<FileSink>,
    written: Arc<AtomicU64>,
}

impl Write for CountingWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.written.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for CountingWriter {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        match pos {
            SeekFrom::Current(0) => Ok(self.written.load(Ordering::Relaxed)),
            _ => Err(io::Error::new(
                io::ErrorKind::Unsupported,
                "the recording writer does not seek",
            )),
        }
    }
}

/// One open MCAP file with the recording's schemas and channels registered.
pub(crate) struct McapFile {
    path: PathBuf,
    writer: mcap::Writer<CountingWriter>,
    written: Arc<AtomicU64>,
    failed: Arc<AtomicBool>,
    on_disk: Arc<AtomicU64>,
    file: Arc<File>,
    channels: [u16; TOPICS.len()],
    pub(crate) messages: [u64; TOPICS.len()],
}

impl McapFile {
    /// Creates `path` (never overwriting an existing file) and writes the header, schemas,
    /// channels and `metadata`.
    pub(crate) fn create(
        path: &Path,
        options: &RecorderOptions,
        metadata: &Metadata,
    ) -> Result<McapFile, RecordingError> {
        McapFile::create_with(path, options, metadata, &TOPICS)
    }

    /// Like [`McapFile::create`], with the channels of `topics` (in the order of [`TOPICS`]):
    /// `recover` copies the messages of a file of raw format 1 under that format's channels.
    pub(crate) fn create_with(
        path: &Path,
        options: &RecorderOptions,
        metadata: &Metadata,
        topics: &[codec::TopicSpec; TOPICS.len()],
    ) -> Result<McapFile, RecordingError> {
        let io_err = |source| RecordingError::Io {
            path: path.to_owned(),
            source,
        };
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(io_err)?;
        let written = Arc::new(AtomicU64::new(0));
        let failed = Arc::new(AtomicBool::new(false));
        let on_disk = Arc::new(AtomicU64::new(0));
        let file = Arc::new(file);
        let sink = CountingWriter {
            inner: BufWriter::with_capacity(
                1 << 16,
                FileSink {
                    file: file.clone(),
                    failed: failed.clone(),
                    on_disk: on_disk.clone(),
                },
            ),
            written: written.clone(),
        };
        let mcap_err = |source| RecordingError::Mcap {
            path: path.to_owned(),
            source,
        };
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(options.zstd_level)
            // No worker threads: the recorder runs on the caller's thread only.
            .compression_threads(0)
            .chunk_size(Some(options.chunk_size_bytes))
            .disable_seeking(true)
            .profile("")
            .library(concat!("frictiond ", env!("CARGO_PKG_VERSION")))
            .create(sink)
            .map_err(mcap_err)?;
        let mut channels = [0u16; TOPICS.len()];
        for (slot, spec) in channels.iter_mut().zip(topics.iter()) {
            let schema = writer
                .add_schema(
                    spec.schema_name,
                    spec.schema_encoding,
                    spec.schema_data.bytes(),
                )
                .map_err(mcap_err)?;
            *slot = writer
                .add_channel(schema, spec.topic, spec.message_encoding, &BTreeMap::new())
                .map_err(mcap_err)?;
        }
        // The schemas and channels get a chunk of their own, closed before anything else.
        writer.flush().map_err(mcap_err)?;
        for (name, entries) in &metadata.records {
            writer
                .write_metadata(&mcap::records::Metadata {
                    name: name.clone(),
                    metadata: entries.clone(),
                })
                .map_err(mcap_err)?;
        }
        Ok(McapFile {
            path: path.to_owned(),
            writer,
            written,
            failed,
            on_disk,
            file,
            channels,
            messages: [0; TOPICS.len()],
        })
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordingError {
        RecordingError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    /// Bytes handed to the operating system or the file buffer so far.
    pub(crate) fn bytes(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    pub(crate) fn message_count(&self) -> u64 {
        self.messages.iter().sum()
    }

    /// Writes one message on topic number `topic` (an index into [`TOPICS`]).
    pub(crate) fn write(
        &mut self,
        topic: usize,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let header = MessageHeader {
            channel_id: self.channels[topic],
            sequence,
            log_time,
            publish_time,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.mcap_err(e))?;
        self.messages[topic] += 1;
        Ok(())
    }

    pub(crate) fn attach(
        &mut self,
        log_time: u64,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        self.writer
            .attach(&mcap::Attachment {
                log_time,
                create_time: log_time,
                name: name.to_string(),
                media_type: media_type.to_string(),
                data: std::borrow::Cow::Borrowed(data),
            })
            .map_err(|e| self.mcap_err(e))
    }

    pub(crate) fn write_metadata(
        &mut self,
        name: &str,
        entries: &BTreeMap<String, String>,
    ) -> Result<(), RecordingError> {
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.to_string(),
                metadata: entries.clone(),
            })
            .map_err(|e| self.mcap_err(e))
    }

    /// Closes the open chunk and hands everything to the operating system.
    pub(crate) fn flush(&mut self) -> Result<(), RecordingError> {
        self.writer.flush().map_err(|e| self.mcap_err(e))
    }

    /// Closes the file without writing another byte (after a write error), truncated to
    /// `keep_bytes` if the operating system took more (the start of a failed chunk). Returns
    /// its path.
    pub(crate) fn abandon(self, keep_bytes: u64) -> PathBuf {
        self.failed.store(true, Ordering::Relaxed);
        if self.on_disk.load(Ordering::Relaxed) > keep_bytes {
            if let Err(e) = self.file.set_len(keep_bytes) {
                tracing::warn!(path = %self.path.display(), error = %e, "a cut recording file could not be truncated");
            }
        }
        self.path.clone()
    }

    /// Writes the summary and footer, flushes and syncs the file; returns its summary.
    pub(crate) fn finish(mut self) -> Result<FileSummary, RecordingError> {
        self.writer.finish().map_err(|e| self.mcap_err(e))?;
        let messages = self.message_count();
        let path = self.path.clone();
        let sink = self.writer.into_inner();
        let file = sink.inner.into_inner().map_err(|e| RecordingError::Io {
            path: path.clone(),
            source: e.into_error(),
        })?;
        file.file.sync_all().map_err(|source| RecordingError::Io {
            path: path.clone(),
            source,
        })?;
        Ok(FileSummary {
            path,
            bytes: sink.written.load(Ordering::Relaxed),
            messages,
        })
    }
}

/// The record time of every message of a recording, as the [`Recorder`] stamps it (module
/// docs): the recorder and the live Foxglove server (`sinks::foxglove`) share it, so a message
/// has the same time in both.
#[derive(Debug, Clone, Copy, Default)]
pub struct MessageClock {
    edges: EdgeClock,
    last_ns: i64,
}

impl MessageClock {
    /// The record time of a raw record, noted as the latest message's (and an encoder block's
    /// edge times are kept for the angle-clocked sample blocks that follow).
    pub fn raw(&mut self, record: &Record) -> i64 {
        let t_ns = self.raw_time(record);
        self.note(t_ns)
    }

    /// [`MessageClock::raw`] without noting the time as the latest (the recorder notes it
    /// only after a rotation, whose attachments take the previous message's time).
    fn raw_time(&mut self, record: &Record) -> i64 {
        self.own_time(record).unwrap_or(self.last_ns)
    }

    /// The record's own time, if it tells one: an angle-clocked sample block whose edges no
    /// encoder block has timed yet (a recording started between the two) does not.
    fn own_time(&mut self, record: &Record) -> Option<i64> {
        let t_ns = match record {
            Record::Samples(b) => match b.clock {
                SampleClock::Angle { first_edge } => self.edges.time_of(first_edge),
                SampleClock::Time { t0_ns, .. } => Some(t0_ns),
            },
            other => other.start_ns(),
        };
        if let Record::Encoder(b) = record {
            if let (Some(&t0), Some(&t1)) = (b.t_ns.first(), b.t_ns.last()) {
                let last = b.first_edge.saturating_add(b.t_ns.len() as u64 - 1);
                self.edges.span = Some((b.first_edge, t0, last, t1));
            }
        }
        t_ns
    }

    /// Notes a message of record time `t_ns` (a result's or a trace's `t_end_ns`); returns it.
    pub fn note(&mut self, t_ns: i64) -> i64 {
        self.last_ns = t_ns;
        t_ns
    }

    /// The record time of the latest message (0 before any).
    pub fn last_ns(&self) -> i64 {
        self.last_ns
    }
}

/// MCAP's `log_time` and `publish_time` of a message of record time `t_ns` (negative times
/// are 0; the payload keeps the exact value).
pub fn log_time(t_ns: i64) -> u64 {
    t_ns.max(0) as u64
}

/// Maps encoder edge numbers to times from the latest encoder block.
#[derive(Debug, Clone, Copy, Default)]
struct EdgeClock {
    /// First and last edge of the latest non-empty block with their times.
    span: Option<(u64, i64, u64, i64)>,
}

impl EdgeClock {
    fn time_of(&self, edge: u64) -> Option<i64> {
        let (e0, t0, e1, t1) = self.span?;
        if e1 == e0 {
            return Some(t0);
        }
        let t = t0 as i128
            + (edge as i128 - e0 as i128) * (t1 as i128 - t0 as i128) / (e1 as i128 - e0 as i128);
        Some(t.clamp(i64::MIN as i128, i64::MAX as i128) as i64)
    }
}

/// Writes a recording: raw records in sequencer order, results, attachments.
pub struct Recorder {
    dir: PathBuf,
    prefix: String,
    options: RecorderOptions,
    metadata: Metadata,
    attachments: Vec<(String, String, Vec<u8>)>,
    file: Option<McapFile>,
    file_index: u32,
    done: Vec<FileSummary>,
    /// Files cut by a write error.
    cut: Vec<PathBuf>,
    /// Messages in the open chunk (not on disk yet).
    chunk_messages: u64,
    /// Bytes of the current file at the start of the write under way: all on disk, whole
    /// records; a failed write's file is truncated to it.
    safe_bytes: u64,
    messages_per_topic: [u64; TOPICS.len()],
    /// Record time of the first message of the current file.
    file_first_ns: Option<i64>,
    /// Oldest record time in the open chunk.
    chunk_min_ns: Option<i64>,
    clock: MessageClock,
    buf: Vec<u8>,
}

impl Recorder {
    /// Starts a recording in `dir` (created if missing) with its first file
    /// `PREFIX-0001.mcap`, or the first number not yet taken.
    pub fn create(
        dir: &Path,
        prefix: &str,
        options: &RecorderOptions,
        metadata: &Metadata,
    ) -> Result<Recorder, RecordingError> {
        std::fs::create_dir_all(dir).map_err(|source| RecordingError::Io {
            path: dir.to_owned(),
            source,
        })?;
        let mut r = Recorder {
            dir: dir.to_owned(),
            prefix: prefix.to_string(),
            options: options.clone(),
            metadata: metadata.clone(),
            attachments: Vec::new(),
            file: None,
            file_index: 0,
            done: Vec::new(),
            cut: Vec::new(),
            chunk_messages: 0,
            safe_bytes: 0,
            messages_per_topic: [0; TOPICS.len()],
            file_first_ns: None,
            chunk_min_ns: None,
            clock: MessageClock::default(),
            buf: Vec::new(),
        };
        r.open_next()?;
        Ok(r)
    }

    /// A recording meant to be the one file `path` (`import`, `replay --out`): its files are
    /// named after it (`STEM-0001.mcap`, ...) and [`Recorder::finish_as`] gives a recording
    /// that fits in one file the name `path`.
    pub fn create_at(
        path: &Path,
        options: &RecorderOptions,
        metadata: &Metadata,
    ) -> Result<Recorder, RecordingError> {
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let prefix = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "recording".into());
        Recorder::create(dir, &prefix, options, metadata)
    }

    /// Finishes a recording made with [`Recorder::create_at`]; returns the summary and the
    /// files, which are just `path` when one file sufficed.
    pub fn finish_as(
        self,
        path: &Path,
    ) -> Result<(RecordingSummary, Vec<PathBuf>), RecordingError> {
        let summary = self.finish()?;
        let files: Vec<PathBuf> = summary.files.iter().map(|f| f.path.clone()).collect();
        if let [only] = files.as_slice() {
            std::fs::rename(only, path).map_err(|source| RecordingError::Io {
                path: path.to_owned(),
                source,
            })?;
            return Ok((summary, vec![path.to_owned()]));
        }
        Ok((summary, files))
    }

    /// The folder of the recording.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The path of the file being written.
    pub fn current_path(&self) -> Option<&Path> {
        self.file.as_ref().map(|f| f.path.as_path())
    }

    /// The paths of the finished files so far.
    pub fn finished_files(&self) -> impl Iterator<Item = &Path> {
        self.done.iter().map(|f| f.path.as_path())
    }

    fn open_next(&mut self) -> Result<(), RecordingError> {
        loop {
            self.file_index += 1;
            if self.file_index > 9999 {
                return Err(RecordingError::TooManyFiles {
                    dir: self.dir.clone(),
                    prefix: self.prefix.clone(),
                });
            }
            let path = self
                .dir
                .join(format!("{}-{:04}.mcap", self.prefix, self.file_index));
            if path.exists() {
                continue;
            }
            let mut metadata = self.metadata.clone();
            metadata.insert(
                "recording_file",
                [
                    ("prefix", self.prefix.clone()),
                    ("file_index", self.file_index.to_string()),
                ],
            );
            let t = log_time(self.clock.last_ns());
            let opened = McapFile::create(&path, &self.options, &metadata).and_then(|mut file| {
                for (name, media_type, data) in &self.attachments {
                    file.attach(t, name, media_type, data)?;
                }
                // The header, metadata and attachments reach the disk now, so a file that
                // opens is readable and one that cannot be written is found out here.
                file.flush()?;
                Ok(file)
            });
            let file = match opened {
                Ok(file) => file,
                Err(e) => {
                    // Ours (created just now, never overwriting): remove it, so that a
                    // retry on a full disk leaves no empty or half-written files behind and
                    // takes the same number again.
                    let _ = std::fs::remove_file(&path);
                    self.file_index -= 1;
                    return Err(e);
                }
            };
            self.safe_bytes = file.bytes();
            self.file = Some(file);
            self.file_first_ns = None;
            self.chunk_min_ns = None;
            self.chunk_messages = 0;
            return Ok(());
        }
    }

    /// Finishes the current file and starts the next one.
    pub fn rotate(&mut self) -> Result<(), RecordingError> {
        self.finish_file()?;
        self.open_next()
    }

    /// Finishes the open file, if any. One that cannot be finished counts as cut and is
    /// truncated to its complete chunks (its open chunk's messages are then not in it:
    /// [`Recorder::abandon`] counts them).
    fn finish_file(&mut self) -> Result<(), RecordingError> {
        if let Some(file) = self.file.take() {
            let path = file.path.clone();
            let keep = file.bytes();
            let (file_handle, on_disk) = (file.file.clone(), file.on_disk.clone());
            match file.finish() {
                Ok(summary) => {
                    self.done.push(summary);
                    self.chunk_messages = 0;
                }
                Err(e) => {
                    if on_disk.load(Ordering::Relaxed) > keep {
                        let _ = file_handle.set_len(keep);
                    }
                    self.cut.push(path);
                    return Err(e);
                }
            }
        }
        Ok(())
    }

    /// Cuts the current file after a write error (module docs): it is truncated to its
    /// complete chunks, gets no more bytes, and counts as a cut file. Returns the number of
    /// messages written before the failed one that are not in any file (those of the failed
    /// chunk: the last ones written). Later writes fail with [`RecordingError::Closed`] until
    /// [`Recorder::resume`].
    pub fn abandon(&mut self) -> u64 {
        let lost = std::mem::take(&mut self.chunk_messages);
        if let Some(file) = self.file.take() {
            self.cut.push(file.abandon(self.safe_bytes));
        }
        self.chunk_min_ns = None;
        lost
    }

    /// Messages in the open chunk: written, not on disk yet (the last ones written).
    pub fn open_chunk_messages(&self) -> u64 {
        self.chunk_messages
    }

    /// Whether a file is open for writing (false after [`Recorder::abandon`]).
    pub fn is_open(&self) -> bool {
        self.file.is_some()
    }

    /// Starts the next file after [`Recorder::abandon`] (nothing to do if one is open). A
    /// file that cannot be started is removed again.
    pub fn resume(&mut self) -> Result<(), RecordingError> {
        if self.file.is_some() {
            return Ok(());
        }
        self.open_next()
    }

    /// Rotates and flushes as the options say before a message of record time `t_ns`. Only a
    /// message's own time starts a file's duration: a borrowed one (0 before anything was
    /// timed) would make the next timed message look hours later and cut the file at once.
    fn before_write(&mut self, t_ns: i64, timed: bool) -> Result<&mut McapFile, RecordingError> {
        let file = self.file.as_ref().ok_or(RecordingError::Closed)?;
        let too_big = file.bytes() >= self.options.max_file_bytes;
        let too_long = self
            .file_first_ns
            .is_some_and(|t0| t_ns.saturating_sub(t0) >= self.options.max_file_duration_ns);
        if file.message_count() > 0 && (too_big || too_long) {
            self.rotate()?;
        } else if self
            .chunk_min_ns
            .is_some_and(|t0| t_ns.saturating_sub(t0) >= self.options.flush_interval_ns)
        {
            self.flush()?;
        }
        if timed {
            self.file_first_ns.get_or_insert(t_ns);
        }
        self.chunk_min_ns = Some(self.chunk_min_ns.map_or(t_ns, |t| t.min(t_ns)));
        self.clock.note(t_ns);
        self.file.as_mut().ok_or(RecordingError::Closed)
    }

    /// Writes one raw record with its sequence number.
    pub fn write_raw(&mut self, seq: u64, record: &Record) -> Result<(), RecordingError> {
        let own = self.clock.own_time(record);
        let t_ns = own.unwrap_or(self.clock.last_ns());
        let mut buf = std::mem::take(&mut self.buf);
        codec::encode_into(seq, record, &mut buf);
        let index = codec::topic_index_of(record);
        let result = self.write_message(index, seq as u32, t_ns, own.is_some(), &buf);
        self.buf = buf;
        result
    }

    /// Writes one per-cycle result (record time `t_end_ns`).
    pub fn write_result(&mut self, result: &CycleResult) -> Result<(), RecordingError> {
        let data = codec::encode_result(result);
        self.write_message(
            codec::CYCLE_INDEX,
            result.cycle as u32,
            result.t_end_ns,
            true,
            &data,
        )
    }

    /// Writes one processed cycle trace (record time `t_end_ns`).
    pub fn write_trace(
        &mut self,
        trace: &crate::result::ProcessedTrace,
    ) -> Result<(), RecordingError> {
        let data = codec::encode_trace(trace);
        self.write_message(
            codec::TRACE_INDEX,
            trace.cycle as u32,
            trace.t_end_ns,
            true,
            &data,
        )
    }

    /// Writes one operating point (record time `t_end_ns`, its last cycle's).
    pub fn write_point(
        &mut self,
        point: &crate::result::OperatingPoint,
    ) -> Result<(), RecordingError> {
        let data = codec::encode_point(point);
        self.write_message(codec::POINT_INDEX, point.point, point.t_end_ns, true, &data)
    }

    /// Writes one message of record time `t_ns`; `timed` says whether the time is the
    /// message's own or only the latest known one.
    fn write_message(
        &mut self,
        index: usize,
        sequence: u32,
        t_ns: i64,
        timed: bool,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        if let Some(f) = &self.file {
            self.safe_bytes = f.bytes();
        }
        self.before_write(t_ns, timed)?;
        let file = self.file.as_mut().ok_or(RecordingError::Closed)?;
        self.safe_bytes = file.bytes();
        let t = log_time(t_ns);
        file.write(index, sequence, t, t, data)?;
        if file.bytes() != self.safe_bytes {
            // The `mcap` writer closed the chunk (at its size): it goes to disk now, so the
            // next write starts from whole records on disk.
            file.flush()?;
            self.chunk_messages = 0;
        } else {
            self.chunk_messages += 1;
        }
        self.messages_per_topic[index] += 1;
        Ok(())
    }

    /// Attaches a file (the config file, a DBC file) to the current file and to every later
    /// file of the recording, so each file stays self-contained.
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let t = log_time(self.clock.last_ns());
        let file = self.file.as_mut().ok_or(RecordingError::Closed)?;
        self.safe_bytes = file.bytes();
        file.attach(t, name, media_type, data)?;
        // On disk at once, like every record (module docs).
        file.flush()?;
        self.chunk_messages = 0;
        self.attachments
            .push((name.to_string(), media_type.to_string(), data.to_vec()));
        Ok(())
    }

    /// Closes the open chunk and hands everything written so far to the operating system.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        let file = self.file.as_mut().ok_or(RecordingError::Closed)?;
        self.safe_bytes = file.bytes();
        file.flush()?;
        self.chunk_min_ns = None;
        self.chunk_messages = 0;
        Ok(())
    }

    /// Finishes the last file (summary, indexes, footer) and reports the whole recording.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordingError> {
        self.finish_file()?;
        let files = std::mem::take(&mut self.done);
        Ok(RecordingSummary {
            cut_files: std::mem::take(&mut self.cut),
            bytes: files.iter().map(|f| f.bytes).sum(),
            messages_per_topic: TOPICS
                .iter()
                .zip(self.messages_per_topic)
                .map(|(t, n)| (t.topic.to_string(), n))
                .collect(),
            files,
        })
    }
}
