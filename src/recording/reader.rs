//! Reads recordings back in file order: the order the records were written, which is the
//! order the core processed them (not sorted by `log_time`).
//!
//! [`Reader`] takes one file or the files of a campaign in order and yields [`Item`]s; every
//! problem is an `Err` item, after which the reading goes on where the format allows:
//!
//! - A truncated file (a killed writer) yields every message of every complete chunk, then
//!   [`ReadError::Truncated`] with the byte offset where the incomplete record starts, and the
//!   reading continues with the next file.
//! - A chunk whose CRC or zstd stream is bad is skipped whole ([`ReadError::CorruptChunk`]
//!   with its offset); the chunks after it are read as usual. Since the schemas and channels
//!   stand in the first chunk of a file, its loss makes that file's messages unreadable: each
//!   unknown channel is reported once ([`ReadError::UnknownChannel`]) and its messages are
//!   skipped (`recover` cannot bring them back either).
//! - A message whose payload does not decode is reported ([`ReadError::Decode`]) and skipped.
//!
//! The reading streams: the file is read in pieces of at most 1 MiB, and at most one chunk
//! (compressed and decompressed) is held in memory at a time. The summary section is not
//! needed and not read, so an unfinished file reads like a finished one up to its end.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fs::File;
use std::io::{self, Read};
use std::path::{Path, PathBuf};

use mcap::records::op;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use thiserror::Error;

use super::codec::{self, CodecError, Decoded};
use crate::record::Record;
use crate::result::CycleResult;

/// The largest uncompressed chunk the reader accepts (bytes); a larger size in a chunk header
/// is taken as corruption rather than allocated.
const MAX_CHUNK_BYTES: u64 = 1 << 30;
/// The most the reader reads from a file at once (bytes).
const READ_PIECE: usize = 1 << 20;

/// One item of a recording.
#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// A raw record with its sequence number.
    Raw { seq: u64, record: Record },
    /// A per-cycle result (boxed: it is much larger than a raw record's item).
    Result(Box<CycleResult>),
    /// A processed cycle trace of one cylinder.
    Trace(Box<crate::result::ProcessedTrace>),
    /// An operating point (`/results/operating_point`).
    Point(Box<crate::result::OperatingPoint>),
    /// A metadata record (`config`, `engine_geometry`, ...; see `writer::Metadata`).
    Metadata {
        name: String,
        entries: BTreeMap<String, String>,
    },
    /// An attached file.
    Attachment {
        name: String,
        media_type: String,
        data: Vec<u8>,
    },
}

/// What went wrong while reading. Every variant names the file and, where there is one, the
/// byte offset of the record concerned.
#[derive(Debug, Error)]
pub enum ReadError {
    #[error("{path}: cannot open: {source}")]
    Open {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}: read error at byte {offset}: {source}")]
    Io {
        path: PathBuf,
        offset: u64,
        #[source]
        source: io::Error,
    },
    #[error("{path}: truncated: the records end at byte {offset} without the file's end (was the writer killed? `frictiond recover` writes an indexed file of the rest)")]
    Truncated { path: PathBuf, offset: u64 },
    #[error("{path}: chunk at byte {offset} is corrupt and was skipped: {reason}")]
    CorruptChunk {
        path: PathBuf,
        offset: u64,
        reason: String,
    },
    #[error("{path}: not a readable MCAP file at byte {offset}: {reason}")]
    Malformed {
        path: PathBuf,
        offset: u64,
        reason: String,
    },
    #[error("{path}: message in the record at byte {offset} refers to channel {channel_id}, which the file does not define (before it); its messages are skipped")]
    UnknownChannel {
        path: PathBuf,
        offset: u64,
        channel_id: u16,
    },
    #[error("{path}: message on {topic} in the record at byte {offset}: {source}")]
    Decode {
        path: PathBuf,
        offset: u64,
        topic: String,
        #[source]
        source: CodecError,
    },
}

/// A message as stored, before its payload is decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct RawMessage {
    pub topic: String,
    pub message_encoding: String,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
    /// Byte offset of the top-level record (chunk or message) that held it.
    pub offset: u64,
}

/// One item of a recording before decoding.
#[derive(Debug, Clone, PartialEq)]
pub enum RawItem {
    Message(RawMessage),
    Metadata {
        name: String,
        entries: BTreeMap<String, String>,
    },
    Attachment {
        name: String,
        media_type: String,
        log_time: u64,
        data: Vec<u8>,
    },
}

#[derive(Clone)]
struct ChannelInfo {
    topic: String,
    message_encoding: String,
}

/// The state of one file besides its byte reader.
struct FileState {
    path: PathBuf,
    /// Byte offset of the next top-level record.
    offset: u64,
    channels: HashMap<u16, ChannelInfo>,
    unknown_reported: Vec<u16>,
    after_data_end: bool,
    out: VecDeque<Result<RawItem, ReadError>>,
}

struct OpenFile {
    file: File,
    reader: LinearReader,
    state: FileState,
    /// The file has ended (cleanly or not); what it queued is still handed out.
    ended: bool,
}

/// Reads the messages, metadata and attachments of files in order, undecoded.
pub struct RawReader {
    paths: VecDeque<PathBuf>,
    current: Option<OpenFile>,
}

impl RawReader {
    /// Reads `paths` one after the other.
    pub fn new<P: AsRef<Path>>(paths: impl IntoIterator<Item = P>) -> RawReader {
        RawReader {
            paths: paths.into_iter().map(|p| p.as_ref().to_owned()).collect(),
            current: None,
        }
    }
}

impl Iterator for RawReader {
    type Item = Result<RawItem, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            let Some(open) = self.current.as_mut() else {
                let path = self.paths.pop_front()?;
                match File::open(&path) {
                    Ok(file) => {
                        self.current = Some(OpenFile {
                            file,
                            reader: LinearReader::new_with_options(
                                LinearReaderOptions::default().with_emit_chunks(true),
                            ),
                            state: FileState {
                                path,
                                // The records start after the 8 magic bytes.
                                offset: 8,
                                channels: HashMap::new(),
                                unknown_reported: Vec::new(),
                                after_data_end: false,
                                out: VecDeque::new(),
                            },
                            ended: false,
                        });
                        continue;
                    }
                    Err(source) => return Some(Err(ReadError::Open { path, source })),
                }
            };
            if let Some(item) = open.state.out.pop_front() {
                return Some(item);
            }
            if open.ended {
                // The file is done and what it queued has been handed out.
                self.current = None;
            } else if !step(open) {
                open.ended = true;
            }
        }
    }
}

/// Advances one file by one event; false when the file has ended (cleanly or not).
fn step(open: &mut OpenFile) -> bool {
    let st = &mut open.state;
    match open.reader.next_event() {
        None => false,
        Some(Ok(LinearReadEvent::ReadRequest(need))) => {
            let buf = open.reader.insert(need.clamp(1, READ_PIECE));
            match open.file.read(buf) {
                Ok(n) => {
                    open.reader.notify_read(n);
                    true
                }
                // Nothing was read; the reader asks again on the next step.
                Err(e) if e.kind() == io::ErrorKind::Interrupted => true,
                Err(source) => {
                    st.out.push_back(Err(ReadError::Io {
                        path: st.path.clone(),
                        offset: st.offset,
                        source,
                    }));
                    false
                }
            }
        }
        Some(Ok(LinearReadEvent::Record { opcode, data })) => {
            let len = data.len() as u64;
            handle_record(st, opcode, data);
            st.offset += 9 + len;
            true
        }
        Some(Err(mcap::McapError::UnexpectedEof)) => {
            st.out.push_back(Err(ReadError::Truncated {
                path: st.path.clone(),
                offset: st.offset,
            }));
            false
        }
        Some(Err(e)) => {
            st.out.push_back(Err(ReadError::Malformed {
                path: st.path.clone(),
                offset: st.offset,
                reason: e.to_string(),
            }));
            false
        }
    }
}

fn handle_record(st: &mut FileState, opcode: u8, data: &[u8]) {
    if st.after_data_end {
        // The summary section repeats what the data section had; it is not needed.
        return;
    }
    let offset = st.offset;
    let record = match mcap::parse_record(opcode, data) {
        Ok(r) => r,
        Err(e) => {
            let reason = e.to_string();
            let err = if opcode == op::CHUNK {
                ReadError::CorruptChunk {
                    path: st.path.clone(),
                    offset,
                    reason,
                }
            } else {
                ReadError::Malformed {
                    path: st.path.clone(),
                    offset,
                    reason,
                }
            };
            st.out.push_back(Err(err));
            return;
        }
    };
    match record {
        mcap::records::Record::Chunk { header, data } => {
            if header.uncompressed_size > MAX_CHUNK_BYTES {
                st.out.push_back(Err(ReadError::CorruptChunk {
                    path: st.path.clone(),
                    offset,
                    reason: format!(
                        "uncompressed size {} bytes, expected at most {MAX_CHUNK_BYTES}",
                        header.uncompressed_size
                    ),
                }));
                return;
            }
            // The chunk is read whole before any of it is handed out, so that a chunk with a
            // bad CRC or zstd stream contributes nothing.
            let mut channels = Vec::new();
            let mut items = Vec::new();
            let corrupt = |st: &mut FileState, e: mcap::McapError| {
                st.out.push_back(Err(ReadError::CorruptChunk {
                    path: st.path.clone(),
                    offset,
                    reason: e.to_string(),
                }));
            };
            let reader = match mcap::read::ChunkReader::new(header, &data) {
                Ok(r) => r,
                Err(e) => return corrupt(st, e),
            };
            for r in reader {
                match r {
                    Ok(mcap::records::Record::Channel(c)) => channels.push(c),
                    Ok(mcap::records::Record::Message { header, data }) => {
                        items.push((header, data.into_owned()))
                    }
                    Ok(_) => {}
                    Err(e) => return corrupt(st, e),
                }
            }
            for c in channels {
                add_channel(st, c);
            }
            for (header, data) in items {
                push_message(st, header, data);
            }
        }
        mcap::records::Record::Channel(c) => add_channel(st, c),
        mcap::records::Record::Message { header, data } => {
            push_message(st, header, data.into_owned())
        }
        mcap::records::Record::Metadata(m) => st.out.push_back(Ok(RawItem::Metadata {
            name: m.name,
            entries: m.metadata,
        })),
        mcap::records::Record::Attachment { header, data, .. } => {
            st.out.push_back(Ok(RawItem::Attachment {
                name: header.name,
                media_type: header.media_type,
                log_time: header.log_time,
                data: data.into_owned(),
            }))
        }
        mcap::records::Record::DataEnd(_) => st.after_data_end = true,
        _ => {}
    }
}

fn add_channel(st: &mut FileState, c: mcap::records::Channel) {
    st.channels.insert(
        c.id,
        ChannelInfo {
            topic: c.topic,
            message_encoding: c.message_encoding,
        },
    );
}

fn push_message(st: &mut FileState, header: mcap::records::MessageHeader, data: Vec<u8>) {
    let Some(channel) = st.channels.get(&header.channel_id) else {
        if !st.unknown_reported.contains(&header.channel_id) {
            st.unknown_reported.push(header.channel_id);
            st.out.push_back(Err(ReadError::UnknownChannel {
                path: st.path.clone(),
                offset: st.offset,
                channel_id: header.channel_id,
            }));
        }
        return;
    };
    st.out.push_back(Ok(RawItem::Message(RawMessage {
        topic: channel.topic.clone(),
        message_encoding: channel.message_encoding.clone(),
        sequence: header.sequence,
        log_time: header.log_time,
        publish_time: header.publish_time,
        data,
        offset: st.offset,
    })));
}

/// Reads one file or the files of a campaign in order, decoding every message.
pub struct Reader {
    raw: RawReader,
    current_path: PathBuf,
}

impl Reader {
    /// Reads `paths` one after the other (a campaign: `PREFIX-0001.mcap`, `-0002`, ...).
    pub fn new<P: AsRef<Path>>(paths: impl IntoIterator<Item = P>) -> Reader {
        Reader {
            raw: RawReader::new(paths),
            current_path: PathBuf::new(),
        }
    }

    /// Reads one file.
    pub fn open(path: &Path) -> Reader {
        Reader::new([path])
    }

    /// Every item and every error of `paths`, collected.
    pub fn read_all<P: AsRef<Path>>(
        paths: impl IntoIterator<Item = P>,
    ) -> (Vec<Item>, Vec<ReadError>) {
        let mut items = Vec::new();
        let mut errors = Vec::new();
        for r in Reader::new(paths) {
            match r {
                Ok(i) => items.push(i),
                Err(e) => errors.push(e),
            }
        }
        (items, errors)
    }
}

impl Iterator for Reader {
    type Item = Result<Item, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        let raw = match self.raw.next()? {
            Ok(r) => r,
            Err(e) => return Some(Err(e)),
        };
        if let Some(open) = &self.raw.current {
            if open.state.path != self.current_path {
                self.current_path = open.state.path.clone();
            }
        }
        Some(match raw {
            RawItem::Message(m) => match codec::decode_message(&m.topic, &m.data) {
                Ok(Decoded::Raw { seq, record }) => Ok(Item::Raw { seq, record }),
                Ok(Decoded::Result(r)) => Ok(Item::Result(r)),
                Ok(Decoded::Trace(t)) => Ok(Item::Trace(t)),
                Ok(Decoded::Point(p)) => Ok(Item::Point(p)),
                Err(source) => Err(ReadError::Decode {
                    path: self.current_path.clone(),
                    offset: m.offset,
                    topic: m.topic,
                    source,
                }),
            },
            RawItem::Metadata { name, entries } => Ok(Item::Metadata { name, entries }),
            RawItem::Attachment {
                name,
                media_type,
                data,
                ..
            } => Ok(Item::Attachment {
                name,
                media_type,
                data,
            }),
        })
    }
}
