//! Raw format 2: the raw topics as protobuf messages ([`PROTO`], the `raw.proto` beside this
//! file), their encoder and decoder, and the `google.protobuf.FileDescriptorSet` that the
//! schema records carry ([`descriptor_set`], built with `prost-types`).
//!
//! The messages are encoded and decoded here by hand, not with code derived by `prost`, for
//! two reasons. The packed `float` and `sfixed64` arrays, nearly all of a recording's bytes,
//! are copied as little-endian words in one pass each way, where `prost` handles them one
//! element at a time. And every singular field is written even when it is zero: code made by
//! proto3 generators, `prost`'s included, skips a field that equals its default, and a scalar
//! of -0.0 equals 0.0, so it would come back as +0.0. A field written with its default value
//! is valid protobuf, so any reader decodes these messages with the descriptor alone.
//!
//! The decoder follows the protobuf rules a reader of other writers' files needs: fields in
//! any order, unknown fields skipped, the last value of a singular field wins, and a repeated
//! number field accepted packed (in one or several pieces) or one element per field.

use std::sync::LazyLock;

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{
    DescriptorProto, EnumDescriptorProto, EnumValueDescriptorProto, FieldDescriptorProto,
    FileDescriptorProto, FileDescriptorSet, OneofDescriptorProto,
};

use super::codec::{
    CodecError, TOPIC_CAN, TOPIC_ENCODER, TOPIC_EVENT, TOPIC_SAMPLES, TOPIC_SCALAR,
};
use crate::record::{
    CanFrame, EncoderBlock, OperatorEvent, Record, SampleBlock, SampleClock, ScalarSample,
};

/// The `.proto` text of the raw messages; [`descriptor_set`] is the same schema, built in code
/// (a unit test compares the two).
pub const PROTO: &str = include_str!("raw.proto");

/// The protobuf package of the raw messages.
pub const PACKAGE: &str = "frictiond.raw";
/// The file name of [`PROTO`] in the descriptor set.
pub const PROTO_FILE: &str = "frictiond/raw.proto";

/// Schema names (fully qualified message names) of the raw topics.
pub const ENCODER_MESSAGE: &str = "frictiond.raw.EncoderBlock";
pub const SAMPLES_MESSAGE: &str = "frictiond.raw.SampleBlock";
pub const SCALAR_MESSAGE: &str = "frictiond.raw.ScalarSample";
pub const CAN_MESSAGE: &str = "frictiond.raw.CanFrame";
pub const EVENT_MESSAGE: &str = "frictiond.raw.OperatorEvent";

/// The serialized `FileDescriptorSet` of [`PROTO`]: the schema data of every raw topic.
pub fn descriptor_set() -> &'static [u8] {
    static SET: LazyLock<Vec<u8>> = LazyLock::new(|| {
        FileDescriptorSet {
            file: vec![file_descriptor()],
        }
        .encode_to_vec()
    });
    &SET
}

/// [`PROTO`] as a file descriptor.
pub fn file_descriptor() -> FileDescriptorProto {
    use Label::{Optional, Repeated};
    use Type::{Bytes, Double, Enum, Int64, Sfixed64, String as Str, Uint32, Uint64};
    let f = |name: &str, number: i32, label: Label, ty: Type| FieldDescriptorProto {
        name: Some(name.into()),
        number: Some(number),
        label: Some(label as i32),
        r#type: Some(ty as i32),
        ..Default::default()
    };
    let message = |name: &str, field: Vec<FieldDescriptorProto>| DescriptorProto {
        name: Some(name.into()),
        field,
        ..Default::default()
    };
    let clock = FieldDescriptorProto {
        type_name: Some(format!(".{PACKAGE}.Clock")),
        ..f("clock", 3, Optional, Enum)
    };
    // A proto3 `optional` field: explicit presence, through a synthetic oneof of its own.
    let hw_t_ns = FieldDescriptorProto {
        oneof_index: Some(0),
        proto3_optional: Some(true),
        ..f("hw_t_ns", 7, Optional, Int64)
    };
    let mut can = message(
        "CanFrame",
        vec![
            f("seq", 1, Optional, Uint64),
            f("interface", 2, Optional, Str),
            f("id", 3, Optional, Uint32),
            f("flags", 4, Optional, Uint32),
            f("data", 5, Optional, Bytes),
            f("t_ns", 6, Optional, Int64),
            hw_t_ns,
        ],
    );
    can.oneof_decl = vec![OneofDescriptorProto {
        name: Some("_hw_t_ns".into()),
        ..Default::default()
    }];
    let value = |name: &str, number: i32| EnumValueDescriptorProto {
        name: Some(name.into()),
        number: Some(number),
        ..Default::default()
    };
    FileDescriptorProto {
        name: Some(PROTO_FILE.into()),
        package: Some(PACKAGE.into()),
        syntax: Some("proto3".into()),
        message_type: vec![
            message(
                "EncoderBlock",
                vec![
                    f("seq", 1, Optional, Uint64),
                    f("first_edge", 2, Optional, Uint64),
                    f("t_ns", 3, Repeated, Sfixed64),
                    f("marks", 4, Optional, Bytes),
                ],
            ),
            message(
                "SampleBlock",
                vec![
                    f("seq", 1, Optional, Uint64),
                    f("block_seq", 2, Optional, Uint64),
                    clock,
                    f("first_edge", 4, Optional, Uint64),
                    f("t0_ns", 5, Optional, Int64),
                    f("dt_ns", 6, Optional, Int64),
                    f("channels", 7, Repeated, Uint32),
                    f("samples_per_channel", 8, Optional, Uint64),
                    f("data", 9, Repeated, Type::Float),
                ],
            ),
            message(
                "ScalarSample",
                vec![
                    f("seq", 1, Optional, Uint64),
                    f("t_ns", 2, Optional, Int64),
                    f("channel", 3, Optional, Uint32),
                    f("value", 4, Optional, Double),
                ],
            ),
            can,
            message(
                "OperatorEvent",
                vec![
                    f("seq", 1, Optional, Uint64),
                    f("t_ns", 2, Optional, Int64),
                    f("kind", 3, Optional, Str),
                    f("text", 4, Optional, Str),
                ],
            ),
        ],
        enum_type: vec![EnumDescriptorProto {
            name: Some("Clock".into()),
            value: vec![value("CLOCK_ANGLE", 0), value("CLOCK_TIME", 1)],
            ..Default::default()
        }],
        ..Default::default()
    }
}

/// The `Clock` enum's values.
const CLOCK_ANGLE: u64 = 0;
const CLOCK_TIME: u64 = 1;

// Wire types.
const VARINT: u32 = 0;
const I64: u32 = 1;
const LEN: u32 = 2;
const I32: u32 = 5;

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push(v as u8 | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_key(out: &mut Vec<u8>, field: u32, wire: u32) {
    put_varint(out, u64::from(field << 3 | wire));
}

fn put_uint(out: &mut Vec<u8>, field: u32, v: u64) {
    put_key(out, field, VARINT);
    put_varint(out, v);
}

/// An `int64`: the two's complement bits as a varint (ten bytes for a negative value).
fn put_int(out: &mut Vec<u8>, field: u32, v: i64) {
    put_uint(out, field, v as u64);
}

fn put_bytes(out: &mut Vec<u8>, field: u32, v: &[u8]) {
    put_key(out, field, LEN);
    put_varint(out, v.len() as u64);
    out.extend_from_slice(v);
}

/// A packed array of fixed-size little-endian words; an empty one is left out, as protobuf
/// writes an empty repeated field.
fn put_packed<const N: usize, T: Copy>(
    out: &mut Vec<u8>,
    field: u32,
    v: &[T],
    le: impl Fn(T) -> [u8; N],
) {
    if v.is_empty() {
        return;
    }
    put_key(out, field, LEN);
    put_varint(out, (N * v.len()) as u64);
    // Written into place, rather than pushed word by word, so that the copy vectorizes.
    let start = out.len();
    out.resize(start + N * v.len(), 0);
    for (dst, &x) in out[start..].chunks_exact_mut(N).zip(v) {
        dst.copy_from_slice(&le(x));
    }
}

/// Encodes a raw record as its message; `out` is appended to.
pub fn encode_into(seq: u64, record: &Record, out: &mut Vec<u8>) {
    match record {
        Record::Encoder(b) => {
            out.reserve(32 + 9 * b.t_ns.len());
            put_uint(out, 1, seq);
            put_uint(out, 2, b.first_edge);
            put_packed(out, 3, &b.t_ns, i64::to_le_bytes);
            if !b.marks.is_empty() {
                put_bytes(out, 4, &b.marks);
            }
        }
        Record::Samples(b) => {
            out.reserve(64 + 3 * b.channels.len() + 4 * b.data.len());
            put_uint(out, 1, seq);
            put_uint(out, 2, b.seq);
            match b.clock {
                SampleClock::Angle { first_edge } => {
                    put_uint(out, 3, CLOCK_ANGLE);
                    put_uint(out, 4, first_edge);
                }
                SampleClock::Time { t0_ns, dt_ns } => {
                    put_uint(out, 3, CLOCK_TIME);
                    put_int(out, 5, t0_ns);
                    put_int(out, 6, dt_ns);
                }
            }
            if !b.channels.is_empty() {
                let mut packed = Vec::with_capacity(3 * b.channels.len());
                for &c in &b.channels {
                    put_varint(&mut packed, u64::from(c));
                }
                put_bytes(out, 7, &packed);
            }
            put_uint(out, 8, b.samples_per_channel as u64);
            put_packed(out, 9, &b.data, f32::to_le_bytes);
        }
        Record::Scalar(s) => {
            put_uint(out, 1, seq);
            put_int(out, 2, s.t_ns);
            put_uint(out, 3, u64::from(s.channel));
            put_key(out, 4, I64);
            out.extend_from_slice(&s.value.to_le_bytes());
        }
        Record::Can(f) => {
            put_uint(out, 1, seq);
            put_bytes(out, 2, f.interface.as_bytes());
            put_uint(out, 3, u64::from(f.id));
            put_uint(out, 4, u64::from(f.flags));
            put_bytes(out, 5, &f.data);
            put_int(out, 6, f.t_ns);
            if let Some(hw) = f.hw_t_ns {
                put_int(out, 7, hw);
            }
        }
        Record::Event(e) => {
            put_uint(out, 1, seq);
            put_int(out, 2, e.t_ns);
            put_bytes(out, 3, e.kind.as_bytes());
            put_bytes(out, 4, e.text.as_bytes());
        }
    }
}

/// One field's value as it stands on the wire.
#[derive(Clone, Copy)]
enum Value<'a> {
    Varint(u64),
    I64([u8; 8]),
    Len(&'a [u8]),
    I32([u8; 4]),
}

impl Value<'_> {
    fn wire_type(&self) -> u32 {
        match self {
            Value::Varint(_) => VARINT,
            Value::I64(_) => I64,
            Value::Len(_) => LEN,
            Value::I32(_) => I32,
        }
    }
}

/// Reads the fields of one message in order.
struct Fields<'a> {
    topic: &'static str,
    bytes: &'a [u8],
    pos: usize,
    /// Where the field being read starts, for errors.
    field_at: usize,
}

impl<'a> Fields<'a> {
    fn new(topic: &'static str, bytes: &'a [u8]) -> Self {
        Fields {
            topic,
            bytes,
            pos: 0,
            field_at: 0,
        }
    }

    fn error(&self, problem: String) -> CodecError {
        CodecError::Protobuf {
            topic: self.topic,
            // A message is at most a chunk, itself at most 1 GiB (see the reader).
            offset: u32::try_from(self.field_at).unwrap_or(u32::MAX),
            problem,
        }
    }

    fn varint(&mut self) -> Result<u64, CodecError> {
        let mut v = 0u64;
        for i in 0..10 {
            let Some(&b) = self.bytes.get(self.pos) else {
                return Err(self.error("a varint runs past the end of the message".into()));
            };
            self.pos += 1;
            v |= u64::from(b & 0x7f) << (7 * i);
            if b < 0x80 {
                return Ok(v);
            }
        }
        Err(self.error("a varint longer than 10 bytes".into()))
    }

    fn take(&mut self, n: u64) -> Result<&'a [u8], CodecError> {
        let left = self.bytes.len() - self.pos;
        if n > left as u64 {
            return Err(self.error(format!(
                "a field of {n} bytes, only {left} left in the message"
            )));
        }
        let s = &self.bytes[self.pos..self.pos + n as usize];
        self.pos += n as usize;
        Ok(s)
    }

    /// The next field's number and value, or `None` at the end of the message.
    fn next(&mut self) -> Result<Option<(u32, Value<'a>)>, CodecError> {
        if self.pos == self.bytes.len() {
            return Ok(None);
        }
        self.field_at = self.pos;
        let key = self.varint()?;
        let number = key >> 3;
        if number == 0 || number > (1 << 29) - 1 {
            return Err(self.error(format!("field number {number}")));
        }
        let value = match (key & 7) as u32 {
            VARINT => Value::Varint(self.varint()?),
            I64 => Value::I64(self.take(8)?.try_into().expect("8 bytes")),
            LEN => {
                let n = self.varint()?;
                Value::Len(self.take(n)?)
            }
            I32 => Value::I32(self.take(4)?.try_into().expect("4 bytes")),
            other => return Err(self.error(format!("wire type {other} (groups are not used)"))),
        };
        Ok(Some((number as u32, value)))
    }

    fn wrong(&self, field: &str, v: Value<'_>, expected: u32) -> CodecError {
        self.error(format!(
            "field {field} has wire type {}, expected {expected}",
            v.wire_type()
        ))
    }

    fn uint(&self, field: &str, v: Value<'_>) -> Result<u64, CodecError> {
        match v {
            Value::Varint(x) => Ok(x),
            _ => Err(self.wrong(field, v, VARINT)),
        }
    }

    /// A `uint32` field whose values must fit in `max`.
    fn small(&self, field: &'static str, v: Value<'_>, max: u32) -> Result<u64, CodecError> {
        let x = self.uint(field, v)?;
        if x > u64::from(max) {
            return Err(CodecError::OutOfRange {
                topic: self.topic,
                field,
                actual: x,
                max,
            });
        }
        Ok(x)
    }

    fn int(&self, field: &str, v: Value<'_>) -> Result<i64, CodecError> {
        self.uint(field, v).map(|x| x as i64)
    }

    fn len(&self, field: &str, v: Value<'a>) -> Result<&'a [u8], CodecError> {
        match v {
            Value::Len(b) => Ok(b),
            _ => Err(self.wrong(field, v, LEN)),
        }
    }

    fn string(&self, field: &str, v: Value<'a>) -> Result<String, CodecError> {
        let b = self.len(field, v)?;
        String::from_utf8(b.to_vec())
            .map_err(|e| self.error(format!("field {field} is not UTF-8: {e}")))
    }

    /// Appends a packed array of `N`-byte little-endian words (or one unpacked word) to `out`.
    fn words<const N: usize, T>(
        &self,
        field: &str,
        v: Value<'_>,
        out: &mut Vec<T>,
        from_le: impl Fn([u8; N]) -> T,
    ) -> Result<(), CodecError> {
        let word = |b: &[u8]| from_le(b.try_into().expect("N bytes"));
        match v {
            Value::Len(b) if b.len() % N == 0 => {
                out.reserve(b.len() / N);
                out.extend(b.chunks_exact(N).map(word));
                Ok(())
            }
            Value::Len(b) => Err(self.error(format!(
                "packed field {field} of {} bytes, not a multiple of {N}",
                b.len()
            ))),
            Value::I64(b) if N == 8 => {
                out.push(word(&b));
                Ok(())
            }
            Value::I32(b) if N == 4 => {
                out.push(word(&b));
                Ok(())
            }
            _ => Err(self.wrong(field, v, LEN)),
        }
    }
}

/// Decodes the message of a raw topic into its sequence number and record.
pub fn decode(topic: &str, bytes: &[u8]) -> Result<(u64, Record), CodecError> {
    let mut seq = 0;
    let fields = |topic| Fields::new(topic, bytes);
    let record = match topic {
        TOPIC_ENCODER => encoder_block(&mut fields(TOPIC_ENCODER), &mut seq)?,
        TOPIC_SAMPLES => sample_block(&mut fields(TOPIC_SAMPLES), &mut seq)?,
        TOPIC_SCALAR => scalar_sample(&mut fields(TOPIC_SCALAR), &mut seq)?,
        TOPIC_CAN => can_frame(&mut fields(TOPIC_CAN), &mut seq)?,
        TOPIC_EVENT => operator_event(&mut fields(TOPIC_EVENT), &mut seq)?,
        other => {
            return Err(CodecError::UnknownTopic {
                topic: other.to_string(),
            })
        }
    };
    Ok((seq, record))
}

/// An encoder edge block's fields; the sequence number goes to `seq`.
fn encoder_block(m: &mut Fields<'_>, seq: &mut u64) -> Result<Record, CodecError> {
    let mut b = EncoderBlock {
        first_edge: 0,
        t_ns: Vec::new(),
        marks: Vec::new(),
    };
    while let Some((n, v)) = m.next()? {
        match n {
            1 => *seq = m.uint("seq", v)?,
            2 => b.first_edge = m.uint("first_edge", v)?,
            3 => m.words("t_ns", v, &mut b.t_ns, i64::from_le_bytes)?,
            4 => b.marks = m.len("marks", v)?.to_vec(),
            _ => {}
        }
    }
    Ok(Record::Encoder(b))
}

/// A sample block's fields; the sequence number goes to `seq`.
fn sample_block(m: &mut Fields<'_>, seq: &mut u64) -> Result<Record, CodecError> {
    let (mut block_seq, mut clock, mut first_edge, mut t0_ns, mut dt_ns) = (0, 0, 0, 0, 0);
    let mut channels = Vec::new();
    let mut spc = 0;
    let mut data = Vec::new();
    while let Some((n, v)) = m.next()? {
        match n {
            1 => *seq = m.uint("seq", v)?,
            2 => block_seq = m.uint("block_seq", v)?,
            3 => clock = m.uint("clock", v)?,
            4 => first_edge = m.uint("first_edge", v)?,
            5 => t0_ns = m.int("t0_ns", v)?,
            6 => dt_ns = m.int("dt_ns", v)?,
            7 => match v {
                Value::Len(packed) => {
                    let mut p = Fields::new(m.topic, packed);
                    while p.pos < packed.len() {
                        let c = Value::Varint(p.varint()?);
                        let c = p.small("channels", c, 65535)?;
                        channels.push(c as u16);
                    }
                }
                _ => channels.push(m.small("channels", v, 65535)? as u16),
            },
            8 => spc = m.uint("samples_per_channel", v)?,
            9 => m.words("data", v, &mut data, f32::from_le_bytes)?,
            _ => {}
        }
    }
    let clock = match clock {
        CLOCK_ANGLE => SampleClock::Angle { first_edge },
        CLOCK_TIME => SampleClock::Time { t0_ns, dt_ns },
        actual => {
            return Err(CodecError::BadClockKind {
                topic: m.topic,
                actual,
            })
        }
    };
    let samples_per_channel = usize::try_from(spc).map_err(|_| CodecError::TooLarge {
        topic: m.topic,
        field: "samples_per_channel",
        actual: spc,
    })?;
    Ok(Record::Samples(SampleBlock {
        seq: block_seq,
        clock,
        channels,
        samples_per_channel,
        data,
    }))
}

/// A slow scalar sample's fields; the sequence number goes to `seq`.
fn scalar_sample(m: &mut Fields<'_>, seq: &mut u64) -> Result<Record, CodecError> {
    let mut s = ScalarSample {
        t_ns: 0,
        channel: 0,
        value: 0.0,
    };
    while let Some((n, v)) = m.next()? {
        match n {
            1 => *seq = m.uint("seq", v)?,
            2 => s.t_ns = m.int("t_ns", v)?,
            3 => s.channel = m.small("channel", v, 65535)? as u16,
            4 => match v {
                Value::I64(b) => s.value = f64::from_le_bytes(b),
                _ => return Err(m.wrong("value", v, I64)),
            },
            _ => {}
        }
    }
    Ok(Record::Scalar(s))
}

/// A CAN frame's fields; the sequence number goes to `seq`.
fn can_frame(m: &mut Fields<'_>, seq: &mut u64) -> Result<Record, CodecError> {
    let mut f = CanFrame {
        interface: String::new(),
        id: 0,
        flags: 0,
        data: Vec::new(),
        t_ns: 0,
        hw_t_ns: None,
    };
    while let Some((n, v)) = m.next()? {
        match n {
            1 => *seq = m.uint("seq", v)?,
            2 => f.interface = m.string("interface", v)?,
            3 => f.id = m.small("id", v, u32::MAX)? as u32,
            4 => f.flags = m.small("flags", v, 255)? as u8,
            5 => f.data = m.len("data", v)?.to_vec(),
            6 => f.t_ns = m.int("t_ns", v)?,
            7 => f.hw_t_ns = Some(m.int("hw_t_ns", v)?),
            _ => {}
        }
    }
    Ok(Record::Can(f))
}

/// An operator event's fields; the sequence number goes to `seq`.
fn operator_event(m: &mut Fields<'_>, seq: &mut u64) -> Result<Record, CodecError> {
    let mut e = OperatorEvent {
        t_ns: 0,
        kind: String::new(),
        text: String::new(),
    };
    while let Some((n, v)) = m.next()? {
        match n {
            1 => *seq = m.uint("seq", v)?,
            2 => e.t_ns = m.int("t_ns", v)?,
            3 => e.kind = m.string("kind", v)?,
            4 => e.text = m.string("text", v)?,
            _ => {}
        }
    }
    Ok(Record::Event(e))
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use prost_reflect::{DescriptorPool, DynamicMessage, ReflectMessage, Value};

    use super::*;
    use crate::recording::codec::tests::{all_records, same};
    use crate::recording::codec::{topic_index_of, TOPICS};

    /// The raw message of `record` decoded reflectively, with the descriptor set alone.
    fn reflect(seq: u64, record: &Record) -> DynamicMessage {
        let pool = DescriptorPool::decode(descriptor_set()).expect("a valid descriptor set");
        let spec = TOPICS[topic_index_of(record)];
        let desc = pool
            .get_message_by_name(spec.schema_name)
            .unwrap_or_else(|| panic!("{} is not in the descriptor set", spec.schema_name));
        let mut bytes = Vec::new();
        encode_into(seq, record, &mut bytes);
        DynamicMessage::decode(desc, bytes.as_slice()).expect("decodes with the descriptor")
    }

    #[test]
    fn the_descriptor_set_decodes_every_field_the_encoder_writes() {
        for (i, r) in all_records().iter().enumerate() {
            let seq = u64::MAX - i as u64;
            let m = reflect(seq, r);
            let mut want: Vec<(&str, Value)> = vec![("seq", Value::U64(seq))];
            let list = |v: Vec<Value>| Value::List(v);
            let bytes = |b: &[u8]| Value::Bytes(b.to_vec().into());
            match r {
                Record::Encoder(b) => {
                    want.push(("first_edge", Value::U64(b.first_edge)));
                    want.push((
                        "t_ns",
                        list(b.t_ns.iter().map(|&t| Value::I64(t)).collect()),
                    ));
                    want.push(("marks", bytes(&b.marks)));
                }
                Record::Samples(b) => {
                    want.push(("block_seq", Value::U64(b.seq)));
                    let (clock, first_edge, t0, dt) = match b.clock {
                        SampleClock::Angle { first_edge } => (0, first_edge, 0, 0),
                        SampleClock::Time { t0_ns, dt_ns } => (1, 0, t0_ns, dt_ns),
                    };
                    want.push(("clock", Value::EnumNumber(clock)));
                    want.push(("first_edge", Value::U64(first_edge)));
                    want.push(("t0_ns", Value::I64(t0)));
                    want.push(("dt_ns", Value::I64(dt)));
                    let channels = b.channels.iter().map(|&c| Value::U32(c.into()));
                    want.push(("channels", list(channels.collect())));
                    want.push((
                        "samples_per_channel",
                        Value::U64(b.samples_per_channel as u64),
                    ));
                    // Floats by their bits, so that NaN payloads and -0.0 count.
                    let got: Vec<u32> = m
                        .get_field_by_name("data")
                        .unwrap()
                        .as_list()
                        .unwrap()
                        .iter()
                        .map(|v| v.as_f32().unwrap().to_bits())
                        .collect();
                    let expected: Vec<u32> = b.data.iter().map(|v| v.to_bits()).collect();
                    assert_eq!(got, expected, "data of {r:?}");
                }
                Record::Scalar(s) => {
                    want.push(("t_ns", Value::I64(s.t_ns)));
                    want.push(("channel", Value::U32(s.channel.into())));
                    let v = m.get_field_by_name("value").unwrap().as_f64().unwrap();
                    assert_eq!(v.to_bits(), s.value.to_bits(), "value of {r:?}");
                }
                Record::Can(f) => {
                    want.push(("interface", Value::String(f.interface.clone())));
                    want.push(("id", Value::U32(f.id)));
                    want.push(("flags", Value::U32(f.flags.into())));
                    want.push(("data", bytes(&f.data)));
                    want.push(("t_ns", Value::I64(f.t_ns)));
                    assert_eq!(m.has_field_by_name("hw_t_ns"), f.hw_t_ns.is_some());
                    if let Some(hw) = f.hw_t_ns {
                        want.push(("hw_t_ns", Value::I64(hw)));
                    }
                }
                Record::Event(e) => {
                    want.push(("t_ns", Value::I64(e.t_ns)));
                    want.push(("kind", Value::String(e.kind.clone())));
                    want.push(("text", Value::String(e.text.clone())));
                }
            }
            for (name, value) in &want {
                let got = m.get_field_by_name(name).unwrap_or_else(|| {
                    panic!("{} has no field {name}", m.descriptor().full_name())
                });
                assert_eq!(&*got, value, "{name} of {r:?}");
            }
            // Every field of the message is one the encoder writes (or was checked above).
            let checked = ["data", "value", "hw_t_ns"];
            for field in m.descriptor().fields() {
                assert!(
                    want.iter().any(|(n, _)| *n == field.name()) || checked.contains(&field.name()),
                    "{} has a field {} that the test does not check",
                    m.descriptor().full_name(),
                    field.name()
                );
            }
        }
    }

    /// The `.proto` text as its significant lines, grouped by message and enum: comments,
    /// blank lines and spacing left out.
    fn proto_blocks(text: &str) -> BTreeMap<String, Vec<String>> {
        let mut blocks = BTreeMap::new();
        let mut current: Option<(String, Vec<String>)> = None;
        for line in text.lines() {
            let line = line.split("//").next().unwrap_or("");
            let line = line.split_whitespace().collect::<Vec<_>>().join(" ");
            if line.is_empty() {
                continue;
            }
            if let Some(head) = line.strip_suffix(" {") {
                current = Some((head.to_string(), Vec::new()));
            } else if line == "}" {
                let (head, lines) = current.take().expect("a block is open");
                blocks.insert(head, lines);
            } else if let Some((_, lines)) = current.as_mut() {
                lines.push(line);
            } else {
                blocks.insert(line, Vec::new());
            }
        }
        blocks
    }

    #[test]
    fn the_proto_text_is_the_descriptor() {
        let fd = file_descriptor();
        let mut blocks = BTreeMap::new();
        blocks.insert(format!("syntax = \"{}\";", fd.syntax()), Vec::new());
        blocks.insert(format!("package {};", fd.package()), Vec::new());
        for m in &fd.message_type {
            let fields = m.field.iter().map(|f| {
                let label = if f.label() == Label::Repeated {
                    "repeated "
                } else if f.proto3_optional() {
                    "optional "
                } else {
                    ""
                };
                let ty = match f.r#type() {
                    Type::Enum => f.type_name().rsplit('.').next().unwrap().to_string(),
                    t => t.as_str_name().trim_start_matches("TYPE_").to_lowercase(),
                };
                format!("{label}{ty} {} = {};", f.name(), f.number())
            });
            blocks.insert(format!("message {}", m.name()), fields.collect());
        }
        for e in &fd.enum_type {
            let values = e
                .value
                .iter()
                .map(|v| format!("{} = {};", v.name(), v.number()));
            blocks.insert(format!("enum {}", e.name()), values.collect());
        }
        assert_eq!(proto_blocks(PROTO), blocks);
    }

    #[test]
    fn decoding_errors_name_the_field() {
        let mut bytes = Vec::new();
        encode_into(
            3,
            &Record::Samples(SampleBlock {
                seq: 1,
                clock: SampleClock::Angle { first_edge: 0 },
                channels: vec![1, 2],
                samples_per_channel: 1,
                data: vec![1.0, 2.0],
            }),
            &mut bytes,
        );
        assert!(decode(TOPIC_SAMPLES, &bytes).is_ok());
        // The data are the last field: a cut inside them says how many bytes were missing.
        let e = decode(TOPIC_SAMPLES, &bytes[..bytes.len() - 1]).unwrap_err();
        assert!(
            matches!(&e, CodecError::Protobuf { problem, .. } if problem == "a field of 8 bytes, only 7 left in the message"),
            "{e}"
        );
        // A packed float array of a length that is not a multiple of 4.
        let mut odd = Vec::new();
        put_bytes(&mut odd, 9, &[0, 0, 0]);
        assert!(matches!(
            decode(TOPIC_SAMPLES, &odd).unwrap_err(),
            CodecError::Protobuf { problem, .. } if problem.contains("not a multiple of 4")
        ));
        // A clock kind the format does not have.
        let mut clock = Vec::new();
        put_uint(&mut clock, 3, 7);
        assert_eq!(
            decode(TOPIC_SAMPLES, &clock).unwrap_err(),
            CodecError::BadClockKind {
                topic: TOPIC_SAMPLES,
                actual: 7
            }
        );
        // A channel index past u16, and a string field that is a varint.
        let mut channel = Vec::new();
        put_uint(&mut channel, 3, 65536);
        assert_eq!(
            decode(TOPIC_SCALAR, &channel).unwrap_err(),
            CodecError::OutOfRange {
                topic: TOPIC_SCALAR,
                field: "channel",
                actual: 65536,
                max: 65535
            }
        );
        let mut kind = Vec::new();
        put_uint(&mut kind, 1, 5);
        put_uint(&mut kind, 3, 1);
        assert_eq!(
            decode(TOPIC_EVENT, &kind).unwrap_err(),
            CodecError::Protobuf {
                topic: TOPIC_EVENT,
                offset: 2,
                problem: "field kind has wire type 0, expected 2".into()
            }
        );
    }

    #[test]
    fn unknown_fields_unpacked_arrays_and_any_field_order_decode() {
        // What another protobuf writer may produce: the arrays one element per field and in
        // two packed pieces, the fields out of order, and a field this code does not know.
        let mut b = Vec::new();
        put_uint(&mut b, 8, 2);
        put_key(&mut b, 9, I32);
        b.extend_from_slice(&1.5f32.to_le_bytes());
        put_packed(&mut b, 9, &[2.5f32], f32::to_le_bytes);
        put_uint(&mut b, 7, 4);
        put_uint(&mut b, 7, 5);
        put_bytes(&mut b, 15, b"later");
        put_uint(&mut b, 1, 9);
        let (seq, r) = decode(TOPIC_SAMPLES, &b).unwrap();
        assert_eq!(seq, 9);
        assert_eq!(
            r,
            Record::Samples(SampleBlock {
                seq: 0,
                clock: SampleClock::Angle { first_edge: 0 },
                channels: vec![4, 5],
                samples_per_channel: 2,
                data: vec![1.5, 2.5],
            })
        );
    }

    /// The sample block as `prost` would derive it from [`PROTO`]: the reference decoder for
    /// the hand-written one.
    #[derive(Clone, PartialEq, prost::Message)]
    struct ProstSampleBlock {
        #[prost(uint64, tag = "1")]
        seq: u64,
        #[prost(uint64, tag = "2")]
        block_seq: u64,
        #[prost(int32, tag = "3")]
        clock: i32,
        #[prost(uint64, tag = "4")]
        first_edge: u64,
        #[prost(int64, tag = "5")]
        t0_ns: i64,
        #[prost(int64, tag = "6")]
        dt_ns: i64,
        #[prost(uint32, repeated, tag = "7")]
        channels: Vec<u32>,
        #[prost(uint64, tag = "8")]
        samples_per_channel: u64,
        #[prost(float, repeated, tag = "9")]
        data: Vec<f32>,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    struct ProstEncoderBlock {
        #[prost(uint64, tag = "1")]
        seq: u64,
        #[prost(uint64, tag = "2")]
        first_edge: u64,
        #[prost(sfixed64, repeated, tag = "3")]
        t_ns: Vec<i64>,
        #[prost(bytes = "vec", tag = "4")]
        marks: Vec<u8>,
    }

    /// A block the size of the demo rig's: 6 channels of 720 samples, and its encoder block.
    fn demo_sized() -> (Record, Record) {
        let n = 720;
        let samples = Record::Samples(SampleBlock {
            seq: 12,
            clock: SampleClock::Angle { first_edge: 1440 },
            channels: (0..6).collect(),
            samples_per_channel: n,
            data: (0..6 * n).map(|i| (i as f32 * 0.37).sin() * 40.0).collect(),
        });
        let encoder = Record::Encoder(EncoderBlock {
            first_edge: 1440,
            t_ns: (0..n as i64).map(|i| 1_000_000_000 + i * 41_667).collect(),
            marks: (0..n).map(|i| u8::from(i == 0)).collect(),
        });
        (samples, encoder)
    }

    #[test]
    fn prost_derived_code_reads_the_hand_encoded_blocks() {
        let (samples, encoder) = demo_sized();
        for r in all_records().iter().chain([&samples, &encoder]) {
            let mut bytes = Vec::new();
            encode_into(77, r, &mut bytes);
            match r {
                Record::Samples(b) => {
                    let p = ProstSampleBlock::decode(bytes.as_slice()).unwrap();
                    let back = Record::Samples(SampleBlock {
                        seq: p.block_seq,
                        clock: match p.clock {
                            0 => SampleClock::Angle {
                                first_edge: p.first_edge,
                            },
                            _ => SampleClock::Time {
                                t0_ns: p.t0_ns,
                                dt_ns: p.dt_ns,
                            },
                        },
                        channels: p.channels.iter().map(|&c| c as u16).collect(),
                        samples_per_channel: p.samples_per_channel as usize,
                        data: p.data,
                    });
                    assert_eq!(p.seq, 77);
                    assert!(same(r, &back), "{b:?} came back from prost as {back:?}");
                }
                Record::Encoder(b) => {
                    let p = ProstEncoderBlock::decode(bytes.as_slice()).unwrap();
                    assert_eq!((p.seq, p.first_edge), (77, b.first_edge));
                    assert_eq!((&p.t_ns, &p.marks), (&b.t_ns, &b.marks));
                }
                _ => {}
            }
        }
    }
}
