//! The raw record model: exactly what arrived from a source, before any processing.
//!
//! Every source (simulator, CSV import, SocketCAN, iceoryx2 and MCAP replay) turns its
//! input into [`Record`]s. One sequence of records is what the pipeline core consumes and what
//! the logger writes, so a recording replays to the same results.

/// Bit flags of an encoder edge.
pub mod mark {
    /// The edge coincides with the once-per-revolution index pulse.
    pub const INDEX: u8 = 1;
    /// The edge coincides with the once-per-cycle cam (phase) signal.
    pub const CAM: u8 = 2;
}

/// A batch of consecutive encoder edges as counted by the DAQ front end.
///
/// Edge numbers count the edges the front end *received*: a pulse lost on the wire is simply
/// absent, so the numbering stays contiguous and the core finds the loss by counting edges
/// between index pulses.
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderBlock {
    /// Number of the first edge in this block.
    pub first_edge: u64,
    /// Timestamp of each edge (ns, the source's clock).
    pub t_ns: Vec<i64>,
    /// Flags of each edge ([`mark`]); same length as `t_ns`.
    pub marks: Vec<u8>,
}

/// How the samples of a block are clocked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SampleClock {
    /// One sample per encoder edge; sample `i` belongs to edge `first_edge + i`.
    Angle { first_edge: u64 },
    /// Equidistant in time: sample `i` was taken at `t0_ns + i * dt_ns`.
    Time { t0_ns: i64, dt_ns: i64 },
}

/// A block of samples of several channels, channel-major, in the sensor's raw unit.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleBlock {
    /// The publisher's block sequence number.
    pub seq: u64,
    pub clock: SampleClock,
    /// Index of each channel in the config's `channels` list.
    pub channels: Vec<u16>,
    pub samples_per_channel: usize,
    /// `channels.len() * samples_per_channel` values, channel after channel.
    pub data: Vec<f32>,
}

impl SampleBlock {
    /// The samples of the `k`-th channel of the block.
    pub fn channel(&self, k: usize) -> &[f32] {
        &self.data[k * self.samples_per_channel..(k + 1) * self.samples_per_channel]
    }
}

/// One slow value with its own timestamp (a decoded CAN signal: torque, temperature, ...).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScalarSample {
    pub t_ns: i64,
    /// Index in the config's `channels` list.
    pub channel: u16,
    /// Raw value, before the channel's gain and offset.
    pub value: f64,
}

/// Flag bits of a CAN frame.
pub mod can_flag {
    /// 29-bit extended identifier.
    pub const EXTENDED: u8 = 1;
    /// Remote transmission request.
    pub const RTR: u8 = 2;
    /// An error frame (the id carries the error class).
    pub const ERROR: u8 = 4;
    /// A CAN FD frame.
    pub const FD: u8 = 8;
    /// CAN FD bit rate switch.
    pub const BRS: u8 = 16;
    /// CAN FD error state indicator.
    pub const ESI: u8 = 32;
}

/// One CAN or CAN FD frame exactly as it arrived.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CanFrame {
    /// Interface name (`can0`, `vcan0`).
    pub interface: String,
    /// Identifier without flag bits.
    pub id: u32,
    /// [`can_flag`] bits.
    pub flags: u8,
    /// 0 to 8 bytes (classic) or up to 64 (FD).
    pub data: Vec<u8>,
    /// Kernel receive timestamp (ns, the sources' clock).
    pub t_ns: i64,
    /// Hardware timestamp of the adapter, where it has one (ns).
    pub hw_t_ns: Option<i64>,
}

/// Something an operator or the automation did: "operating point marked", a note.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OperatorEvent {
    pub t_ns: i64,
    /// A short machine-readable kind, e.g. `mark`, `note`, `recording_started`.
    pub kind: String,
    /// Free text.
    pub text: String,
}

/// One raw record.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    Encoder(EncoderBlock),
    Samples(SampleBlock),
    Scalar(ScalarSample),
    Can(CanFrame),
    Event(OperatorEvent),
}

impl Record {
    /// The record's own start time (ns): the first edge, the first sample, or its `t_ns`.
    /// `None` for an angle-clocked sample block, whose time is that of its first edge, and for
    /// an empty encoder block.
    pub fn start_ns(&self) -> Option<i64> {
        match self {
            Record::Encoder(b) => b.t_ns.first().copied(),
            Record::Samples(b) => match b.clock {
                SampleClock::Angle { .. } => None,
                SampleClock::Time { t0_ns, .. } => Some(t0_ns),
            },
            Record::Scalar(s) => Some(s.t_ns),
            Record::Can(f) => Some(f.t_ns),
            Record::Event(e) => Some(e.t_ns),
        }
    }

    /// The time at which the record was complete (ns): the last edge or sample of a block,
    /// else its `t_ns`. `None` where [`Record::start_ns`] is.
    pub fn end_ns(&self) -> Option<i64> {
        match self {
            Record::Encoder(b) => b.t_ns.last().copied(),
            Record::Samples(b) => match b.clock {
                SampleClock::Angle { .. } => None,
                SampleClock::Time { t0_ns, dt_ns } => {
                    Some(t0_ns + dt_ns * b.samples_per_channel.saturating_sub(1) as i64)
                }
            },
            _ => self.start_ns(),
        }
    }
}
