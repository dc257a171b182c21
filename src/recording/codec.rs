//! The message codec of frictiond's MCAP recordings: topics, schemas and the payload of every
//! message. It does no I/O; [`super::writer`] and [`super::reader`] wrap it.
//!
//! # Topics
//!
//! | topic | content | `message_encoding` | schema (encoding: name) |
//! |---|---|---|---|
//! | `/raw/encoder` | [`EncoderBlock`] | `protobuf` | `protobuf`: `frictiond.raw.EncoderBlock` |
//! | `/raw/samples` | [`SampleBlock`] | `protobuf` | `protobuf`: `frictiond.raw.SampleBlock` |
//! | `/raw/scalar` | [`ScalarSample`] | `protobuf` | `protobuf`: `frictiond.raw.ScalarSample` |
//! | `/raw/can` | [`CanFrame`] | `protobuf` | `protobuf`: `frictiond.raw.CanFrame` |
//! | `/raw/event` | [`OperatorEvent`] | `protobuf` | `protobuf`: `frictiond.raw.OperatorEvent` |
//! | `/results/cycle` | [`CycleResult`] | `json` | `jsonschema`: `frictiond.CycleResult` |
//! | `/results/trace` | [`ProcessedTrace`](crate::result::ProcessedTrace) | `json` | `jsonschema`: `frictiond.ProcessedTrace` |
//! | `/results/operating_point` | [`OperatingPoint`] | `json` | `jsonschema`: `frictiond.OperatingPoint` |
//!
//! Every raw message carries the sequencer's record number `seq` in its payload (the MCAP
//! `sequence` field holds only its low 32 bits).
//!
//! # Raw format 2: protobuf
//!
//! The raw topics are protobuf messages, MCAP's well-known `protobuf` encoding: the schema
//! data of each raw topic is a serialized `google.protobuf.FileDescriptorSet` of the file below
//! ([`proto::descriptor_set`]) and the schema name its fully qualified message name, so
//! Foxglove and any MCAP library with protobuf support decode them from the file alone. The
//! sample values are a packed `repeated float` and the edge times a packed `repeated sfixed64`:
//! exactly the f32 and i64 values, 4 and 8 bytes each, which the decoder copies in one pass
//! (see [`proto`]). The lengths of the arrays are their own, and `samples_per_channel` is a
//! field of its own, so a malformed block (marks shorter than the timestamps, fewer values
//! than channels times samples) is recorded and replayed exactly as it arrived. NaN and
//! infinities keep their bits in `float` and `double` fields.
//!
//! All five raw topics use it, not only the two block topics. CAN frames are most of a
//! recording's messages, and as JSON their parsing took about 15 % of a replay; the scalars
//! and events cost nothing to move along, and one encoding for every raw topic keeps one
//! decoder and one schema for the readers. The results stay JSON: the replay does not decode
//! them ([`super::reader::Reader::raw_only`]), and JSON keeps them readable by any tool.
//!
//! The messages (`src/recording/raw.proto`, [`proto::PROTO`]):
//!
//! ```proto
#![doc = include_str!("raw.proto")]
//! ```
//!
//! A file of raw format 2 says so in its `frictiond` metadata record: `raw_format` = `2`
//! ([`RAW_FORMAT`]).
//!
//! # Raw format 1 (read only)
//!
//! Recordings made before raw format 2 have no `raw_format` key. Their two block topics use a
//! custom encoding, `x-frictiond-le` (schema encoding `x-frictiond-layout`, schema data the
//! layout as text, [`ENCODER_LAYOUT`], [`SAMPLES_LAYOUT`]), and the other raw topics are JSON
//! with a JSON Schema. The reader picks the decoder by each channel's `message_encoding`
//! ([`decode_as`]), so such files replay as they always did; nothing writes them any more.
//!
//! All integers and floats are little-endian, with no padding and no alignment.
//!
//! `/raw/encoder`, version 1:
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | u16 | format version (1) |
//! | 2 | u64 | seq (recording sequence number) |
//! | 10 | u64 | first_edge |
//! | 18 | u64 | n = number of timestamps |
//! | 26 | u64 | m = number of marks (equal to n in a well-formed block) |
//! | 34 | i64 × n | t_ns of each edge |
//! | 34 + 8n | u8 × m | marks of each edge (bit 0 index, bit 1 cam) |
//!
//! `/raw/samples`, version 1:
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | u16 | format version (1) |
//! | 2 | u8 | clock kind: 0 angle-clocked, 1 time-based |
//! | 3 | u64 | seq (recording sequence number) |
//! | 11 | u64 | block_seq (the publisher's block sequence number) |
//! | 19 | u64 | angle: first_edge; time: t0_ns (i64) |
//! | 27 | i64 | time only: dt_ns (absent for angle-clocked blocks) |
//! | h | u32 | c = channel count |
//! | h + 4 | u64 | samples per channel |
//! | h + 12 | u64 | v = number of f32 values (c × samples per channel when well formed) |
//! | h + 20 | u16 × c | channel indices (into the config's `channels`) |
//! | h + 20 + 2c | f32 × v | the samples, channel-major, in the sensor's raw unit |
//!
//! with h = 27 for angle-clocked and 35 for time-based blocks.
//!
//! In raw format 1's JSON messages (and the results' JSON), integers (`seq`, `t_ns`) are JSON
//! integers: exact in any 64-bit reader, but JavaScript (and so Foxglove) rounds those above
//! 2^53. A scalar's `value` is a JSON number when finite; a NaN or infinity is written as
//! `null` with its exact bit pattern in `value_bits` (hex), so the round trip is bit for bit.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::proto;

use crate::record::{
    CanFrame, EncoderBlock, OperatorEvent, Record, SampleBlock, SampleClock, ScalarSample,
};
use crate::result::{CycleResult, OperatingPoint};

/// Topic of encoder edge blocks.
pub const TOPIC_ENCODER: &str = "/raw/encoder";
/// Topic of fast sample blocks.
pub const TOPIC_SAMPLES: &str = "/raw/samples";
/// Topic of slow scalar samples.
pub const TOPIC_SCALAR: &str = "/raw/scalar";
/// Topic of CAN frames.
pub const TOPIC_CAN: &str = "/raw/can";
/// Topic of operator events.
pub const TOPIC_EVENT: &str = "/raw/event";
/// Topic of per-cycle results.
pub const TOPIC_CYCLE: &str = "/results/cycle";
/// Processed cycle traces (JSON), every `record.trace_every_cycles` cycles.
pub const TOPIC_TRACE: &str = "/results/trace";
/// Operating points (JSON): steady holds and operator marks averaged (`[points]`).
pub const TOPIC_POINT: &str = "/results/operating_point";

/// The message and schema encoding of the raw topics (raw format 2).
pub const PROTOBUF_ENCODING: &str = "protobuf";
/// The raw format this code writes, as the `frictiond` metadata record's `raw_format` key
/// gives it ([`RAW_FORMAT_KEY`]); files without the key are raw format 1.
pub const RAW_FORMAT: &str = "2";
/// The key of [`RAW_FORMAT`] in the `frictiond` metadata record.
pub const RAW_FORMAT_KEY: &str = "raw_format";

/// Raw format 1: the custom message encoding of the two block topics.
pub const BINARY_ENCODING: &str = "x-frictiond-le";
/// Raw format 1: the schema encoding of the block topics (the schema data is the layout as
/// text).
pub const BINARY_SCHEMA_ENCODING: &str = "x-frictiond-layout";

/// Raw format 1: format version of the encoder layout.
pub const ENCODER_VERSION: u16 = 1;
/// Raw format 1: format version of the samples layout.
pub const SAMPLES_VERSION: u16 = 1;

const ENCODER_HEADER_LEN: usize = 34;
const CLOCK_ANGLE: u8 = 0;
const CLOCK_TIME: u8 = 1;

/// Raw format 1: the encoder layout as stored in the schema record.
pub const ENCODER_LAYOUT: &str = "\
frictiond encoder edge block, version 1, little-endian, no padding:
u16 version (1); u64 seq; u64 first_edge; u64 n (timestamps); u64 m (marks);
i64 t_ns[n]; u8 marks[m] (bit 0 = index pulse, bit 1 = cam).
Edge first_edge + i has timestamp t_ns[i] (ns) and marks[i].
";

/// Raw format 1: the samples layout as stored in the schema record.
pub const SAMPLES_LAYOUT: &str = "\
frictiond sample block, version 1, little-endian, no padding:
u16 version (1); u8 clock (0 = angle-clocked, 1 = time-based); u64 seq; u64 block_seq;
clock 0: u64 first_edge (sample i belongs to encoder edge first_edge + i);
clock 1: i64 t0_ns; i64 dt_ns (sample i taken at t0_ns + i * dt_ns);
u32 c (channels); u64 samples_per_channel; u64 v (values);
u16 channels[c] (indices into the config's channels); f32 data[v], channel-major
(channel k's samples are data[k * samples_per_channel .. (k + 1) * samples_per_channel]),
in the sensor's raw unit (engineering value = raw * gain + offset from the config).
";

/// The metadata record of a turbocharger bench recording (key `toml`: the bench config). Such
/// a recording holds only `/raw/scalar` samples of the bench's channels and no engine config.
pub const TURBO_METADATA: &str = "turbo_bench";

/// Raw format 1: JSON Schema of `/raw/scalar`.
pub const SCALAR_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "frictiond.ScalarSample",
  "description": "One slow raw value (a decoded CAN signal: torque, temperature, speed).",
  "type": "object",
  "properties": {
    "seq": {"type": "integer", "minimum": 0, "description": "Recording sequence number."},
    "t_ns": {"type": "integer", "description": "Timestamp (ns, the sources' clock)."},
    "channel": {"type": "integer", "minimum": 0, "maximum": 65535, "description": "Index in the config's channels."},
    "value": {"type": ["number", "null"], "description": "Raw value before gain and offset; null when not finite."},
    "value_bits": {"type": "string", "description": "Present when value is null: the f64 bit pattern, hex."}
  },
  "required": ["seq", "t_ns", "channel", "value"]
}"#;

/// Raw format 1: JSON Schema of `/raw/can`.
pub const CAN_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "frictiond.CanFrame",
  "description": "One CAN or CAN FD frame exactly as it arrived.",
  "type": "object",
  "properties": {
    "seq": {"type": "integer", "minimum": 0, "description": "Recording sequence number."},
    "interface": {"type": "string", "description": "Interface name (can0, vcan0)."},
    "id": {"type": "integer", "minimum": 0, "description": "Identifier without flag bits."},
    "flags": {"type": "integer", "minimum": 0, "maximum": 255, "description": "Bits: 1 extended, 2 RTR, 4 error frame, 8 FD, 16 BRS, 32 ESI."},
    "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}, "maxItems": 64},
    "t_ns": {"type": "integer", "description": "Kernel receive timestamp (ns)."},
    "hw_t_ns": {"type": ["integer", "null"], "description": "Hardware timestamp of the adapter (ns), null when it has none."}
  },
  "required": ["seq", "interface", "id", "flags", "data", "t_ns", "hw_t_ns"]
}"#;

/// Raw format 1: JSON Schema of `/raw/event`.
pub const EVENT_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "frictiond.OperatorEvent",
  "description": "Something an operator or the automation did.",
  "type": "object",
  "properties": {
    "seq": {"type": "integer", "minimum": 0, "description": "Recording sequence number."},
    "t_ns": {"type": "integer", "description": "Timestamp (ns, the sources' clock)."},
    "kind": {"type": "string", "description": "Machine-readable kind: mark, note, recording_started."},
    "text": {"type": "string"}
  },
  "required": ["seq", "t_ns", "kind", "text"]
}"#;

/// JSON Schema of `/results/cycle` (the JSON Lines result object, [`CycleResult`]).
pub const CYCLE_SCHEMA: &str = r##"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "frictiond.CycleResult",
  "description": "One engine cycle. Fields whose input is missing are null.",
  "type": "object",
  "$defs": {
    "num": {"type": ["number", "null"]},
    "flags": {"type": "array", "items": {"type": "string", "enum": ["encoder_fault", "sensor_dropout", "non_finite", "out_of_range", "speed_low", "torque_missing", "pegging_failed", "tdc_uncalibrated", "sequence_gap", "cylinder_missing", "slow_gap", "negative_fmep", "misfire", "partial_burn", "after_misfire"]}},
    "cylinder": {
      "type": "object",
      "properties": {
        "cylinder": {"type": "integer", "minimum": 1},
        "imep_net_bar": {"$ref": "#/$defs/num"},
        "imep_gross_bar": {"$ref": "#/$defs/num"},
        "pmep_bar": {"$ref": "#/$defs/num"},
        "pmax_bar": {"$ref": "#/$defs/num"},
        "pmax_deg": {"$ref": "#/$defs/num", "description": "Angle of pmax (deg, true crank angle, cylinder frame)."},
        "n_comp": {"$ref": "#/$defs/num", "description": "Polytropic exponent of compression."},
        "n_exp": {"$ref": "#/$defs/num", "description": "Polytropic exponent of expansion."},
        "tdc_offset_deg": {"type": "number"},
        "tdc_offset_std_deg": {"type": "number"},
        "tdc_sensitivity_bar_per_deg": {"$ref": "#/$defs/num"},
        "peg_offset_bar": {"$ref": "#/$defs/num"},
        "peg_u_bar": {"$ref": "#/$defs/num", "description": "Standard uncertainty of the pegging constant (bar); null where the method rests on a reference sensor or a given value."},
        "soc_deg": {"$ref": "#/$defs/num", "description": "Fired: start of combustion (deg after firing TDC); null for a misfire or a motored engine."},
        "mfb5_deg": {"$ref": "#/$defs/num", "description": "Fired: 5 % of the net apparent heat released (deg after firing TDC)."},
        "mfb10_deg": {"$ref": "#/$defs/num", "description": "Fired: 10 % of the heat released (deg after firing TDC)."},
        "mfb50_deg": {"$ref": "#/$defs/num", "description": "Fired: 50 % of the heat released (deg after firing TDC)."},
        "mfb90_deg": {"$ref": "#/$defs/num", "description": "Fired: 90 % of the heat released (deg after firing TDC)."},
        "burn_10_90_deg": {"$ref": "#/$defs/num", "description": "Fired: MFB90 less MFB10 (deg)."},
        "heat_release_j": {"$ref": "#/$defs/num", "description": "Fired: net apparent heat released over the combustion window (J)."},
        "dpdtheta_max_bar_per_deg": {"$ref": "#/$defs/num", "description": "Fired: peak pressure rise rate (bar/deg)."},
        "dpdtheta_max_deg": {"$ref": "#/$defs/num", "description": "Fired: angle of the peak pressure rise rate (deg after firing TDC)."},
        "valid": {"type": "boolean"},
        "flags": {"$ref": "#/$defs/flags"}
      },
      "required": ["cylinder", "tdc_offset_deg", "valid", "flags"]
    },
    "stats": {
      "type": "object",
      "properties": {
        "cycles": {"type": "integer", "minimum": 0},
        "fmep_mean_bar": {"type": "number"},
        "fmep_std_bar": {"type": "number"},
        "fmep_cov_pct": {"type": "number"},
        "fmep_ci95_bar": {"type": "number"},
        "friction_torque_mean_nm": {"type": "number"},
        "friction_torque_std_nm": {"type": "number"},
        "friction_torque_ci95_nm": {"type": "number"},
        "imep_net_mean_bar": {"type": "number"},
        "bmep_mean_bar": {"type": "number"},
        "fmep_uncertainty_bar": {"type": "number"},
        "friction_torque_uncertainty_nm": {"type": "number"}
      }
    }
  },
  "properties": {
    "cycle": {"type": "integer", "minimum": 0},
    "t_end_ns": {"type": "integer", "description": "Record time of the last sample of the cycle (ns)."},
    "speed_rpm": {"$ref": "#/$defs/num"},
    "speed_min_rpm": {"$ref": "#/$defs/num"},
    "speed_max_rpm": {"$ref": "#/$defs/num"},
    "valid": {"type": "boolean"},
    "flags": {"$ref": "#/$defs/flags"},
    "imep_net_bar": {"$ref": "#/$defs/num"},
    "imep_gross_bar": {"$ref": "#/$defs/num"},
    "pmep_bar": {"$ref": "#/$defs/num"},
    "bmep_bar": {"$ref": "#/$defs/num"},
    "fmep_bar": {"$ref": "#/$defs/num"},
    "fmep_u_bar": {"$ref": "#/$defs/num", "description": "Standard uncertainty of this cycle's FMEP (bar)."},
    "torque_nm": {"$ref": "#/$defs/num"},
    "friction_torque_nm": {"$ref": "#/$defs/num"},
    "friction_power_kw": {"$ref": "#/$defs/num"},
    "pmax_bar": {"$ref": "#/$defs/num"},
    "intake_pressure_bar": {"$ref": "#/$defs/num", "description": "Cycle mean of the intake (manifold) pressure channel (bar abs)."},
    "oil_pressure_bar": {"$ref": "#/$defs/num", "description": "Cycle mean of the oil supply pressure channel (bar gauge)."},
    "cam_torque_mean_nm": {"$ref": "#/$defs/num", "description": "Camshaft drive torque at the sensor, mean over the cycle (N m)."},
    "cam_torque_event_mean_nm": {"$ref": "#/$defs/num", "description": "Camshaft drive torque, mean over the cam event (N m)."},
    "cam_drive_fmep_bar": {"$ref": "#/$defs/num", "description": "The cycle mean referred to the crankshaft as a mean effective pressure (bar)."},
    "tdc_sensitivity_bar_per_deg": {"$ref": "#/$defs/num"},
    "imep_net_cov_pct": {"$ref": "#/$defs/num", "description": "Fired: coefficient of variation of IMEPn over the combustion window of cycles (%)."},
    "imep_net_lnv_pct": {"$ref": "#/$defs/num", "description": "Fired: lowest IMEPn over the mean over that window (%)."},
    "cylinders": {"type": "array", "items": {"$ref": "#/$defs/cylinder"}},
    "temperatures_c": {"type": "object", "additionalProperties": {"type": "number"}},
    "slow": {"type": "array", "description": "Coverage of each averaged slow channel over the cycle window.", "items": {
      "type": "object",
      "properties": {
        "channel": {"type": "string"},
        "samples": {"type": "integer", "minimum": 0},
        "max_gap_intervals": {"$ref": "#/$defs/num", "description": "Largest gap, window edges included, in nominal intervals."},
        "nominal_interval_ms": {"$ref": "#/$defs/num"},
        "interval_source": {"type": ["string", "null"], "enum": ["config", "dbc", "learned", "encoder", null]},
        "held": {"type": "boolean", "description": "The last value was held over the window's end."},
        "slow_gap": {"type": "boolean", "description": "This channel flagged the cycle slow_gap."}
      },
      "required": ["channel", "samples", "held"]
    }},
    "stats": {"oneOf": [{"$ref": "#/$defs/stats"}, {"type": "null"}]}
  },
  "required": ["cycle", "t_end_ns", "valid", "flags", "cylinders", "temperatures_c"]
}"##;

/// How one topic is written: its schema and encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicSpec {
    pub topic: &'static str,
    pub schema_name: &'static str,
    pub schema_encoding: &'static str,
    pub schema_data: SchemaData,
    pub message_encoding: &'static str,
}

/// The data of a topic's schema record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SchemaData {
    /// A schema as text: a JSON Schema, or a raw format 1 layout.
    Text(&'static str),
    /// The raw topics' serialized `FileDescriptorSet` ([`proto::descriptor_set`]), built at
    /// run time, once.
    RawDescriptorSet,
}

impl SchemaData {
    /// The bytes of the schema record's data.
    pub fn bytes(self) -> &'static [u8] {
        match self {
            SchemaData::Text(t) => t.as_bytes(),
            SchemaData::RawDescriptorSet => proto::descriptor_set(),
        }
    }
}

const fn raw_topic(topic: &'static str, schema_name: &'static str) -> TopicSpec {
    TopicSpec {
        topic,
        schema_name,
        schema_encoding: PROTOBUF_ENCODING,
        schema_data: SchemaData::RawDescriptorSet,
        message_encoding: PROTOBUF_ENCODING,
    }
}

/// Every topic a recording has, in channel order.
pub const TOPICS: [TopicSpec; 8] = [
    raw_topic(TOPIC_ENCODER, proto::ENCODER_MESSAGE),
    raw_topic(TOPIC_SAMPLES, proto::SAMPLES_MESSAGE),
    raw_topic(TOPIC_SCALAR, proto::SCALAR_MESSAGE),
    raw_topic(TOPIC_CAN, proto::CAN_MESSAGE),
    raw_topic(TOPIC_EVENT, proto::EVENT_MESSAGE),
    TOPICS_V1[5],
    TOPICS_V1[6],
    TOPICS_V1[7],
];

/// The topics of raw format 1, in the same order: what a file made before raw format 2
/// declares, and what `recover` declares for the messages of such a file.
pub const TOPICS_V1: [TopicSpec; 8] = [
    TopicSpec {
        topic: TOPIC_ENCODER,
        schema_name: "frictiond.EncoderBlock",
        schema_encoding: BINARY_SCHEMA_ENCODING,
        schema_data: SchemaData::Text(ENCODER_LAYOUT),
        message_encoding: BINARY_ENCODING,
    },
    TopicSpec {
        topic: TOPIC_SAMPLES,
        schema_name: "frictiond.SampleBlock",
        schema_encoding: BINARY_SCHEMA_ENCODING,
        schema_data: SchemaData::Text(SAMPLES_LAYOUT),
        message_encoding: BINARY_ENCODING,
    },
    TopicSpec {
        topic: TOPIC_SCALAR,
        schema_name: "frictiond.ScalarSample",
        schema_encoding: "jsonschema",
        schema_data: SchemaData::Text(SCALAR_SCHEMA),
        message_encoding: "json",
    },
    TopicSpec {
        topic: TOPIC_CAN,
        schema_name: "frictiond.CanFrame",
        schema_encoding: "jsonschema",
        schema_data: SchemaData::Text(CAN_SCHEMA),
        message_encoding: "json",
    },
    TopicSpec {
        topic: TOPIC_EVENT,
        schema_name: "frictiond.OperatorEvent",
        schema_encoding: "jsonschema",
        schema_data: SchemaData::Text(EVENT_SCHEMA),
        message_encoding: "json",
    },
    TopicSpec {
        topic: TOPIC_CYCLE,
        schema_name: "frictiond.CycleResult",
        schema_encoding: "jsonschema",
        schema_data: SchemaData::Text(CYCLE_SCHEMA),
        message_encoding: "json",
    },
    TopicSpec {
        topic: TOPIC_TRACE,
        schema_name: "frictiond.ProcessedTrace",
        schema_encoding: "jsonschema",
        schema_data: SchemaData::Text(TRACE_SCHEMA),
        message_encoding: "json",
    },
    TopicSpec {
        topic: TOPIC_POINT,
        schema_name: "frictiond.OperatingPoint",
        schema_encoding: "jsonschema",
        schema_data: SchemaData::Text(POINT_SCHEMA),
        message_encoding: "json",
    },
];

/// JSON schema of a processed cycle trace.
pub const TRACE_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "frictiond.ProcessedTrace",
  "description": "One cylinder's filtered, TDC-aligned, pegged pressure over one cycle",
  "type": "object",
  "properties": {
    "cycle": {"type": "integer"},
    "cylinder": {"type": "integer"},
    "t_end_ns": {"type": "integer"},
    "angle_start_deg": {"type": "number"},
    "angle_step_deg": {"type": "number"},
    "pressure_bar": {"type": "array", "items": {"type": "number"}},
    "volume_cm3": {"type": "array", "items": {"type": "number"}},
    "cam_torque_nm": {"type": "array", "items": {"type": "number"}, "description": "Cylinder 1 only, with a cam_torque channel: the camshaft drive torque at the same angles (N m)."},
    "heat_release_start_deg": {"type": "number", "description": "Fired engines: true angle of the first heat-release sample (deg)."},
    "heat_release_j_per_deg": {"type": "array", "items": {"type": "number"}, "description": "Fired engines: net apparent heat-release rate over the combustion window, at angle_step_deg (J/deg)."}
  },
  "required": ["cycle", "cylinder", "t_end_ns", "angle_start_deg", "angle_step_deg", "pressure_bar", "volume_cm3"]
}"#;

/// The position of [`TOPIC_TRACE`] in [`TOPICS`].
pub const TRACE_INDEX: usize = 6;

/// JSON schema of an operating point.
pub const POINT_SCHEMA: &str = r##"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "frictiond.OperatingPoint",
  "description": "A steady (or operator-marked) stretch of cycles averaged: means, standard deviations and 95 % intervals over the valid cycles. Null where no cycle had the quantity.",
  "type": "object",
  "$defs": {
    "mean_ci": {
      "oneOf": [
        {"type": "null"},
        {
          "type": "object",
          "properties": {
            "mean": {"type": "number"},
            "std": {"type": "number"},
            "ci95": {"type": "number", "description": "Half-width of the 95 % confidence interval of the mean (Student t)."},
            "n": {"type": "integer", "minimum": 0, "description": "Cycles that had a value."}
          },
          "required": ["mean", "std", "ci95", "n"]
        }
      ]
    }
  },
  "properties": {
    "point": {"type": "integer", "minimum": 0, "description": "The point's number in its run, from 0."},
    "trigger": {"type": "string", "enum": ["steady", "mark"]},
    "label": {"type": ["string", "null"], "description": "The operator's text for a marked point."},
    "stage": {"type": ["string", "null"], "description": "The strip-down stage (points.stage)."},
    "first_cycle": {"type": "integer", "minimum": 0},
    "last_cycle": {"type": "integer", "minimum": 0},
    "t_start_ns": {"type": "integer"},
    "t_end_ns": {"type": "integer"},
    "cycles": {"type": "integer", "minimum": 0},
    "invalid_cycles": {"type": "integer", "minimum": 0},
    "speed_rpm": {"$ref": "#/$defs/mean_ci"},
    "fmep_bar": {"$ref": "#/$defs/mean_ci"},
    "fmep_uncertainty_bar": {"type": ["number", "null"], "description": "Expanded (k = 2) uncertainty of the mean FMEP (bar)."},
    "friction_torque_nm": {"$ref": "#/$defs/mean_ci"},
    "friction_power_kw": {"$ref": "#/$defs/mean_ci"},
    "imep_net_bar": {"$ref": "#/$defs/mean_ci"},
    "bmep_bar": {"$ref": "#/$defs/mean_ci"},
    "torque_nm": {"$ref": "#/$defs/mean_ci"},
    "pmax_bar": {"$ref": "#/$defs/mean_ci"},
    "intake_pressure_bar": {"$ref": "#/$defs/mean_ci", "description": "Intake (manifold) pressure (bar abs)."},
    "oil_pressure_bar": {"$ref": "#/$defs/mean_ci", "description": "Oil supply pressure (bar gauge)."},
    "cam_torque_mean_nm": {"$ref": "#/$defs/mean_ci", "description": "Camshaft drive torque, cycle mean (N m)."},
    "cam_torque_event_mean_nm": {"$ref": "#/$defs/mean_ci", "description": "Camshaft drive torque, cam event mean (N m)."},
    "cam_drive_fmep_bar": {"$ref": "#/$defs/mean_ci", "description": "Camshaft drive friction referred to the crankshaft (bar)."},
    "temperatures_c": {"type": "object", "additionalProperties": {"$ref": "#/$defs/mean_ci"}}
  },
  "required": ["point", "trigger", "first_cycle", "last_cycle", "t_start_ns", "t_end_ns", "cycles", "invalid_cycles", "temperatures_c"]
}"##;

/// The position of [`TOPIC_POINT`] in [`TOPICS`].
pub const POINT_INDEX: usize = 7;

/// Encodes an operating point (JSON); its topic is [`TOPIC_POINT`].
pub fn encode_point(point: &OperatingPoint) -> Vec<u8> {
    let mut out = Vec::new();
    json_into(point, &mut out);
    out
}

/// Decodes an operating point.
pub fn decode_point(bytes: &[u8]) -> Result<OperatingPoint, CodecError> {
    json_from(TOPIC_POINT, bytes)
}

/// Encodes a processed trace (JSON); its topic is [`TOPIC_TRACE`].
pub fn encode_trace(trace: &crate::result::ProcessedTrace) -> Vec<u8> {
    let mut out = Vec::new();
    json_into(trace, &mut out);
    out
}

/// The position of `topic` in [`TOPICS`], if it is one of ours.
pub fn topic_index(topic: &str) -> Option<usize> {
    TOPICS.iter().position(|t| t.topic == topic)
}

/// Why a message payload could not be decoded. Every variant says what was expected and
/// what was found.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CodecError {
    #[error("unknown topic {topic:?}; expected one of /raw/encoder, /raw/samples, /raw/scalar, /raw/can, /raw/event, /results/cycle, /results/trace, /results/operating_point")]
    UnknownTopic { topic: String },
    #[error("{topic}: payload of {actual} bytes, expected {expected} bytes")]
    WrongLength {
        topic: &'static str,
        expected: u128,
        actual: usize,
    },
    #[error("{topic}: format version {actual}, expected {expected}")]
    UnknownVersion {
        topic: &'static str,
        expected: u16,
        actual: u16,
    },
    #[error("{topic}: clock kind {actual}, expected 0 (angle) or 1 (time)")]
    BadClockKind { topic: &'static str, actual: u64 },
    #[error("{topic}: {field} = {actual} does not fit this machine's usize")]
    TooLarge {
        topic: &'static str,
        field: &'static str,
        actual: u64,
    },
    #[error("{topic}: invalid JSON: {message}")]
    Json {
        topic: &'static str,
        message: String,
    },
    #[error("{topic}: value_bits {actual:?}, expected 16 hex digits of a non-finite f64")]
    BadValueBits { topic: &'static str, actual: String },
    #[error("{topic}: value is null but value_bits is missing")]
    MissingValueBits { topic: &'static str },
    // The variants below keep to the size of the others (a `ReadError` carries one, and the
    // campaign errors carry that): hence the u32 offset and maximum.
    #[error("{topic}: invalid protobuf message: {problem} (the field at byte {offset})")]
    Protobuf {
        topic: &'static str,
        offset: u32,
        problem: String,
    },
    #[error("{topic}: {field} = {actual}, expected at most {max}")]
    OutOfRange {
        topic: &'static str,
        field: &'static str,
        actual: u64,
        max: u32,
    },
    #[error("{topic}: message encoding {encoding:?}, expected \"protobuf\" (or, in a recording of raw format 1, \"x-frictiond-le\" for the blocks and \"json\" for the other raw topics)")]
    UnknownEncoding {
        topic: &'static str,
        encoding: String,
    },
}

#[derive(Serialize, Deserialize)]
struct ScalarWire {
    seq: u64,
    t_ns: i64,
    channel: u16,
    value: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    value_bits: Option<String>,
}

#[derive(Serialize, Deserialize)]
struct CanWire {
    seq: u64,
    interface: String,
    id: u32,
    flags: u8,
    data: Vec<u8>,
    t_ns: i64,
    hw_t_ns: Option<i64>,
}

#[derive(Serialize, Deserialize)]
struct EventWire {
    seq: u64,
    t_ns: i64,
    kind: String,
    text: String,
}

/// The topic a record is written on.
pub fn topic_of(record: &Record) -> &'static str {
    match record {
        Record::Encoder(_) => TOPIC_ENCODER,
        Record::Samples(_) => TOPIC_SAMPLES,
        Record::Scalar(_) => TOPIC_SCALAR,
        Record::Can(_) => TOPIC_CAN,
        Record::Event(_) => TOPIC_EVENT,
    }
}

/// The position in [`TOPICS`] of the topic a record is written on.
pub fn topic_index_of(record: &Record) -> usize {
    match record {
        Record::Encoder(_) => 0,
        Record::Samples(_) => 1,
        Record::Scalar(_) => 2,
        Record::Can(_) => 3,
        Record::Event(_) => 4,
    }
}

/// The position of [`TOPIC_CYCLE`] in [`TOPICS`].
pub const CYCLE_INDEX: usize = 5;

/// Encodes a raw record with its sequence number; returns its topic and payload.
pub fn encode(seq: u64, record: &Record) -> (&'static str, Vec<u8>) {
    let mut out = Vec::new();
    encode_into(seq, record, &mut out);
    (topic_of(record), out)
}

/// Like [`encode`], into a reused buffer (cleared first); returns the topic.
pub fn encode_into(seq: u64, record: &Record, out: &mut Vec<u8>) -> &'static str {
    out.clear();
    proto::encode_into(seq, record, out);
    topic_of(record)
}

/// Encodes a raw record in raw format 1, as files were written before raw format 2: for the
/// tests of the format 1 decoder, which nothing else writes any more.
#[cfg(test)]
pub(crate) fn encode_v1(seq: u64, record: &Record) -> Vec<u8> {
    let mut out = Vec::new();
    match record {
        Record::Encoder(b) => encode_encoder(seq, b, &mut out),
        Record::Samples(b) => encode_samples(seq, b, &mut out),
        Record::Scalar(s) => {
            let finite = s.value.is_finite();
            let wire = ScalarWire {
                seq,
                t_ns: s.t_ns,
                channel: s.channel,
                value: finite.then_some(s.value),
                value_bits: (!finite).then(|| format!("{:016x}", s.value.to_bits())),
            };
            json_into(&wire, &mut out);
        }
        Record::Can(f) => json_into(
            &CanWire {
                seq,
                interface: f.interface.clone(),
                id: f.id,
                flags: f.flags,
                data: f.data.clone(),
                t_ns: f.t_ns,
                hw_t_ns: f.hw_t_ns,
            },
            &mut out,
        ),
        Record::Event(e) => json_into(
            &EventWire {
                seq,
                t_ns: e.t_ns,
                kind: e.kind.clone(),
                text: e.text.clone(),
            },
            &mut out,
        ),
    }
    out
}

fn json_into<T: Serialize>(value: &T, out: &mut Vec<u8>) {
    // Serializing these plain structs into a Vec cannot fail: every key is a string and no
    // value is a map with non-string keys.
    if let Err(e) = serde_json::to_writer(&mut *out, value) {
        debug_assert!(false, "JSON serialization failed: {e}");
    }
}

#[cfg(test)]
fn encode_encoder(seq: u64, b: &EncoderBlock, out: &mut Vec<u8>) {
    out.reserve(ENCODER_HEADER_LEN + 9 * b.t_ns.len());
    out.extend_from_slice(&ENCODER_VERSION.to_le_bytes());
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(&b.first_edge.to_le_bytes());
    out.extend_from_slice(&(b.t_ns.len() as u64).to_le_bytes());
    out.extend_from_slice(&(b.marks.len() as u64).to_le_bytes());
    for t in &b.t_ns {
        out.extend_from_slice(&t.to_le_bytes());
    }
    out.extend_from_slice(&b.marks);
}

#[cfg(test)]
fn encode_samples(seq: u64, b: &SampleBlock, out: &mut Vec<u8>) {
    out.reserve(40 + 2 * b.channels.len() + 4 * b.data.len());
    out.extend_from_slice(&SAMPLES_VERSION.to_le_bytes());
    match b.clock {
        SampleClock::Angle { first_edge } => {
            out.push(CLOCK_ANGLE);
            out.extend_from_slice(&seq.to_le_bytes());
            out.extend_from_slice(&b.seq.to_le_bytes());
            out.extend_from_slice(&first_edge.to_le_bytes());
        }
        SampleClock::Time { t0_ns, dt_ns } => {
            out.push(CLOCK_TIME);
            out.extend_from_slice(&seq.to_le_bytes());
            out.extend_from_slice(&b.seq.to_le_bytes());
            out.extend_from_slice(&t0_ns.to_le_bytes());
            out.extend_from_slice(&dt_ns.to_le_bytes());
        }
    }
    out.extend_from_slice(&(b.channels.len() as u32).to_le_bytes());
    out.extend_from_slice(&(b.samples_per_channel as u64).to_le_bytes());
    out.extend_from_slice(&(b.data.len() as u64).to_le_bytes());
    for c in &b.channels {
        out.extend_from_slice(&c.to_le_bytes());
    }
    for v in &b.data {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// Encodes a per-cycle result (JSON); its topic is [`TOPIC_CYCLE`].
pub fn encode_result(result: &CycleResult) -> Vec<u8> {
    let mut out = Vec::new();
    json_into(result, &mut out);
    out
}

/// Decodes a per-cycle result.
pub fn decode_result(bytes: &[u8]) -> Result<CycleResult, CodecError> {
    serde_json::from_slice(bytes).map_err(|e| CodecError::Json {
        topic: TOPIC_CYCLE,
        message: e.to_string(),
    })
}

/// A decoded message of any topic.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    Raw { seq: u64, record: Record },
    Result(Box<CycleResult>),
    Trace(Box<crate::result::ProcessedTrace>),
    Point(Box<OperatingPoint>),
}

/// Decodes the payload of a message on any of the recording's topics, as this code writes
/// them (raw format 2).
pub fn decode_message(topic: &str, bytes: &[u8]) -> Result<Decoded, CodecError> {
    decode_message_as(topic, PROTOBUF_ENCODING, bytes)
}

/// Decodes the payload of a message on any of the recording's topics, whose channel has the
/// `message_encoding` given: raw format 2 or 1 for the raw topics, JSON for the results.
pub fn decode_message_as(
    topic: &str,
    message_encoding: &str,
    bytes: &[u8],
) -> Result<Decoded, CodecError> {
    if topic == TOPIC_CYCLE {
        return decode_result(bytes).map(|r| Decoded::Result(Box::new(r)));
    }
    if topic == TOPIC_TRACE {
        return json_from(TOPIC_TRACE, bytes).map(|t| Decoded::Trace(Box::new(t)));
    }
    if topic == TOPIC_POINT {
        return decode_point(bytes).map(|p| Decoded::Point(Box::new(p)));
    }
    decode_as(topic, message_encoding, bytes).map(|(seq, record)| Decoded::Raw { seq, record })
}

/// Decodes the payload of a raw topic as this code writes it (raw format 2, protobuf) into
/// its sequence number and record.
pub fn decode(topic: &str, bytes: &[u8]) -> Result<(u64, Record), CodecError> {
    proto::decode(topic, bytes)
}

/// Decodes the payload of a raw topic whose channel has the `message_encoding` given: raw
/// format 2 (`protobuf`) or raw format 1 (`x-frictiond-le` blocks, `json` otherwise).
pub fn decode_as(
    topic: &str,
    message_encoding: &str,
    bytes: &[u8],
) -> Result<(u64, Record), CodecError> {
    let v1_encoding = match topic {
        TOPIC_ENCODER | TOPIC_SAMPLES => BINARY_ENCODING,
        _ => "json",
    };
    if message_encoding == PROTOBUF_ENCODING {
        proto::decode(topic, bytes)
    } else if message_encoding == v1_encoding {
        decode_v1(topic, bytes)
    } else {
        match topic_index(topic) {
            Some(i) => Err(CodecError::UnknownEncoding {
                topic: TOPICS[i].topic,
                encoding: message_encoding.to_string(),
            }),
            None => Err(CodecError::UnknownTopic {
                topic: topic.to_string(),
            }),
        }
    }
}

/// Decodes the payload of a raw topic in raw format 1.
pub fn decode_v1(topic: &str, bytes: &[u8]) -> Result<(u64, Record), CodecError> {
    match topic {
        TOPIC_ENCODER => decode_encoder(bytes),
        TOPIC_SAMPLES => decode_samples(bytes),
        TOPIC_SCALAR => {
            let w: ScalarWire = json_from(TOPIC_SCALAR, bytes)?;
            let value = match (w.value, w.value_bits) {
                (Some(v), _) => v,
                (None, Some(bits)) => parse_bits(&bits)?,
                (None, None) => {
                    return Err(CodecError::MissingValueBits {
                        topic: TOPIC_SCALAR,
                    })
                }
            };
            Ok((
                w.seq,
                Record::Scalar(ScalarSample {
                    t_ns: w.t_ns,
                    channel: w.channel,
                    value,
                }),
            ))
        }
        TOPIC_CAN => {
            let w: CanWire = json_from(TOPIC_CAN, bytes)?;
            Ok((
                w.seq,
                Record::Can(CanFrame {
                    interface: w.interface,
                    id: w.id,
                    flags: w.flags,
                    data: w.data,
                    t_ns: w.t_ns,
                    hw_t_ns: w.hw_t_ns,
                }),
            ))
        }
        TOPIC_EVENT => {
            let w: EventWire = json_from(TOPIC_EVENT, bytes)?;
            Ok((
                w.seq,
                Record::Event(OperatorEvent {
                    t_ns: w.t_ns,
                    kind: w.kind,
                    text: w.text,
                }),
            ))
        }
        other => Err(CodecError::UnknownTopic {
            topic: other.to_owned(),
        }),
    }
}

fn parse_bits(text: &str) -> Result<f64, CodecError> {
    let bad = || CodecError::BadValueBits {
        topic: TOPIC_SCALAR,
        actual: text.to_owned(),
    };
    if text.len() != 16 {
        return Err(bad());
    }
    let v = u64::from_str_radix(text, 16)
        .map(f64::from_bits)
        .map_err(|_| bad())?;
    // A finite value must travel as a number, so that there is one encoding of each value.
    if v.is_finite() {
        return Err(bad());
    }
    Ok(v)
}

fn json_from<'a, T: Deserialize<'a>>(
    topic: &'static str,
    bytes: &'a [u8],
) -> Result<T, CodecError> {
    serde_json::from_slice(bytes).map_err(|e| CodecError::Json {
        topic,
        message: e.to_string(),
    })
}

/// A little-endian cursor over a payload that never reads past its end.
struct Cursor<'a> {
    topic: &'static str,
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, expected_total: u128) -> Result<&'a [u8], CodecError> {
        let end = self.pos.checked_add(n);
        match end.and_then(|end| self.bytes.get(self.pos..end).map(|s| (end, s))) {
            Some((end, s)) => {
                self.pos = end;
                Ok(s)
            }
            None => Err(CodecError::WrongLength {
                topic: self.topic,
                expected: expected_total,
                actual: self.bytes.len(),
            }),
        }
    }
    fn array<const N: usize>(&mut self, expected_total: u128) -> Result<[u8; N], CodecError> {
        let s = self.take(N, expected_total)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }
    /// At least `min` bytes are needed to get this far: that is the length reported when
    /// the header itself is cut short.
    fn u8(&mut self, min: u128) -> Result<u8, CodecError> {
        Ok(self.array::<1>(min)?[0])
    }
    fn u16(&mut self, min: u128) -> Result<u16, CodecError> {
        Ok(u16::from_le_bytes(self.array(min)?))
    }
    fn u32(&mut self, min: u128) -> Result<u32, CodecError> {
        Ok(u32::from_le_bytes(self.array(min)?))
    }
    fn u64(&mut self, min: u128) -> Result<u64, CodecError> {
        Ok(u64::from_le_bytes(self.array(min)?))
    }
    fn i64(&mut self, min: u128) -> Result<i64, CodecError> {
        Ok(i64::from_le_bytes(self.array(min)?))
    }
    fn usize(&self, field: &'static str, v: u64) -> Result<usize, CodecError> {
        usize::try_from(v).map_err(|_| CodecError::TooLarge {
            topic: self.topic,
            field,
            actual: v,
        })
    }
    fn check_total(&self, expected: u128) -> Result<(), CodecError> {
        if self.bytes.len() as u128 != expected {
            return Err(CodecError::WrongLength {
                topic: self.topic,
                expected,
                actual: self.bytes.len(),
            });
        }
        Ok(())
    }
}

fn check_version(topic: &'static str, expected: u16, actual: u16) -> Result<(), CodecError> {
    if actual != expected {
        return Err(CodecError::UnknownVersion {
            topic,
            expected,
            actual,
        });
    }
    Ok(())
}

fn decode_encoder(bytes: &[u8]) -> Result<(u64, Record), CodecError> {
    let h = ENCODER_HEADER_LEN as u128;
    let mut c = Cursor {
        topic: TOPIC_ENCODER,
        bytes,
        pos: 0,
    };
    check_version(TOPIC_ENCODER, ENCODER_VERSION, c.u16(h)?)?;
    let seq = c.u64(h)?;
    let first_edge = c.u64(h)?;
    let n = c.u64(h)?;
    let m = c.u64(h)?;
    // The whole length is checked before anything is allocated.
    c.check_total(h + 8 * n as u128 + m as u128)?;
    let n = c.usize("n", n)?;
    let m = c.usize("m", m)?;
    let t_bytes = c.take(8 * n, 0)?;
    let t_ns = t_bytes
        .chunks_exact(8)
        .map(|b| {
            let mut a = [0u8; 8];
            a.copy_from_slice(b);
            i64::from_le_bytes(a)
        })
        .collect();
    let marks = c.take(m, 0)?.to_vec();
    Ok((
        seq,
        Record::Encoder(EncoderBlock {
            first_edge,
            t_ns,
            marks,
        }),
    ))
}

fn decode_samples(bytes: &[u8]) -> Result<(u64, Record), CodecError> {
    let topic = TOPIC_SAMPLES;
    // The shortest header, an angle-clocked one.
    let min = 47u128;
    let mut c = Cursor {
        topic,
        bytes,
        pos: 0,
    };
    check_version(topic, SAMPLES_VERSION, c.u16(min)?)?;
    let kind = c.u8(min)?;
    let header: u128 = match kind {
        CLOCK_ANGLE => 47,
        CLOCK_TIME => 55,
        actual => {
            return Err(CodecError::BadClockKind {
                topic,
                actual: actual.into(),
            })
        }
    };
    let seq = c.u64(header)?;
    let block_seq = c.u64(header)?;
    let clock = if kind == CLOCK_ANGLE {
        SampleClock::Angle {
            first_edge: c.u64(header)?,
        }
    } else {
        SampleClock::Time {
            t0_ns: c.i64(header)?,
            dt_ns: c.i64(header)?,
        }
    };
    let n_channels = c.u32(header)?;
    let spc = c.u64(header)?;
    let n_values = c.u64(header)?;
    c.check_total(header + 2 * n_channels as u128 + 4 * n_values as u128)?;
    let samples_per_channel = c.usize("samples_per_channel", spc)?;
    let n_channels = c.usize("channel count", n_channels as u64)?;
    let n_values = c.usize("value count", n_values)?;
    let channels = c
        .take(2 * n_channels, 0)?
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    let data = c
        .take(4 * n_values, 0)?
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Ok((
        seq,
        Record::Samples(SampleBlock {
            seq: block_seq,
            clock,
            channels,
            samples_per_channel,
            data,
        }),
    ))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::result::{CylinderResult, Flag};

    fn rng(state: &mut u64) -> u64 {
        // SplitMix64: a small deterministic generator for the fuzz-like tests.
        *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn samples(clock: SampleClock) -> Record {
        Record::Samples(SampleBlock {
            seq: 77,
            clock,
            channels: vec![0, 3, 65535],
            samples_per_channel: 2,
            data: vec![
                1.5,
                -0.0,
                f32::NAN,
                f32::from_bits(0x7fc0_1234),
                f32::INFINITY,
                f32::MIN_POSITIVE / 2.0,
            ],
        })
    }

    pub(crate) fn all_records() -> Vec<Record> {
        vec![
            Record::Encoder(EncoderBlock {
                first_edge: u64::MAX - 3,
                t_ns: vec![i64::MIN, -1, 0, i64::MAX],
                marks: vec![1, 0, 2, 3],
            }),
            Record::Encoder(EncoderBlock {
                first_edge: 0,
                t_ns: vec![],
                marks: vec![],
            }),
            // A malformed block (marks shorter than timestamps) is recorded as it arrived.
            Record::Encoder(EncoderBlock {
                first_edge: 5,
                t_ns: vec![10, 20],
                marks: vec![1],
            }),
            samples(SampleClock::Angle { first_edge: 1440 }),
            samples(SampleClock::Time {
                t0_ns: -5,
                dt_ns: 25_000,
            }),
            Record::Samples(SampleBlock {
                seq: 1,
                clock: SampleClock::Angle { first_edge: 0 },
                channels: vec![1],
                samples_per_channel: 3,
                data: vec![1.0],
            }),
            Record::Scalar(ScalarSample {
                t_ns: 123,
                channel: 7,
                value: 0.1 + 0.2,
            }),
            Record::Scalar(ScalarSample {
                t_ns: -123,
                channel: 0,
                value: -0.0,
            }),
            Record::Scalar(ScalarSample {
                t_ns: 1,
                channel: 1,
                value: f64::NEG_INFINITY,
            }),
            Record::Scalar(ScalarSample {
                t_ns: 1,
                channel: 1,
                value: f64::MAX,
            }),
            Record::Can(CanFrame {
                interface: "vcan0".into(),
                id: 0x1fff_ffff,
                flags: 1 | 8,
                data: (0..64).collect(),
                t_ns: 1_700_000_000_000_000_123,
                hw_t_ns: Some(42),
            }),
            Record::Can(CanFrame {
                interface: "can1".into(),
                id: 0x7ff,
                flags: 2,
                data: vec![0; 8],
                t_ns: -1,
                hw_t_ns: Some(0),
            }),
            Record::Can(CanFrame {
                interface: "can\"0\u{e9}".into(),
                id: 0x123,
                flags: 0,
                data: vec![],
                t_ns: 5,
                hw_t_ns: None,
            }),
            Record::Event(OperatorEvent {
                t_ns: 99,
                kind: "note".into(),
                text: "oil at 90 C,\n\"steady\"".into(),
            }),
        ]
    }

    /// Compares records bit for bit (floats by their bits, so NaN equals itself).
    pub(crate) fn same(a: &Record, b: &Record) -> bool {
        match (a, b) {
            (Record::Samples(x), Record::Samples(y)) => {
                x.seq == y.seq
                    && x.clock == y.clock
                    && x.channels == y.channels
                    && x.samples_per_channel == y.samples_per_channel
                    && x.data.len() == y.data.len()
                    && x.data
                        .iter()
                        .zip(&y.data)
                        .all(|(p, q)| p.to_bits() == q.to_bits())
            }
            (Record::Scalar(x), Record::Scalar(y)) => {
                x.t_ns == y.t_ns && x.channel == y.channel && x.value.to_bits() == y.value.to_bits()
            }
            _ => a == b,
        }
    }

    #[test]
    fn every_record_round_trips_bit_for_bit() {
        for (i, r) in all_records().iter().enumerate() {
            let seq = (i as u64) << 40 | 0xffff_ffff;
            let (topic, bytes) = encode(seq, r);
            assert_eq!(TOPICS[topic_index_of(r)].topic, topic);
            let (s, back) = decode(topic, &bytes).unwrap();
            assert_eq!(s, seq);
            assert!(same(r, &back), "{r:?} came back as {back:?}");
            // The reader's dispatch by the channel's encoding, for both raw formats.
            let spec = TOPICS[topic_index_of(r)];
            let (s, back) = decode_as(topic, spec.message_encoding, &bytes).unwrap();
            assert!(s == seq && same(r, &back));
            let v1 = encode_v1(seq, r);
            let encoding = TOPICS_V1[topic_index_of(r)].message_encoding;
            let (s, back) = decode_as(topic, encoding, &v1).unwrap();
            assert_eq!(s, seq);
            assert!(same(r, &back), "raw format 1: {r:?} came back as {back:?}");
            assert!(matches!(
                decode_as(topic, "cbor", &bytes).unwrap_err(),
                CodecError::UnknownEncoding { .. }
            ));
        }
        let nan = Record::Scalar(ScalarSample {
            t_ns: 0,
            channel: 0,
            value: f64::from_bits(0x7ff8_dead_beef_0001),
        });
        let (topic, bytes) = encode(3, &nan);
        assert!(same(&nan, &decode(topic, &bytes).unwrap().1));
    }

    #[test]
    fn result_round_trips() {
        let r = CycleResult {
            cycle: 17,
            t_end_ns: 1_765_000_000,
            speed_rpm: Some(2000.4),
            speed_min_rpm: None,
            speed_max_rpm: Some(2010.0),
            valid: false,
            flags: vec![Flag::TorqueMissing],
            imep_net_bar: Some(-0.61),
            imep_gross_bar: Some(-0.52),
            pmep_bar: Some(-0.09),
            bmep_bar: None,
            fmep_bar: None,
            fmep_u_bar: None,
            torque_nm: None,
            friction_torque_nm: None,
            friction_power_kw: None,
            pmax_bar: Some(101.3),
            intake_pressure_bar: Some(2.01),
            oil_pressure_bar: Some(3.2),
            cam_torque_mean_nm: Some(6.1),
            cam_torque_event_mean_nm: Some(7.4),
            cam_drive_fmep_bar: Some(0.19),
            tdc_sensitivity_bar_per_deg: Some(0.5),
            imep_net_cov_pct: Some(3.1),
            imep_net_lnv_pct: Some(92.5),
            cylinders: vec![CylinderResult {
                cylinder: 1,
                imep_net_bar: Some(-0.6),
                imep_gross_bar: Some(-0.51),
                pmep_bar: Some(-0.09),
                pmax_bar: Some(101.3),
                pmax_deg: Some(-0.6),
                n_comp: Some(1.33),
                n_exp: Some(1.36),
                tdc_offset_deg: 0.82,
                tdc_offset_std_deg: 0.0,
                tdc_sensitivity_bar_per_deg: Some(0.5),
                peg_offset_bar: Some(0.31),
                peg_u_bar: Some(0.05),
                soc_deg: Some(-3.5),
                mfb5_deg: Some(-1.0),
                mfb10_deg: Some(0.5),
                mfb50_deg: Some(8.25),
                mfb90_deg: Some(24.0),
                burn_10_90_deg: Some(23.5),
                heat_release_j: Some(712.5),
                dpdtheta_max_bar_per_deg: Some(4.75),
                dpdtheta_max_deg: Some(2.5),
                valid: true,
                flags: vec![],
            }],
            temperatures_c: [("oil_supply".to_string(), 90.1)].into_iter().collect(),
            slow: vec![],
            stats: None,
        };
        assert_eq!(TOPICS[CYCLE_INDEX].topic, TOPIC_CYCLE);
        let bytes = encode_result(&r);
        assert_eq!(
            decode_message(TOPIC_CYCLE, &bytes).unwrap(),
            Decoded::Result(Box::new(r))
        );
    }

    #[test]
    fn operating_points_round_trip() {
        use crate::result::{MeanCi, PointTrigger};
        let m = |mean: f64| MeanCi {
            mean,
            std: 0.1 / 3.0,
            ci95: 0.0123,
            n: 20,
        };
        let p = OperatingPoint {
            point: 3,
            trigger: PointTrigger::Mark,
            label: Some("oil 90 C, \"2000\" rpm".into()),
            stage: Some("full".into()),
            first_cycle: 100,
            last_cycle: 119,
            t_start_ns: 1_765_000_000_123,
            t_end_ns: 1_765_001_200_123,
            cycles: 20,
            invalid_cycles: 0,
            speed_rpm: Some(m(2000.4)),
            fmep_bar: Some(m(1.42)),
            fmep_uncertainty_bar: Some(0.031),
            friction_torque_nm: Some(m(22.6)),
            friction_power_kw: Some(m(4.73)),
            imep_net_bar: Some(m(-0.61)),
            bmep_bar: Some(m(-2.03)),
            torque_nm: None,
            pmax_bar: Some(m(41.0)),
            intake_pressure_bar: Some(m(2.0)),
            oil_pressure_bar: Some(m(3.2)),
            cam_torque_mean_nm: None,
            cam_torque_event_mean_nm: None,
            cam_drive_fmep_bar: None,
            temperatures_c: [("oil_supply".to_string(), m(90.1))].into_iter().collect(),
        };
        assert_eq!(TOPICS[POINT_INDEX].topic, TOPIC_POINT);
        assert_eq!(topic_index(TOPIC_POINT), Some(POINT_INDEX));
        let bytes = encode_point(&p);
        assert_eq!(
            decode_message(TOPIC_POINT, &bytes).unwrap(),
            Decoded::Point(Box::new(p))
        );
        assert!(serde_json::from_str::<serde_json::Value>(POINT_SCHEMA).is_ok());
    }

    #[test]
    fn errors_name_expected_and_actual() {
        let decode = decode_v1;
        let mut bytes = encode_v1(1, &samples(SampleClock::Angle { first_edge: 0 }));
        bytes[0] = 9;
        assert_eq!(
            decode(TOPIC_SAMPLES, &bytes).unwrap_err(),
            CodecError::UnknownVersion {
                topic: TOPIC_SAMPLES,
                expected: 1,
                actual: 9
            }
        );
        bytes[0] = 1;
        bytes[2] = 7;
        assert_eq!(
            decode(TOPIC_SAMPLES, &bytes).unwrap_err(),
            CodecError::BadClockKind {
                topic: TOPIC_SAMPLES,
                actual: 7
            }
        );
        bytes[2] = 0;
        let full = bytes.len();
        bytes.pop();
        assert_eq!(
            decode(TOPIC_SAMPLES, &bytes).unwrap_err(),
            CodecError::WrongLength {
                topic: TOPIC_SAMPLES,
                expected: full as u128,
                actual: full - 1
            }
        );
        let mut enc = encode_v1(
            1,
            &Record::Encoder(EncoderBlock {
                first_edge: 0,
                t_ns: vec![1],
                marks: vec![0],
            }),
        );
        // A huge count is rejected by length before anything is allocated.
        enc[18..26].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(matches!(
            decode(TOPIC_ENCODER, &enc).unwrap_err(),
            CodecError::WrongLength { actual: 43, .. }
        ));
        assert!(matches!(
            decode("/nope", &enc).unwrap_err(),
            CodecError::UnknownTopic { .. }
        ));
    }

    #[test]
    fn the_error_stays_small() {
        // The reader's and the campaigns' errors carry it; clippy's result_large_err limit
        // on them is 128 bytes.
        assert!(std::mem::size_of::<CodecError>() <= 48);
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut state = 1;
        let topics = TOPICS.map(|t| t.topic);
        let seeds: Vec<Vec<u8>> = all_records()
            .iter()
            .flat_map(|r| [encode(5, r).1, encode_v1(5, r)])
            .collect();
        for round in 0..20_000u64 {
            let topic = topics[(round % topics.len() as u64) as usize];
            let mut bytes = if round % 2 == 0 {
                let len = (rng(&mut state) % 96) as usize;
                (0..len).map(|_| rng(&mut state) as u8).collect::<Vec<u8>>()
            } else {
                // A valid payload with a few bytes flipped or cut off.
                let mut b = seeds[(rng(&mut state) % seeds.len() as u64) as usize].clone();
                for _ in 0..1 + rng(&mut state) % 3 {
                    if !b.is_empty() {
                        let i = (rng(&mut state) % b.len() as u64) as usize;
                        b[i] = rng(&mut state) as u8;
                    }
                }
                let cut = (rng(&mut state) % (b.len() as u64 + 1)) as usize;
                b.truncate(b.len() - cut / 4);
                b
            };
            for encoding in [PROTOBUF_ENCODING, BINARY_ENCODING, "json"] {
                let _ = decode_message_as(topic, encoding, &bytes);
            }
            bytes.insert(0, 1);
            for encoding in [PROTOBUF_ENCODING, BINARY_ENCODING, "json"] {
                let _ = decode_message_as(topic, encoding, &bytes);
            }
        }
    }
}
