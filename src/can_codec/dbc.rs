//! CAN signals decoded through DBC files (`can-dbc`) into scalar samples.
//!
//! [`Dbc`] is the parsed set of DBC files. [`SignalMap`] joins it with the `[can]` signal
//! mapping: each [`CanSignal`] names a DBC message, one of its signals, and the channel the
//! signal feeds. [`SignalMap::decode`] turns one [`CanFrame`] into [`ScalarSample`]s; it is
//! pure, never panics, and reports what happened as a [`DecodeOutcome`] for the caller to
//! count. [`SignalMap::encode`] is
//! the inverse, for the simulator and the tests.
//!
//! A sample's value is the signal's physical value (raw * factor + offset, as the DBC
//! defines it); the channel's own gain and offset still apply on top, so a channel fed from
//! CAN normally keeps gain 1 and offset 0.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use can_dbc::{ByteOrder, MessageId, MultiplexIndicator, NumericValue, SignalExtendedValueType};
use thiserror::Error;

use crate::record::{can_flag, CanFrame, ScalarSample};

/// Signals must lie within the largest CAN FD payload.
const MAX_PAYLOAD: usize = super::CANFD_MAX_DATA;

/// Why a DBC file could not be loaded, or a mapping or an encoding could not be built.
#[derive(Debug, Error)]
pub enum DbcError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}:{column}: {message}")]
    Syntax {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: message id {id:#x} ({name}) is defined twice")]
    DuplicateId {
        path: PathBuf,
        id: u32,
        name: String,
    },
    #[error("{path}: message name {name} is defined twice")]
    DuplicateName { path: PathBuf, name: String },
    #[error("{key} = {name:?}: no message of that name in the DBC files")]
    UnknownMessage { key: String, name: String },
    #[error("{key} = {name:?}: message {message} has no signal of that name")]
    UnknownSignal {
        key: String,
        message: String,
        name: String,
    },
    #[error("{key} = {name:?}: no channel of that name")]
    UnknownChannel { key: String, name: String },
    #[error("{key}: signal {message}.{signal} is not supported: {reason}")]
    Unsupported {
        key: String,
        message: String,
        signal: String,
        reason: String,
    },
    #[error("encode: no message {0:?} in the DBC files")]
    EncodeUnknownMessage(String),
    #[error("encode {message}: no signal {signal:?}")]
    EncodeUnknownSignal { message: String, signal: String },
    #[error("encode {message}.{signal}: {reason}")]
    Encode {
        message: String,
        signal: String,
        reason: String,
    },
}

/// One message of a DBC file, with the file it came from.
#[derive(Debug, Clone)]
struct DbcMessage {
    file: PathBuf,
    message: can_dbc::Message,
    /// Signals declared IEEE float by `SIG_VALTYPE_`.
    float_signals: Vec<String>,
    /// The message's send period from the `GenMsgCycleTime` attribute (ms), where the file
    /// gives a positive one.
    cycle_time_ms: Option<f64>,
}

/// The messages of one or more parsed DBC files.
#[derive(Debug, Clone, Default)]
pub struct Dbc {
    messages: Vec<DbcMessage>,
    /// Each file's path and text, for attaching to a recording.
    sources: Vec<(PathBuf, String)>,
}

/// The first two numbers of a text: a pest position's line and column, as its `Debug` form
/// (`Pos((4, 5))` or `Span((4, 5), (4, 9))`) lists them.
fn line_col(text: &str) -> Option<(usize, usize)> {
    let mut numbers = text
        .split(|c: char| !c.is_ascii_digit())
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().ok());
    Some((numbers.next()??, numbers.next()??))
}

/// Turns a parser error into one that names the file, and the line where the parser gives it.
fn parse_error(e: can_dbc::DbcError, path: &Path) -> DbcError {
    if let can_dbc::DbcError::Pest(pe) = &e {
        if let Some((line, column)) = line_col(&format!("{:?}", pe.line_col)) {
            return DbcError::Syntax {
                path: path.to_owned(),
                line,
                column,
                message: format!("{} in `{}`", pe.variant.message(), pe.line().trim_end()),
            };
        }
    }
    DbcError::Parse {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

impl Dbc {
    /// Reads and parses one DBC file.
    pub fn load(path: &Path) -> Result<Dbc, DbcError> {
        let text = std::fs::read_to_string(path).map_err(|source| DbcError::Io {
            path: path.to_owned(),
            source,
        })?;
        Dbc::parse(&text, path)
    }

    /// Reads, parses and merges several DBC files; ids and names must be unique across them.
    pub fn load_all(paths: &[PathBuf]) -> Result<Dbc, DbcError> {
        let mut all = Dbc::default();
        for p in paths {
            all.merge(Dbc::load(p)?)?;
        }
        Ok(all)
    }

    /// Parses DBC text; `path` is used in messages.
    pub fn parse(text: &str, path: &Path) -> Result<Dbc, DbcError> {
        let parsed = can_dbc::Dbc::try_from(text).map_err(|e| parse_error(e, path))?;
        let mut dbc = Dbc {
            messages: Vec::new(),
            sources: vec![(path.to_owned(), text.to_owned())],
        };
        for message in &parsed.messages {
            let float_signals = parsed
                .signal_extended_value_type_list
                .iter()
                .filter(|t| {
                    t.message_id == message.id
                        && t.signal_extended_value_type
                            != SignalExtendedValueType::SignedOrUnsignedInteger
                })
                .map(|t| t.signal_name.clone())
                .collect();
            dbc.push(DbcMessage {
                file: path.to_owned(),
                message: message.clone(),
                float_signals,
                cycle_time_ms: cycle_time_ms(&parsed, &message.id),
            })?;
        }
        Ok(dbc)
    }

    fn push(&mut self, m: DbcMessage) -> Result<(), DbcError> {
        if self.messages.iter().any(|o| o.message.id == m.message.id) {
            return Err(DbcError::DuplicateId {
                path: m.file,
                id: id_parts(m.message.id).0,
                name: m.message.name,
            });
        }
        if self
            .messages
            .iter()
            .any(|o| o.message.name == m.message.name)
        {
            return Err(DbcError::DuplicateName {
                path: m.file,
                name: m.message.name,
            });
        }
        self.messages.push(m);
        Ok(())
    }

    /// Adds the messages of another set of DBC files.
    pub fn merge(&mut self, other: Dbc) -> Result<(), DbcError> {
        for m in other.messages {
            self.push(m)?;
        }
        self.sources.extend(other.sources);
        Ok(())
    }

    /// Each file's path and text, in load order, for attaching to a recording.
    pub fn sources(&self) -> &[(PathBuf, String)] {
        &self.sources
    }

    /// The names of all messages, in file order.
    pub fn message_names(&self) -> impl Iterator<Item = &str> {
        self.messages.iter().map(|m| m.message.name.as_str())
    }

    /// The names of the signals of a message.
    pub fn signal_names(&self, message: &str) -> Option<Vec<&str>> {
        let m = self.messages.iter().find(|m| m.message.name == message)?;
        Some(m.message.signals.iter().map(|s| s.name.as_str()).collect())
    }

    /// How a signal of a message is scaled and how wide it is, as the DBC defines it.
    pub fn signal_spec(&self, message: &str, signal: &str) -> Option<SignalSpec> {
        let m = self.messages.iter().find(|m| m.message.name == message)?;
        let s = m.message.signals.iter().find(|s| s.name == signal)?;
        Some(SignalSpec {
            size: s.size,
            signed: s.value_type == can_dbc::ValueType::Signed,
            factor: s.factor,
            offset: s.offset,
            min: numeric(s.min),
            max: numeric(s.max),
        })
    }
}

/// A signal's width, scaling and range ([`Dbc::signal_spec`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalSpec {
    /// Width in bits.
    pub size: u64,
    pub signed: bool,
    pub factor: f64,
    pub offset: f64,
    /// The DBC's range of physical values; [0, 0] when none was given.
    pub min: f64,
    pub max: f64,
}

impl SignalSpec {
    /// The physical value of a raw integer.
    pub fn physical(&self, raw: i128) -> f64 {
        raw as f64 * self.factor + self.offset
    }

    /// The smallest and largest raw integers the signal's width holds.
    pub fn raw_limits(&self) -> (i128, i128) {
        let n = self.size.clamp(1, 64) as u32;
        if self.signed {
            (-(1i128 << (n - 1)), (1i128 << (n - 1)) - 1)
        } else {
            (0, (1i128 << n) - 1)
        }
    }
}

/// The identifier without flag bits, and whether it is extended.
fn id_parts(id: MessageId) -> (u32, bool) {
    match id {
        MessageId::Standard(s) => (u32::from(s), false),
        MessageId::Extended(e) => (e & 0x1FFF_FFFF, true),
    }
}

fn numeric(v: NumericValue) -> f64 {
    match v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

/// Where a signal's bits are and how its raw value becomes a physical one.
#[derive(Debug, Clone, PartialEq)]
struct Layout {
    /// Payload bit positions (byte * 8 + bit, bit 0 the least significant of its byte), most
    /// significant signal bit first.
    bits: Vec<u16>,
    signed: bool,
    factor: f64,
    offset: f64,
    min: f64,
    max: f64,
    /// Bytes the payload needs to carry the signal.
    need: usize,
}

impl Layout {
    /// Works out the bit positions of a signal, or why it cannot be handled.
    fn new(s: &can_dbc::Signal, float: bool) -> Result<Layout, String> {
        if float {
            return Err("IEEE float signals (SIG_VALTYPE_) are not decoded".into());
        }
        if s.size == 0 || s.size > 64 {
            return Err(format!("{} bits: a signal has 1 to 64 bits", s.size));
        }
        if !(s.factor.is_finite() && s.offset.is_finite()) {
            return Err("factor and offset must be finite".into());
        }
        let limit = (MAX_PAYLOAD * 8) as u64;
        if s.start_bit >= limit {
            return Err(format!(
                "start bit {} lies beyond a {MAX_PAYLOAD}-byte payload",
                s.start_bit
            ));
        }
        let size = s.size as usize;
        let mut bits = Vec::with_capacity(size);
        match s.byte_order {
            // Intel: the start bit is the least significant bit, and the signal counts upwards
            // through the payload.
            ByteOrder::LittleEndian => {
                if s.start_bit + s.size > limit {
                    return Err(format!(
                        "bits {}..{} lie beyond a {MAX_PAYLOAD}-byte payload",
                        s.start_bit,
                        s.start_bit + s.size
                    ));
                }
                for k in (0..s.size).rev() {
                    bits.push((s.start_bit + k) as u16);
                }
            }
            // Motorola: the start bit is the most significant bit; the signal runs down to bit
            // 0 of a byte, then continues at bit 7 of the next byte.
            ByteOrder::BigEndian => {
                let mut pos = s.start_bit;
                for k in 0..size {
                    bits.push(pos as u16);
                    if k + 1 < size {
                        pos = if pos % 8 == 0 { pos + 15 } else { pos - 1 };
                        if pos >= limit {
                            return Err(format!(
                                "a Motorola signal from bit {} with {} bits leaves a \
                                 {MAX_PAYLOAD}-byte payload",
                                s.start_bit, s.size
                            ));
                        }
                    }
                }
            }
        }
        let need = bits.iter().map(|&b| b as usize / 8 + 1).max().unwrap_or(0);
        Ok(Layout {
            bits,
            signed: s.value_type == can_dbc::ValueType::Signed,
            factor: s.factor,
            offset: s.offset,
            min: numeric(s.min),
            max: numeric(s.max),
            need,
        })
    }

    /// The raw bits as an unsigned number; the payload must hold `need` bytes.
    fn raw(&self, data: &[u8]) -> u64 {
        self.bits.iter().fold(0u64, |acc, &b| {
            let byte = data.get(b as usize / 8).copied().unwrap_or(0);
            (acc << 1) | u64::from((byte >> (b % 8)) & 1)
        })
    }

    /// The raw value with the sign applied.
    fn integer(&self, raw: u64) -> i128 {
        let n = self.bits.len() as u32;
        if self.signed {
            let shift = 64 - n;
            i128::from(((raw << shift) as i64) >> shift)
        } else {
            i128::from(raw)
        }
    }

    fn physical(&self, data: &[u8]) -> f64 {
        self.integer(self.raw(data)) as f64 * self.factor + self.offset
    }

    /// Whether a physical value lies outside the DBC's [min, max]; a range of [0, 0] (or any
    /// empty range) means none was given.
    fn out_of_range(&self, v: f64) -> bool {
        if self.max <= self.min {
            return false;
        }
        // Half a step of tolerance keeps a boundary value that rounds in the last digit inside.
        let tol = self.factor.abs() * 0.5e-6;
        v < self.min - tol || v > self.max + tol
    }

    /// Smallest and largest raw integers of the signal.
    fn raw_limits(&self) -> (i128, i128) {
        let n = self.bits.len() as u32;
        if self.signed {
            (-(1i128 << (n - 1)), (1i128 << (n - 1)) - 1)
        } else {
            (0, (1i128 << n) - 1)
        }
    }

    /// Writes the raw integer into the payload.
    fn write_raw(&self, data: &mut [u8], raw: i128) {
        let n = self.bits.len();
        let bits = raw as u128;
        for (k, &b) in self.bits.iter().enumerate() {
            let bit = (bits >> (n - 1 - k)) & 1;
            if let Some(byte) = data.get_mut(b as usize / 8) {
                let mask = 1u8 << (b % 8);
                if bit == 1 {
                    *byte |= mask;
                } else {
                    *byte &= !mask;
                }
            }
        }
    }

    /// The raw integer nearest a physical value, saturated to the signal's width.
    fn to_raw(&self, v: f64) -> Result<i128, String> {
        if !v.is_finite() {
            return Err(format!("= {v}: not a finite number"));
        }
        if self.factor == 0.0 {
            return Err("the factor is 0: no raw value gives a chosen physical value".into());
        }
        let (lo, hi) = self.raw_limits();
        let r = ((v - self.offset) / self.factor).round();
        // The float bounds of a 64-bit signal round up to 2^63 or 2^64, one beyond the largest
        // raw value, so the integer is clamped once more.
        Ok((r.clamp(lo as f64, hi as f64) as i128).clamp(lo, hi))
    }
}

/// A mapped signal: where it is and which channel it feeds.
#[derive(Debug, Clone)]
struct Mapped {
    /// The DBC signal's name.
    signal: String,
    layout: Layout,
    channel: u16,
    /// The multiplexer value the signal is sent under, for a multiplexed signal.
    mux_value: Option<u64>,
}

/// A DBC message as the decoder and the encoder see it.
#[derive(Debug, Clone)]
struct Plan {
    name: String,
    id: u32,
    extended: bool,
    size: usize,
    /// The multiplexer switch, when the message has exactly one: its name and layout.
    mux_name: Option<String>,
    mux: Option<Layout>,
    /// More than one switch (extended multiplexing), which is not handled.
    extended_mux: bool,
    /// Every multiplexer value some signal is sent under.
    mux_values: BTreeSet<u64>,
    /// Every signal, for the encoder: its layout (or why there is none) and mux value.
    signals: Vec<(String, Result<Layout, String>, Option<u64>)>,
    /// The signals that feed channels.
    mapped: Vec<Mapped>,
    /// Bytes the mapped signals and the switch need.
    need: usize,
    /// The message's send period (`GenMsgCycleTime`, ms).
    cycle_time_ms: Option<f64>,
}

/// What became of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeOutcome {
    /// The frame was decoded into `samples` samples (zero when none of its signals is mapped,
    /// or none is sent under the current multiplexer value); `out_of_range` is set when a
    /// value lies outside its DBC range, and the caller flags the cycle.
    Decoded { samples: usize, out_of_range: bool },
    /// No DBC message has this identifier; the caller reports each unknown id once.
    UnknownId { id: u32, extended: bool },
    /// The payload is shorter than the mapped signals need.
    WrongLength { need: usize, got: usize },
    /// The multiplexer value selects no signal in the DBC.
    MuxWithoutSignals { value: u64 },
    /// An error frame.
    ErrorFrame,
    /// A remote transmission request, which carries no data.
    Rtr,
}

/// Where a mapped signal is sent ([`SignalMap::signal_of`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MappedSignal<'a> {
    pub message: &'a str,
    pub signal: &'a str,
    /// The multiplexer switch's name and the value the signal is sent under.
    pub mux: Option<(&'a str, u64)>,
}

/// One DBC message/signal pair mapped to a channel (`[[can.signals]]`).
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct CanSignal {
    /// The DBC message name (`BO_`).
    pub message: String,
    /// The DBC signal name (`SG_`) within that message.
    pub signal: String,
    /// The name of a channel in `channels`.
    pub channel: String,
}

/// The DBC messages joined with the signal-to-channel mapping.
#[derive(Debug, Clone)]
pub struct SignalMap {
    plans: Vec<Plan>,
    by_id: HashMap<(u32, bool), usize>,
    by_name: HashMap<String, usize>,
}

impl SignalMap {
    /// Builds the map from the `[can]` table's `signals`; `channels` are the channels' names
    /// in their order. Every named message, signal and channel must exist, and every mapped
    /// signal must be decodable.
    pub fn new(dbc: &Dbc, signals: &[CanSignal], channels: &[&str]) -> Result<SignalMap, DbcError> {
        let mut plans: Vec<Plan> = dbc.messages.iter().map(plan).collect();
        for (i, m) in signals.iter().enumerate() {
            let key = |k: &str| format!("can.signals[{i}].{k}");
            let Some(p) = plans.iter_mut().find(|p| p.name == m.message) else {
                return Err(DbcError::UnknownMessage {
                    key: key("message"),
                    name: m.message.clone(),
                });
            };
            let Some((_, layout, mux_value)) = p.signals.iter().find(|s| s.0 == m.signal) else {
                return Err(DbcError::UnknownSignal {
                    key: key("signal"),
                    message: m.message.clone(),
                    name: m.signal.clone(),
                });
            };
            let Some(channel) = channels.iter().position(|&c| c == m.channel) else {
                return Err(DbcError::UnknownChannel {
                    key: key("channel"),
                    name: m.channel.clone(),
                });
            };
            let unsupported = |reason: String| DbcError::Unsupported {
                key: key("signal"),
                message: m.message.clone(),
                signal: m.signal.clone(),
                reason,
            };
            let layout = layout.clone().map_err(unsupported)?;
            if mux_value.is_some() && p.extended_mux {
                return Err(unsupported(
                    "the message has more than one multiplexer switch".into(),
                ));
            }
            if mux_value.is_some() && p.mux.is_none() {
                return Err(unsupported(
                    "the message's multiplexer switch cannot be decoded".into(),
                ));
            }
            // The switch is read for every mapped signal of a multiplexed message.
            p.need = p
                .need
                .max(layout.need)
                .max(p.mux.as_ref().map_or(0, |l| l.need));
            p.mapped.push(Mapped {
                signal: m.signal.clone(),
                layout,
                channel: channel as u16,
                mux_value: *mux_value,
            });
        }
        Ok(SignalMap::from_plans(plans))
    }

    /// The map over `plans`, indexed by identifier and by message name.
    fn from_plans(plans: Vec<Plan>) -> SignalMap {
        let by_id = plans
            .iter()
            .enumerate()
            .map(|(i, p)| ((p.id, p.extended), i))
            .collect();
        let by_name = plans
            .iter()
            .enumerate()
            .map(|(i, p)| (p.name.clone(), i))
            .collect();
        SignalMap {
            plans,
            by_id,
            by_name,
        }
    }

    /// A map with no signal-to-channel mapping: it encodes every message of the DBC files
    /// (and decodes none of their signals).
    pub fn encoder(dbc: &Dbc) -> SignalMap {
        SignalMap::from_plans(dbc.messages.iter().map(plan).collect())
    }

    /// Number of signal-to-channel mappings.
    pub fn mapped_signals(&self) -> usize {
        self.plans.iter().map(|p| p.mapped.len()).sum()
    }

    /// The channels fed by mapped signals, in mapping order (a channel mapped twice twice).
    pub fn channels(&self) -> impl Iterator<Item = u16> + '_ {
        self.plans
            .iter()
            .flat_map(|p| p.mapped.iter().map(|m| m.channel))
    }

    /// Where the signal feeding `channel` is sent: the message name, the signal name, and
    /// the multiplexer switch's name and value for a multiplexed signal. The first mapping
    /// of the channel counts when there are several.
    pub fn signal_of(&self, channel: u16) -> Option<MappedSignal<'_>> {
        self.plans.iter().find_map(|p| {
            let m = p.mapped.iter().find(|m| m.channel == channel)?;
            Some(MappedSignal {
                message: &p.name,
                signal: &m.signal,
                mux: match (&p.mux_name, m.mux_value) {
                    (Some(name), Some(v)) => Some((name.as_str(), v)),
                    _ => None,
                },
            })
        })
    }

    /// The send period (ns) of the message that feeds `channel`, from the DBC's
    /// `GenMsgCycleTime`; the first mapping of the channel counts when there are several.
    pub fn cycle_time_ns(&self, channel: u16) -> Option<i64> {
        self.plans
            .iter()
            .find(|p| p.mapped.iter().any(|m| m.channel == channel))
            .and_then(|p| p.cycle_time_ms)
            .map(|ms| (ms * 1e6).round() as i64)
    }

    /// Decodes one frame, appending a sample per mapped signal it carries to `out`.
    pub fn decode(&self, frame: &CanFrame, out: &mut Vec<ScalarSample>) -> DecodeOutcome {
        self.decode_each(frame, |s, _| out.push(s))
    }

    /// Decodes one frame like [`SignalMap::decode`], appending each sample together with
    /// whether its value lies outside the signal's DBC range.
    pub fn decode_flagged(
        &self,
        frame: &CanFrame,
        out: &mut Vec<(ScalarSample, bool)>,
    ) -> DecodeOutcome {
        self.decode_each(frame, |s, bad| out.push((s, bad)))
    }

    fn decode_each(
        &self,
        frame: &CanFrame,
        mut emit: impl FnMut(ScalarSample, bool),
    ) -> DecodeOutcome {
        if frame.flags & can_flag::ERROR != 0 {
            return DecodeOutcome::ErrorFrame;
        }
        if frame.flags & can_flag::RTR != 0 {
            return DecodeOutcome::Rtr;
        }
        let extended = frame.flags & can_flag::EXTENDED != 0;
        // An identifier wider than its format allows matches no message; it is not masked.
        let Some(p) = self
            .by_id
            .get(&(frame.id, extended))
            .map(|&i| &self.plans[i])
        else {
            return DecodeOutcome::UnknownId {
                id: frame.id,
                extended,
            };
        };
        if p.mapped.is_empty() {
            return DecodeOutcome::Decoded {
                samples: 0,
                out_of_range: false,
            };
        }
        if frame.data.len() < p.need {
            return DecodeOutcome::WrongLength {
                need: p.need,
                got: frame.data.len(),
            };
        }
        let mux_value = match &p.mux {
            Some(l) if !p.extended_mux => {
                let v = l.raw(&frame.data);
                if !p.mux_values.contains(&v) {
                    return DecodeOutcome::MuxWithoutSignals { value: v };
                }
                Some(v)
            }
            _ => None,
        };
        let mut samples = 0;
        let mut out_of_range = false;
        for m in &p.mapped {
            if m.mux_value.is_some() && m.mux_value != mux_value {
                continue;
            }
            let value = m.layout.physical(&frame.data);
            let bad = m.layout.out_of_range(value);
            out_of_range |= bad;
            emit(
                ScalarSample {
                    t_ns: frame.t_ns,
                    channel: m.channel,
                    value,
                },
                bad,
            );
            samples += 1;
        }
        DecodeOutcome::Decoded {
            samples,
            out_of_range,
        }
    }

    /// Builds a frame of a DBC message from physical signal values; signals not named are
    /// zero (raw). A multiplexed signal needs the switch among the values, set to the value
    /// the signal is sent under. Values beyond a signal's width saturate. The frame's
    /// `interface` is empty and its `t_ns` zero; the caller sets both.
    pub fn encode(&self, message: &str, values: &[(&str, f64)]) -> Result<CanFrame, DbcError> {
        let p = self
            .by_name
            .get(message)
            .map(|&i| &self.plans[i])
            .ok_or_else(|| DbcError::EncodeUnknownMessage(message.to_owned()))?;
        let fail = |signal: &str, reason: String| DbcError::Encode {
            message: message.to_owned(),
            signal: signal.to_owned(),
            reason,
        };
        if p.size > MAX_PAYLOAD {
            return Err(fail(
                "",
                format!("{} bytes: a frame carries at most {MAX_PAYLOAD}", p.size),
            ));
        }
        let mut data = vec![0u8; p.size];
        let mut switch: Option<u64> = None;
        let mut pending = Vec::new();
        for &(name, v) in values {
            let Some((_, layout, mux_value)) = p.signals.iter().find(|s| s.0 == name) else {
                return Err(DbcError::EncodeUnknownSignal {
                    message: message.to_owned(),
                    signal: name.to_owned(),
                });
            };
            let layout = layout.as_ref().map_err(|r| fail(name, r.clone()))?;
            if layout.need > p.size {
                return Err(fail(
                    name,
                    format!("needs {} bytes; the message has {}", layout.need, p.size),
                ));
            }
            let raw = layout.to_raw(v).map_err(|r| fail(name, r))?;
            if p.mux_name.as_deref() == Some(name) {
                switch = Some(raw as u64);
            }
            pending.push((name, layout, raw, *mux_value));
        }
        for (name, layout, raw, mux_value) in pending {
            if let Some(m) = mux_value {
                if switch != Some(m) {
                    return Err(fail(
                        name,
                        format!("is sent under multiplexer value {m}: set the switch to it"),
                    ));
                }
            }
            layout.write_raw(&mut data, raw);
        }
        let mut flags = 0;
        if p.extended {
            flags |= can_flag::EXTENDED;
        }
        if p.size > 8 {
            flags |= can_flag::FD;
        }
        Ok(CanFrame {
            interface: String::new(),
            id: p.id,
            flags,
            data,
            t_ns: 0,
            hw_t_ns: None,
        })
    }
}

/// The decoder's and encoder's view of one DBC message, before any mapping.
fn plan(m: &DbcMessage) -> Plan {
    let (id, extended) = id_parts(m.message.id);
    let mut mux = None;
    let mut mux_name = None;
    let mut switches = 0;
    let mut mux_values = BTreeSet::new();
    let mut signals = Vec::new();
    for s in &m.message.signals {
        let layout = Layout::new(s, m.float_signals.contains(&s.name));
        let mux_value = match s.multiplexer_indicator {
            MultiplexIndicator::Multiplexor => {
                switches += 1;
                mux = layout.clone().ok();
                mux_name = Some(s.name.clone());
                None
            }
            MultiplexIndicator::MultiplexorAndMultiplexedSignal(v) => {
                switches += 1;
                mux_values.insert(v);
                Some(v)
            }
            MultiplexIndicator::MultiplexedSignal(v) => {
                mux_values.insert(v);
                Some(v)
            }
            MultiplexIndicator::Plain => None,
        };
        signals.push((s.name.clone(), layout, mux_value));
    }
    Plan {
        name: m.message.name.clone(),
        id,
        extended,
        size: m.message.size.min(u64::from(u32::MAX)) as usize,
        mux_name,
        mux,
        extended_mux: switches > 1,
        mux_values,
        signals,
        mapped: Vec::new(),
        need: 0,
        cycle_time_ms: m.cycle_time_ms,
    }
}

/// The `GenMsgCycleTime` of a message (ms): its own value, else the attribute's default; none
/// when neither is a positive number (0 is the usual default of event-driven messages).
fn cycle_time_ms(dbc: &can_dbc::Dbc, id: &can_dbc::MessageId) -> Option<f64> {
    const NAME: &str = "GenMsgCycleTime";
    let number = |v: &can_dbc::AttributeValue| match v {
        can_dbc::AttributeValue::Uint(u) => Some(*u as f64),
        can_dbc::AttributeValue::Int(i) => Some(*i as f64),
        can_dbc::AttributeValue::Double(d) => Some(*d),
        can_dbc::AttributeValue::String(_) => None,
    };
    let own = dbc
        .attribute_values_message
        .iter()
        .find(|a| a.name == NAME && a.message_id == *id)
        .map(|a| &a.value);
    let default = dbc
        .attribute_defaults
        .iter()
        .find(|a| a.name == NAME)
        .map(|a| &a.value);
    own.or(default)
        .and_then(number)
        .filter(|ms| ms.is_finite() && *ms > 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One message with one signal per bit layout under test.
    const LAYOUTS: &str = r#"VERSION ""

BU_: A

BO_ 1 LAYOUTS: 8 A
 SG_ Intel6 : 12|6@1+ (1,0) [0|63] "" A
 SG_ Motorola6 : 36|6@0+ (1,0) [0|63] "" A
 SG_ MotorolaSigned : 55|16@0- (0.5,10) [0|0] "" A
"#;

    fn layouts() -> Vec<(String, Layout)> {
        let dbc = Dbc::parse(LAYOUTS, Path::new("layouts.dbc")).unwrap();
        let p = plan(&dbc.messages[0]);
        p.signals
            .into_iter()
            .map(|(n, l, _)| (n, l.unwrap()))
            .collect()
    }

    #[test]
    fn intel_bits_count_upwards_from_the_start_bit() {
        let l = &layouts()[0].1;
        // Bits 12..=17, least significant first: 12..=15 are bits 4..=7 of byte 1, 16 and 17
        // are bits 0 and 1 of byte 2.
        assert_eq!(l.bits, vec![17, 16, 15, 14, 13, 12]);
        assert_eq!(l.need, 3);
        // Raw 45 = 0b101101: bits 12, 14, 15 and 17 are set, so byte 1 is 0xD0 and byte 2 is
        // 0x02.
        let data = [0, 0xD0, 0x02, 0, 0, 0, 0, 0];
        assert_eq!(l.raw(&data), 45);
        let mut back = [0u8; 8];
        l.write_raw(&mut back, 45);
        assert_eq!(back, data);
    }

    #[test]
    fn motorola_bits_run_down_and_on_to_the_next_byte() {
        let l = &layouts()[1].1;
        // The start bit 36 is bit 4 of byte 4 and the most significant; the signal runs down
        // to bit 0 of byte 4 (32), then continues at bit 7 of byte 5 (47).
        assert_eq!(l.bits, vec![36, 35, 34, 33, 32, 47]);
        assert_eq!(l.need, 6);
        // Raw 45 = 0b101101: bits 36, 34, 33 and 47 are set, so byte 4 is 0x16 and byte 5 is
        // 0x80.
        let data = [0, 0, 0, 0, 0x16, 0x80, 0, 0];
        assert_eq!(l.raw(&data), 45);
        let mut back = [0u8; 8];
        l.write_raw(&mut back, 45);
        assert_eq!(back, data);
    }

    #[test]
    fn motorola_signed_with_factor_and_offset() {
        let l = &layouts()[2].1;
        // Start bit 55 is bit 7 of byte 6: the signal is bytes 6 and 7, most significant first.
        assert_eq!(l.need, 8);
        // 0xFF38 is -200 in 16 bits; -200 * 0.5 + 10 = -90.
        let data = [0, 0, 0, 0, 0, 0, 0xFF, 0x38];
        assert_eq!(l.physical(&data), -90.0);
        // A range of [0, 0] means none was given.
        assert!(!l.out_of_range(-90.0));
        assert_eq!(l.to_raw(-90.0).unwrap(), -200);
        assert_eq!(l.to_raw(1e9).unwrap(), 32767);
        assert_eq!(l.to_raw(-1e9).unwrap(), -32768);
        assert!(l.to_raw(f64::NAN).is_err());
    }

    #[test]
    fn a_64_bit_signal_keeps_every_bit() {
        let text = "VERSION \"\"\n\nBU_: A\n\nBO_ 2 WIDE: 8 A\n \
                    SG_ U : 0|64@1+ (1,0) [0|0] \"\" A\n SG_ S : 7|64@0- (1,0) [0|0] \"\" A\n";
        let dbc = Dbc::parse(text, Path::new("wide.dbc")).unwrap();
        let p = plan(&dbc.messages[0]);
        let u = p.signals[0].1.as_ref().unwrap();
        let s = p.signals[1].1.as_ref().unwrap();
        let data = [0xFF; 8];
        assert_eq!(u.raw(&data), u64::MAX);
        assert_eq!(s.integer(s.raw(&data)), -1);
        let (lo, hi) = s.raw_limits();
        assert_eq!((lo, hi), (i128::from(i64::MIN), i128::from(i64::MAX)));
        // Saturation keeps the sign of a huge value instead of wrapping.
        assert_eq!(s.to_raw(1e30).unwrap(), hi);
        assert_eq!(u.to_raw(1e30).unwrap(), i128::from(u64::MAX));
        let mut back = [0u8; 8];
        s.write_raw(&mut back, hi);
        assert_eq!(back, [0x7F, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]);
    }

    #[test]
    fn signals_that_cannot_be_decoded_say_why() {
        let text = "VERSION \"\"\n\nBU_: A\n\nBO_ 3 BAD: 8 A\n \
                    SG_ Zero : 0|0@1+ (1,0) [0|0] \"\" A\n \
                    SG_ Far : 510|8@1+ (1,0) [0|0] \"\" A\n \
                    SG_ Off : 511|16@0+ (1,0) [0|0] \"\" A\n";
        let dbc = Dbc::parse(text, Path::new("bad.dbc")).unwrap();
        let p = plan(&dbc.messages[0]);
        for (name, layout, _) in &p.signals {
            assert!(layout.is_err(), "{name}");
        }
    }

    #[test]
    fn float_signals_are_refused_by_name() {
        let text = "VERSION \"\"\n\nBU_: A\n\nBO_ 4 F: 4 A\n \
                    SG_ X : 0|32@1+ (1,0) [0|0] \"\" A\n\nSIG_VALTYPE_ 4 X : 1;\n";
        let dbc = Dbc::parse(text, Path::new("float.dbc")).unwrap();
        assert_eq!(dbc.messages[0].float_signals, ["X"]);
        let p = plan(&dbc.messages[0]);
        assert!(p.signals[0].1.as_ref().unwrap_err().contains("IEEE float"));
    }

    #[test]
    fn the_line_is_read_from_a_parser_message() {
        assert_eq!(line_col("Pos((12, 5))"), Some((12, 5)));
        assert_eq!(line_col("Span((3, 1), (3, 9))"), Some((3, 1)));
        assert_eq!(line_col("no position"), None);
        let e = Dbc::parse("VERSION \"\"\n\nBU_: A\nBO_ x\n", Path::new("x.dbc")).unwrap_err();
        assert_eq!(e.to_string(), "x.dbc:4:5: expected message_id in `BO_ x`");
    }
}
