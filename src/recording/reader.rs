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
/// Longest record read whole (a chunk of at most [`MAX_CHUNK_BYTES`] compressed, with its
/// header, or an attachment).
const MAX_RECORD_BYTES: usize = (MAX_CHUNK_BYTES as usize) + (1 << 20);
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
    /// A message on a result topic (`/results/...`), left undecoded by a reader made with
    /// [`Reader::raw_only`].
    Undecoded { topic: String },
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
                                // The limit also keeps the crate's `9 + len` from overflowing
                                // on a corrupt length (a panic the fuzz target found).
                                LinearReaderOptions::default()
                                    .with_emit_chunks(true)
                                    .with_record_length_limit(MAX_RECORD_BYTES),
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
    // A bad chunk is a corrupt chunk (the reader goes on after it); anything else malformed.
    let fail = |st: &mut FileState, reason: String| {
        let path = st.path.clone();
        st.out.push_back(Err(if opcode == op::CHUNK {
            ReadError::CorruptChunk {
                path,
                offset,
                reason,
            }
        } else {
            ReadError::Malformed {
                path,
                offset,
                reason,
            }
        }));
    };
    if let Err(reason) = fields_fit(opcode, data) {
        return fail(st, reason);
    }
    if !USED.contains(&opcode) {
        return;
    }
    let record = match mcap::parse_record(opcode, data) {
        Ok(r) => r,
        Err(e) => return fail(st, e.to_string()),
    };
    match record {
        mcap::records::Record::Chunk { header, data } => {
            if header.uncompressed_size > MAX_CHUNK_BYTES {
                return fail(
                    st,
                    format!(
                        "uncompressed size {} bytes, expected at most {MAX_CHUNK_BYTES}",
                        header.uncompressed_size
                    ),
                );
            }
            // The chunk is read whole before any of it is handed out, so that a chunk with a
            // bad CRC or zstd stream contributes nothing.
            let mut channels = Vec::new();
            let mut items = Vec::new();
            let body = match chunk_records(&header, &data) {
                Ok(b) => b,
                Err(reason) => return fail(st, reason),
            };
            let mut at = 0;
            while at < body.len() {
                let (op, record) = match next_record(&body, &mut at) {
                    Ok(x) => x,
                    Err(reason) => return fail(st, reason),
                };
                if !USED.contains(&op) {
                    continue;
                }
                if let Err(reason) = fields_fit(op, record) {
                    return fail(st, reason);
                }
                match mcap::parse_record(op, record) {
                    Ok(mcap::records::Record::Channel(c)) => channels.push(c),
                    Ok(mcap::records::Record::Message { header, data }) => {
                        items.push((header, data.into_owned()))
                    }
                    Ok(_) => {}
                    Err(e) => return fail(st, e.to_string()),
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

/// The records the reader uses; the others (indexes, statistics, schemas, the summary) are
/// skipped without being parsed.
const USED: [u8; 6] = [
    op::CHANNEL,
    op::MESSAGE,
    op::CHUNK,
    op::METADATA,
    op::ATTACHMENT,
    op::DATA_END,
];

/// Checks that every length-prefixed field of a used record lies inside its body, before the
/// `mcap` crate parses it: the crate allocates what a string's or a map's length field says
/// (up to 4 GiB) before it reads (found by the `mcap_replay` fuzz target).
fn fields_fit(opcode: u8, body: &[u8]) -> Result<(), String> {
    // The layout of each record in the MCAP specification: H u16, I u32, Q u64, s string
    // (u32 length), m map (u32 byte length), B bytes (u64 length), r the rest.
    let shape = match opcode {
        op::CHANNEL => "HHssm",
        op::MESSAGE => "HIQQr",
        op::CHUNK => "QQQIsB",
        op::METADATA => "sm",
        op::ATTACHMENT => "QQssBI",
        op::DATA_END => "I",
        _ => return Ok(()),
    };
    let mut at = 0usize;
    let need = |at: usize, n: u64, what: char| -> Result<usize, String> {
        let end = (at as u64)
            .checked_add(n)
            .filter(|&e| e <= body.len() as u64);
        end.map(|e| e as usize).ok_or_else(|| {
            format!(
                "record {opcode:#04x}: field '{what}' at {at} needs {n} bytes, the record has {}",
                body.len()
            )
        })
    };
    let u32_at = |at: usize| u32::from_le_bytes(body[at..at + 4].try_into().expect("4 bytes"));
    for c in shape.chars() {
        at = match c {
            'H' => need(at, 2, c)?,
            'I' => need(at, 4, c)?,
            'Q' => need(at, 8, c)?,
            's' => {
                let len_end = need(at, 4, c)?;
                need(len_end, u32_at(at) as u64, c)?
            }
            'm' => {
                // A map is its byte length, then key and value strings within it.
                let len_end = need(at, 4, c)?;
                let end = need(len_end, u32_at(at) as u64, c)?;
                let mut e = len_end;
                while e < end {
                    for _ in 0..2 {
                        if e + 4 > end {
                            return Err(format!(
                                "record {opcode:#04x}: a map entry at {e} runs past the map's end {end}"
                            ));
                        }
                        let n = u32_at(e) as u64;
                        e = need(e + 4, n, c)?;
                        if e > end {
                            return Err(format!(
                                "record {opcode:#04x}: a map string ends at {e}, past the map's end {end}"
                            ));
                        }
                    }
                }
                end
            }
            'B' => {
                let len_end = need(at, 8, c)?;
                let n = u64::from_le_bytes(body[at..len_end].try_into().expect("8 bytes"));
                need(len_end, n, c)?
            }
            _ => body.len(),
        };
    }
    Ok(())
}

/// The records of a chunk, decompressed and checked against the chunk's CRC.
///
/// The `mcap` crate's own chunk reader reserves as much memory as a record's length field
/// says, so one corrupt length aborts the process (found by the `mcap_replay` fuzz target).
/// Here the output can never outgrow the chunk's stated uncompressed size (itself at most
/// [`MAX_CHUNK_BYTES`]), and grows only as data really decompresses.
fn chunk_records(header: &mcap::records::ChunkHeader, data: &[u8]) -> Result<Vec<u8>, String> {
    let limit = header.uncompressed_size;
    let mut out = Vec::new();
    match header.compression.as_str() {
        "" => {
            if data.len() as u64 != limit {
                return Err(format!(
                    "uncompressed chunk of {} bytes, its header says {limit}",
                    data.len()
                ));
            }
            out.extend_from_slice(data);
        }
        "zstd" => {
            let decoder = zstd::stream::read::Decoder::new(data).map_err(|e| e.to_string())?;
            decoder
                .take(limit + 1)
                .read_to_end(&mut out)
                .map_err(|e| format!("zstd: {e}"))?;
            if out.len() as u64 != limit {
                return Err(format!(
                    "chunk decompressed to {} bytes, its header says {limit}",
                    out.len()
                ));
            }
        }
        other => return Err(format!("compression {other:?}, expected \"zstd\" or none")),
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&out);
        if crc != header.uncompressed_crc {
            return Err(format!(
                "CRC {crc:#010x} of the data, its header says {:#010x}",
                header.uncompressed_crc
            ));
        }
    }
    Ok(out)
}

/// The next record in a chunk's data: its opcode and body; `at` moves past it.
fn next_record<'a>(body: &'a [u8], at: &mut usize) -> Result<(u8, &'a [u8]), String> {
    let rest = &body[*at..];
    if rest.len() < 9 {
        return Err(format!(
            "{} bytes left at {}, a record needs at least 9",
            rest.len(),
            *at
        ));
    }
    let op = rest[0];
    let len = u64::from_le_bytes(rest[1..9].try_into().expect("8 bytes"));
    if len > (rest.len() - 9) as u64 {
        return Err(format!(
            "record of {len} bytes at {}, only {} left in the chunk",
            *at,
            rest.len() - 9
        ));
    }
    let len = len as usize;
    *at += 9 + len;
    Ok((op, &rest[9..9 + len]))
}

/// Reads one file or the files of a campaign in order, decoding every message.
pub struct Reader {
    raw: RawReader,
    current_path: PathBuf,
    /// Whether the result topics are decoded, or handed out as [`Item::Undecoded`].
    decode_results: bool,
}

impl Reader {
    /// Reads `paths` one after the other (a campaign: `PREFIX-0001.mcap`, `-0002`, ...).
    pub fn new<P: AsRef<Path>>(paths: impl IntoIterator<Item = P>) -> Reader {
        Reader {
            raw: RawReader::new(paths),
            current_path: PathBuf::new(),
            decode_results: true,
        }
    }

    /// Reads `paths` like [`Reader::new`], but leaves the messages of the result topics
    /// undecoded: a replay computes its results anew, and the recorded ones (their traces
    /// above all) cost more to parse than the raw records.
    pub fn raw_only<P: AsRef<Path>>(paths: impl IntoIterator<Item = P>) -> Reader {
        Reader {
            decode_results: false,
            ..Reader::new(paths)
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
            RawItem::Message(m) if !self.decode_results && m.topic.starts_with("/results/") => {
                Ok(Item::Undecoded { topic: m.topic })
            }
            // The channel's encoding says the raw format: recordings of raw format 1 decode
            // as well as the protobuf of raw format 2.
            RawItem::Message(m) => {
                match codec::decode_message_as(&m.topic, &m.message_encoding, &m.data) {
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
                }
            }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_longer_than_its_chunk_is_refused_without_allocating() {
        let mut body = vec![op::MESSAGE];
        body.extend_from_slice(&u64::MAX.to_le_bytes());
        body.extend_from_slice(b"short");
        let mut at = 0;
        let e = next_record(&body, &mut at).unwrap_err();
        assert_eq!(
            e,
            format!(
                "record of {} bytes at 0, only 5 left in the chunk",
                u64::MAX
            )
        );
        let mut ok = vec![op::MESSAGE];
        ok.extend_from_slice(&3u64.to_le_bytes());
        ok.extend_from_slice(b"abc");
        let mut at = 0;
        assert_eq!(
            next_record(&ok, &mut at).unwrap(),
            (op::MESSAGE, &b"abc"[..])
        );
        assert_eq!(at, 12);
        assert!(next_record(&ok[..5], &mut 0).is_err());
    }

    #[test]
    fn a_chunk_that_decompresses_past_its_stated_size_is_corrupt() {
        let data = zstd::bulk::compress(&[7u8; 10_000], 1).unwrap();
        let header = mcap::records::ChunkHeader {
            message_start_time: 0,
            message_end_time: 0,
            uncompressed_size: 100,
            uncompressed_crc: 0,
            compression: "zstd".into(),
            compressed_size: data.len() as u64,
        };
        assert_eq!(
            chunk_records(&header, &data).unwrap_err(),
            "chunk decompressed to 101 bytes, its header says 100"
        );
    }
}
