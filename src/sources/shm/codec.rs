//! The byte layout of one shared-memory block: pure encode and decode, no I/O.
//!
//! See the parent module's documentation for the layout table.

use crate::record::{EncoderBlock, Record, SampleBlock, SampleClock};

use super::ShmError;

/// The four bytes every block starts with (`FRSB`, "frictiond shared block").
pub const MAGIC: [u8; 4] = *b"FRSB";
/// The block format version this build writes and accepts.
pub const FORMAT_VERSION: u16 = 1;
/// The size of [`BlockHeader`] in bytes.
pub const HEADER_LEN: usize = 64;

/// Stream kind: angle-clocked samples (one sample per encoder edge).
pub const KIND_ANGLE: u16 = 1;
/// Stream kind: time-based samples (equidistant in time).
pub const KIND_TIME: u16 = 2;
/// Stream kind: encoder edges (timestamps and marks).
pub const KIND_ENCODER: u16 = 3;

/// The fixed block header, exactly as it lies in shared memory (native little-endian).
///
/// The struct documents the layout and pins its size and offsets at compile time; the codec
/// reads and writes the fields byte by byte, so a block needs no particular alignment.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockHeader {
    /// [`MAGIC`].
    pub magic: [u8; 4],
    /// [`FORMAT_VERSION`].
    pub version: u16,
    /// [`KIND_ANGLE`], [`KIND_TIME`] or [`KIND_ENCODER`].
    pub kind: u16,
    /// The publisher's sequence number; it increases by one per block within a stream.
    pub seq: u64,
    /// The first edge (angle-clocked samples, encoder edges) or the first sample index
    /// (time-based samples; the record model does not carry it, so it is written as 0).
    pub first: u64,
    /// Time of the first sample (time-based), otherwise 0.
    pub t0_ns: i64,
    /// Sample interval (time-based), otherwise 0.
    pub dt_ns: i64,
    /// Number of channels (sample blocks); 0 for encoder blocks.
    pub channel_count: u32,
    /// Samples per channel (sample blocks) or number of edges (encoder blocks).
    pub samples_per_channel: u32,
    /// Length of the whole block in bytes, header included.
    pub total_len: u32,
    /// Written as 0, ignored on receipt.
    pub reserved: [u8; 12],
}

const _: () = assert!(core::mem::size_of::<BlockHeader>() == HEADER_LEN);
const _: () = assert!(core::mem::offset_of!(BlockHeader, seq) == 8);
const _: () = assert!(core::mem::offset_of!(BlockHeader, first) == 16);
const _: () = assert!(core::mem::offset_of!(BlockHeader, t0_ns) == 24);
const _: () = assert!(core::mem::offset_of!(BlockHeader, dt_ns) == 32);
const _: () = assert!(core::mem::offset_of!(BlockHeader, channel_count) == 40);
const _: () = assert!(core::mem::offset_of!(BlockHeader, samples_per_channel) == 44);
const _: () = assert!(core::mem::offset_of!(BlockHeader, total_len) == 48);

/// Bytes taken by the channel ids of `channels` channels, padded to a multiple of four so the
/// samples that follow are 4-byte aligned.
fn channel_ids_len(channels: u64) -> u64 {
    (channels * 2).div_ceil(4) * 4
}

/// The length of a sample block with these counts, or `None` when it overflows.
fn sample_block_len(channels: u64, spc: u64) -> Option<u64> {
    let data = channels.checked_mul(spc)?.checked_mul(4)?;
    (HEADER_LEN as u64)
        .checked_add(channel_ids_len(channels))?
        .checked_add(data)
}

/// The length of an encoder block with `edges` edges, or `None` when it overflows.
fn encoder_block_len(edges: u64) -> Option<u64> {
    (HEADER_LEN as u64).checked_add(edges.checked_mul(9)?)
}

/// Converts a count to the header's `u32`, or reports it as too large.
fn to_u32(what: &'static str, value: usize) -> Result<u32, ShmError> {
    u32::try_from(value).map_err(|_| ShmError::TooLarge {
        what,
        max: u32::MAX as u64,
        actual: value as u64,
    })
}

/// The header a record is written with and the encoded block length.
fn plan(record: &Record, seq_override: Option<u64>) -> Result<(BlockHeader, usize), ShmError> {
    let mut h = BlockHeader {
        magic: MAGIC,
        version: FORMAT_VERSION,
        kind: 0,
        seq: 0,
        first: 0,
        t0_ns: 0,
        dt_ns: 0,
        channel_count: 0,
        samples_per_channel: 0,
        total_len: 0,
        reserved: [0; 12],
    };
    let len = match record {
        Record::Samples(b) => {
            let expected = b.channels.len().checked_mul(b.samples_per_channel);
            if expected != Some(b.data.len()) {
                return Err(ShmError::DataLength {
                    expected: expected.unwrap_or(usize::MAX),
                    actual: b.data.len(),
                });
            }
            h.seq = seq_override.unwrap_or(b.seq);
            match b.clock {
                SampleClock::Angle { first_edge } => {
                    h.kind = KIND_ANGLE;
                    h.first = first_edge;
                }
                SampleClock::Time { t0_ns, dt_ns } => {
                    h.kind = KIND_TIME;
                    h.t0_ns = t0_ns;
                    h.dt_ns = dt_ns;
                }
            }
            h.channel_count = to_u32("channel count", b.channels.len())?;
            h.samples_per_channel = to_u32("samples per channel", b.samples_per_channel)?;
            sample_block_len(u64::from(h.channel_count), u64::from(h.samples_per_channel))
        }
        Record::Encoder(e) => {
            if e.t_ns.len() != e.marks.len() {
                return Err(ShmError::DataLength {
                    expected: e.t_ns.len(),
                    actual: e.marks.len(),
                });
            }
            h.kind = KIND_ENCODER;
            h.seq = seq_override.unwrap_or(0);
            h.first = e.first_edge;
            h.samples_per_channel = to_u32("edge count", e.t_ns.len())?;
            encoder_block_len(u64::from(h.samples_per_channel))
        }
        other => {
            return Err(ShmError::Unsupported {
                kind: record_kind_name(other),
            })
        }
    };
    let len = len.unwrap_or(u64::MAX);
    h.total_len = u32::try_from(len).map_err(|_| ShmError::TooLarge {
        what: "block length",
        max: u32::MAX as u64,
        actual: len,
    })?;
    Ok((h, h.total_len as usize))
}

/// A short name of a record's kind for error messages.
fn record_kind_name(record: &Record) -> &'static str {
    match record {
        Record::Encoder(_) => "encoder",
        Record::Samples(_) => "samples",
        Record::Scalar(_) => "scalar",
        Record::Can(_) => "can",
        Record::Event(_) => "event",
    }
}

/// The encoded length of `record` in bytes.
pub fn encoded_len(record: &Record) -> Result<usize, ShmError> {
    plan(record, None).map(|(_, len)| len)
}

/// Encodes a sample or encoder record as one block.
///
/// Sample blocks carry their own `seq`; encoder blocks have none in the record model and are
/// written with sequence number 0 (the [`ShmPublisher`](super::ShmPublisher) numbers them).
/// Other records (scalars, CAN frames, events) have no shared-memory form and are refused.
pub fn encode_block(record: &Record) -> Result<Vec<u8>, ShmError> {
    let (header, len) = plan(record, None)?;
    let mut out = vec![0u8; len];
    write_block(record, &header, &mut out);
    Ok(out)
}

/// Encodes `record` into `out`, which must be exactly [`encoded_len`] bytes long, with the
/// encoder sequence number `encoder_seq` (sample blocks keep their own).
pub(crate) fn encode_into(
    record: &Record,
    encoder_seq: u64,
    out: &mut [u8],
) -> Result<(), ShmError> {
    let seq = match record {
        Record::Encoder(_) => Some(encoder_seq),
        _ => None,
    };
    let (header, len) = plan(record, seq)?;
    if out.len() != len {
        return Err(ShmError::Length {
            expected: len,
            actual: out.len(),
        });
    }
    write_block(record, &header, out);
    Ok(())
}

/// Writes header and body; `out` has the planned length.
fn write_block(record: &Record, h: &BlockHeader, out: &mut [u8]) {
    out[0..4].copy_from_slice(&h.magic);
    out[4..6].copy_from_slice(&h.version.to_le_bytes());
    out[6..8].copy_from_slice(&h.kind.to_le_bytes());
    out[8..16].copy_from_slice(&h.seq.to_le_bytes());
    out[16..24].copy_from_slice(&h.first.to_le_bytes());
    out[24..32].copy_from_slice(&h.t0_ns.to_le_bytes());
    out[32..40].copy_from_slice(&h.dt_ns.to_le_bytes());
    out[40..44].copy_from_slice(&h.channel_count.to_le_bytes());
    out[44..48].copy_from_slice(&h.samples_per_channel.to_le_bytes());
    out[48..52].copy_from_slice(&h.total_len.to_le_bytes());
    out[52..HEADER_LEN].fill(0);
    let body = &mut out[HEADER_LEN..];
    match record {
        Record::Samples(b) => {
            let ids_len = channel_ids_len(b.channels.len() as u64) as usize;
            let (ids, data) = body.split_at_mut(ids_len);
            ids.fill(0);
            for (dst, id) in ids.chunks_exact_mut(2).zip(&b.channels) {
                dst.copy_from_slice(&id.to_le_bytes());
            }
            for (dst, v) in data.chunks_exact_mut(4).zip(&b.data) {
                dst.copy_from_slice(&v.to_le_bytes());
            }
        }
        Record::Encoder(e) => {
            let (times, marks) = body.split_at_mut(e.t_ns.len() * 8);
            for (dst, t) in times.chunks_exact_mut(8).zip(&e.t_ns) {
                dst.copy_from_slice(&t.to_le_bytes());
            }
            marks.copy_from_slice(&e.marks);
        }
        // The plan refused every other record kind.
        _ => {}
    }
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[at..at + 4]);
    u32::from_le_bytes(a)
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Reads and checks the header: length, magic, version and kind.
pub fn decode_header(bytes: &[u8]) -> Result<BlockHeader, ShmError> {
    if bytes.len() < HEADER_LEN {
        return Err(ShmError::Length {
            expected: HEADER_LEN,
            actual: bytes.len(),
        });
    }
    let mut magic = [0u8; 4];
    magic.copy_from_slice(&bytes[0..4]);
    if magic != MAGIC {
        return Err(ShmError::BadMagic {
            expected: MAGIC,
            actual: magic,
        });
    }
    let version = u16_at(bytes, 4);
    if version != FORMAT_VERSION {
        return Err(ShmError::Version {
            expected: FORMAT_VERSION,
            actual: version,
        });
    }
    let kind = u16_at(bytes, 6);
    if !matches!(kind, KIND_ANGLE | KIND_TIME | KIND_ENCODER) {
        return Err(ShmError::UnknownKind { kind });
    }
    let mut reserved = [0u8; 12];
    reserved.copy_from_slice(&bytes[52..HEADER_LEN]);
    Ok(BlockHeader {
        magic,
        version,
        kind,
        seq: u64_at(bytes, 8),
        first: u64_at(bytes, 16),
        t0_ns: u64_at(bytes, 24) as i64,
        dt_ns: u64_at(bytes, 32) as i64,
        channel_count: u32_at(bytes, 40),
        samples_per_channel: u32_at(bytes, 44),
        total_len: u32_at(bytes, 48),
        reserved,
    })
}

/// Decodes one block into its header and record; any bytes give a result or an error.
pub fn decode_with_header(bytes: &[u8]) -> Result<(BlockHeader, Record), ShmError> {
    let h = decode_header(bytes)?;
    if h.total_len as usize != bytes.len() {
        return Err(ShmError::Length {
            expected: h.total_len as usize,
            actual: bytes.len(),
        });
    }
    let channels = u64::from(h.channel_count);
    let n = u64::from(h.samples_per_channel);
    let expected = if h.kind == KIND_ENCODER {
        if h.channel_count != 0 {
            return Err(ShmError::ChannelCount {
                expected: 0,
                actual: h.channel_count,
            });
        }
        encoder_block_len(n)
    } else {
        sample_block_len(channels, n)
    }
    .unwrap_or(u64::MAX);
    if expected != bytes.len() as u64 {
        // The counts in the header do not describe the bytes that came: name the channel
        // count when it alone cannot fit, otherwise the length.
        if h.kind != KIND_ENCODER
            && sample_block_len(channels, 0).is_none_or(|l| l > bytes.len() as u64)
        {
            let fit = (bytes.len().saturating_sub(HEADER_LEN) / 2) as u32;
            return Err(ShmError::ChannelCount {
                expected: fit,
                actual: h.channel_count,
            });
        }
        return Err(ShmError::Length {
            expected: usize::try_from(expected).unwrap_or(usize::MAX),
            actual: bytes.len(),
        });
    }
    let body = &bytes[HEADER_LEN..];
    let record = if h.kind == KIND_ENCODER {
        let (times, marks) = body.split_at(n as usize * 8);
        Record::Encoder(EncoderBlock {
            first_edge: h.first,
            t_ns: times.chunks_exact(8).map(|c| u64_at(c, 0) as i64).collect(),
            marks: marks.to_vec(),
        })
    } else {
        let (ids, data) = body.split_at(channel_ids_len(channels) as usize);
        let clock = if h.kind == KIND_ANGLE {
            SampleClock::Angle {
                first_edge: h.first,
            }
        } else {
            SampleClock::Time {
                t0_ns: h.t0_ns,
                dt_ns: h.dt_ns,
            }
        };
        Record::Samples(SampleBlock {
            seq: h.seq,
            clock,
            channels: ids
                .chunks_exact(2)
                .take(channels as usize)
                .map(|c| u16_at(c, 0))
                .collect(),
            samples_per_channel: n as usize,
            data: data
                .chunks_exact(4)
                .map(|c| f32::from_bits(u32_at(c, 0)))
                .collect(),
        })
    };
    Ok((h, record))
}

/// Decodes one block into a record (the encoder block's sequence number is dropped, as the
/// record model has none).
pub fn decode_block(bytes: &[u8]) -> Result<Record, ShmError> {
    decode_with_header(bytes).map(|(_, r)| r)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples() -> Record {
        Record::Samples(SampleBlock {
            seq: 7,
            clock: SampleClock::Time {
                t0_ns: -5,
                dt_ns: 100,
            },
            channels: vec![0, 3, 4],
            samples_per_channel: 2,
            data: vec![1.0, 2.0, 3.0, 4.0, 5.0, -6.5],
        })
    }

    #[test]
    fn round_trips_and_has_the_documented_length() {
        let r = samples();
        let b = encode_block(&r).unwrap();
        assert_eq!(b.len(), 64 + 8 + 24);
        assert_eq!(decode_block(&b).unwrap(), r);
        let e = Record::Encoder(EncoderBlock {
            first_edge: 9,
            t_ns: vec![1, 2, 3],
            marks: vec![0, 1, 2],
        });
        let b = encode_block(&e).unwrap();
        assert_eq!(b.len(), 64 + 27);
        assert_eq!(decode_block(&b).unwrap(), e);
    }

    #[test]
    fn names_what_is_wrong() {
        let mut b = encode_block(&samples()).unwrap();
        assert!(matches!(
            decode_block(&b[..10]),
            Err(ShmError::Length {
                expected: 64,
                actual: 10
            })
        ));
        b[4] = 2;
        assert!(matches!(
            decode_block(&b),
            Err(ShmError::Version {
                expected: 1,
                actual: 2
            })
        ));
        b[4] = 1;
        b[6] = 9;
        assert!(matches!(
            decode_block(&b),
            Err(ShmError::UnknownKind { kind: 9 })
        ));
        b[6] = 2;
        b[40] = 200;
        assert!(matches!(
            decode_block(&b),
            Err(ShmError::ChannelCount { .. })
        ));
        b[40] = 3;
        b.push(0);
        assert!(matches!(decode_block(&b), Err(ShmError::Length { .. })));
        b[0] = b'X';
        assert!(matches!(decode_block(&b), Err(ShmError::BadMagic { .. })));
    }

    #[test]
    fn refuses_records_without_a_block_form() {
        let r = Record::Scalar(crate::record::ScalarSample {
            t_ns: 0,
            channel: 0,
            value: 1.0,
        });
        assert!(matches!(
            encode_block(&r),
            Err(ShmError::Unsupported { kind: "scalar" })
        ));
    }
}
