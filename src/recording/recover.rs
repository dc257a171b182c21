//! Recovery of a broken recording: everything that can be read from it (see
//! [`super::reader`]: the complete chunks before a truncation, every chunk but the corrupt
//! ones) is written into a new, finished file with a summary section and indexes.
//!
//! Messages are copied as stored (payload, `sequence`, `log_time`, `publish_time`), in file
//! order, together with the metadata records and attachments. Since the payloads are not
//! re-encoded, the output declares the channels of the input's raw format (see
//! [`super::codec`]): a file of raw format 1 is recovered as a file of raw format 1.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use thiserror::Error;

use super::codec;
use super::reader::{RawItem, RawReader, ReadError};
use super::writer::{McapFile, Metadata, RecorderOptions, RecordingError};

/// What [`recover`] found and wrote.
#[derive(Debug, Default)]
pub struct RecoverReport {
    pub input: PathBuf,
    /// Size of the damaged input (bytes).
    pub input_bytes: u64,
    pub output: PathBuf,
    /// Messages copied.
    pub messages: u64,
    /// Messages copied, by topic.
    pub messages_by_topic: BTreeMap<String, u64>,
    pub metadata_records: u64,
    pub attachments: u64,
    /// Messages on topics that are not a recording's (not copied).
    pub skipped_unknown_topic: u64,
    /// Messages whose channel's encoding is not that of the input's raw format (not copied).
    pub skipped_other_encoding: u64,
    /// What could not be read from the input (truncation, corrupt chunks, ...).
    pub read_errors: Vec<ReadError>,
    /// Size of the recovered file (bytes).
    pub bytes: u64,
}

/// Why recovery failed: only the output can make it fail; a broken input is what it is for.
#[derive(Debug, Error)]
pub enum RecoverError {
    #[error("{input}: cannot be opened: {source}")]
    Input {
        input: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("writing the recovered file: {0}")]
    Output(#[from] RecordingError),
}

/// Writes to `output` (which must not exist) a complete, indexed MCAP file of everything that
/// can be read from `input`.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, RecoverError> {
    // An input that cannot even be opened leaves nothing to recover.
    let input_bytes = match std::fs::File::open(input).and_then(|f| f.metadata()) {
        Ok(m) => m.len(),
        Err(source) => {
            return Err(RecoverError::Input {
                input: input.to_owned(),
                source,
            })
        }
    };
    let topics = input_topics(input);
    let mut out = McapFile::create_with(
        output,
        &RecorderOptions::default(),
        &Metadata::default(),
        topics,
    )?;
    let mut report = RecoverReport {
        input: input.to_owned(),
        input_bytes,
        output: output.to_owned(),
        ..RecoverReport::default()
    };
    for item in RawReader::new([input]) {
        match item {
            Ok(RawItem::Message(m)) => match codec::topic_index(&m.topic) {
                Some(index) if m.message_encoding != topics[index].message_encoding => {
                    report.skipped_other_encoding += 1
                }
                Some(index) => {
                    out.write(index, m.sequence, m.log_time, m.publish_time, &m.data)?;
                    report.messages += 1;
                    *report.messages_by_topic.entry(m.topic).or_default() += 1;
                }
                None => report.skipped_unknown_topic += 1,
            },
            Ok(RawItem::Metadata { name, entries }) => {
                out.write_metadata(&name, &entries)?;
                report.metadata_records += 1;
            }
            Ok(RawItem::Attachment {
                name,
                media_type,
                log_time,
                data,
            }) => {
                out.attach(log_time, &name, &media_type, &data)?;
                report.attachments += 1;
            }
            Err(e) => report.read_errors.push(e),
        }
    }
    report.bytes = out.finish()?.bytes;
    Ok(report)
}

/// The topics of the input's raw format: that of its first raw message (raw format 2 when it
/// has none, or none can be read). Only the start of the file is read.
fn input_topics(input: &Path) -> &'static [codec::TopicSpec; codec::TOPICS.len()] {
    for item in RawReader::new([input]) {
        if let Ok(RawItem::Message(m)) = item {
            if m.topic.starts_with("/raw/") && codec::topic_index(&m.topic).is_some() {
                return if m.message_encoding == codec::PROTOBUF_ENCODING {
                    &codec::TOPICS
                } else {
                    &codec::TOPICS_V1
                };
            }
        }
    }
    &codec::TOPICS
}

/// The report as a person reads it: what was copied, by topic, and where and why the input
/// could not be read.
impl fmt::Display for RecoverReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "recovered {} ({} bytes) into {} ({} bytes):",
            self.input.display(),
            self.input_bytes,
            self.output.display(),
            self.bytes
        )?;
        writeln!(f, "  {} messages", self.messages)?;
        for (topic, n) in &self.messages_by_topic {
            writeln!(f, "    {n:>10}  {topic}")?;
        }
        writeln!(
            f,
            "  {} metadata records, {} attachments",
            self.metadata_records, self.attachments
        )?;
        if self.skipped_unknown_topic > 0 {
            writeln!(
                f,
                "  {} messages on topics that are not a recording's: not copied",
                self.skipped_unknown_topic
            )?;
        }
        if self.skipped_other_encoding > 0 {
            writeln!(
                f,
                "  {} messages in another encoding than the file's first raw message: not copied",
                self.skipped_other_encoding
            )?;
        }
        if self.read_errors.is_empty() {
            return writeln!(f, "  the input was read to its end without an error");
        }
        for e in &self.read_errors {
            match e {
                ReadError::Truncated { offset, .. } => writeln!(
                    f,
                    "  the input is cut at byte {offset} of {}: everything before it is in the output, the {} bytes after it are lost",
                    self.input_bytes,
                    self.input_bytes.saturating_sub(*offset)
                )?,
                ReadError::CorruptChunk { offset, reason, .. } => {
                    writeln!(f, "  the chunk at byte {offset} is corrupt and was skipped: {reason}")?
                }
                other => writeln!(f, "  {other}")?,
            }
        }
        Ok(())
    }
}
