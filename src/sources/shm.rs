//! Shared-memory source: sample and encoder blocks from a DAQ front end over iceoryx2.
//!
//! A DAQ front end (or `frictiond sim`) publishes each [`Record::Samples`] and
//! [`Record::Encoder`] as one block on an iceoryx2 publish-subscribe service whose payload is a
//! dynamic `[u8]` slice. The daemon subscribes, validates every block and turns it back into the
//! same [`Record`]; a bad block is dropped and counted, a sequence gap is counted, neither is
//! fatal ([`ShmCounters`]).
//!
//! # Block layout (format version 1)
//!
//! All fields are native little-endian (the only byte order the rigs run); a block needs no
//! alignment, since it is read byte by byte. The fixed header is [`BlockHeader`], 64 bytes:
//!
//! | offset | size | field | meaning |
//! |---:|---:|---|---|
//! | 0 | 4 | `magic` | `FRSB` |
//! | 4 | 2 | `version` | [`FORMAT_VERSION`] (1) |
//! | 6 | 2 | `kind` | 1 angle-clocked samples, 2 time-based samples, 3 encoder edges |
//! | 8 | 8 | `seq` | `u64` sequence number, +1 per block within a stream |
//! | 16 | 8 | `first` | `u64` first edge (kinds 1 and 3) or first sample index (kind 2, written 0) |
//! | 24 | 8 | `t0_ns` | `i64` time of the first sample (kind 2), else 0 |
//! | 32 | 8 | `dt_ns` | `i64` sample interval (kind 2), else 0 |
//! | 40 | 4 | `channel_count` | `u32` C, number of channels (0 for kind 3) |
//! | 44 | 4 | `samples_per_channel` | `u32` N, samples per channel, or edges for kind 3 |
//! | 48 | 4 | `total_len` | `u32` length of the whole block, header included |
//! | 52 | 12 | `reserved` | written 0, ignored |
//!
//! Sample blocks (kinds 1 and 2) continue at offset 64 with C `u16` channel ids (indices into
//! the config's `channels` list), zero-padded to a multiple of 4 bytes, then C × N `f32`
//! samples, channel-major (all N samples of the first channel, then the next). Their length is
//! `64 + ceil(2C / 4) * 4 + 4CN`.
//!
//! Encoder blocks (kind 3) continue at offset 64 with N `i64` edge timestamps (ns) and then N
//! `u8` marks ([`crate::record::mark`]). Their length is `64 + 9N`.
//!
//! # Streams and sequence numbers
//!
//! Two streams share one service: sample blocks (kinds 1 and 2, numbered by the record's own
//! `seq`) and encoder blocks (kind 3, numbered by the publisher from 0, since the record model
//! has no sequence number for them). The subscriber expects each stream's `seq` to increase by
//! exactly one; the first block of a stream sets the baseline.
//!
//! # Where iceoryx2 keeps its files
//!
//! iceoryx2 keeps its service and node files under a root directory (by default
//! `/tmp/iceoryx2/`) and the payload segments in `/dev/shm`. A systemd unit with `PrivateTmp=`
//! or `DynamicUser=` (which implies `RemoveIPC=yes`) cuts the daemon off from its front end or
//! removes live segments. Both sides must therefore use one root outside a private `/tmp`:
//! pass the same `root` to [`ShmPublisher::with_root`] and [`ShmSubscriber::with_root`], and
//! keep `RemoveIPC=no`. The root directory must exist. [`ShmPublisher::new`] and
//! [`ShmSubscriber::new`] use iceoryx2's default root.
//!
//! # Stale resources
//!
//! A crashed process leaves its node and port resources behind. Every publisher and subscriber
//! removes the resources of dead nodes when it starts (`Node::try_cleanup_dead_nodes`); the
//! number removed is in [`ShmCounters::stale_nodes_removed`].

mod codec;

use std::time::Duration;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

pub use codec::{
    decode_block, decode_header, decode_with_header, encode_block, encoded_len, BlockHeader,
    FORMAT_VERSION, HEADER_LEN, KIND_ANGLE, KIND_ENCODER, KIND_TIME, MAGIC,
};

use crate::record::Record;

/// The iceoryx2 service flavour: inter-process, with ports that may move between threads.
type Svc = ipc_threadsafe::Service;

/// How many blocks a subscriber's queue holds before the oldest is overwritten (and the loss
/// shows as a sequence gap). The publisher never blocks. 512 blocks are 2.5 s at the heaviest
/// rig's rate (4 cylinders, 0.5 deg, 6000 rpm: 200 blocks/s) and 256 ms at ten times it; with
/// 64 the load bench lost blocks whenever other processes kept the shared-memory thread off
/// both cores for longer than 32 ms.
pub const SUBSCRIBER_BUFFER: usize = 512;
/// How many subscribers a service admits (the daemon plus monitors).
pub const MAX_SUBSCRIBERS: usize = 4;
/// How many publishers a service admits.
pub const MAX_PUBLISHERS: usize = 4;

/// What can go wrong with a block or the shared-memory transport.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    #[error("block is {actual} bytes, expected {expected}")]
    Length { expected: usize, actual: usize },
    #[error("bad block magic {actual:?}, expected {expected:?}")]
    BadMagic { expected: [u8; 4], actual: [u8; 4] },
    #[error("block format version {actual}, expected {expected}")]
    Version { expected: u16, actual: u16 },
    #[error("unknown block kind {kind}, expected 1 (angle), 2 (time) or 3 (encoder)")]
    UnknownKind { kind: u16 },
    #[error("block claims {actual} channels, expected at most {expected}")]
    ChannelCount { expected: u32, actual: u32 },
    #[error("record has {actual} values, expected {expected}")]
    DataLength { expected: usize, actual: usize },
    #[error("{what} {actual} exceeds the maximum {max}")]
    TooLarge {
        what: &'static str,
        max: u64,
        actual: u64,
    },
    #[error("{kind} records have no shared-memory block form")]
    Unsupported { kind: &'static str },
    #[error("invalid iceoryx2 {what} {value:?}: {detail}")]
    Name {
        what: &'static str,
        value: String,
        detail: String,
    },
    #[error("iceoryx2 {op} failed: {detail}")]
    Ipc { op: &'static str, detail: String },
}

/// Wraps an iceoryx2 error (they are `Debug`, not all `Display`) with the operation it ended.
fn ipc<E: std::fmt::Debug>(op: &'static str) -> impl FnOnce(E) -> ShmError {
    move |e| ShmError::Ipc {
        op,
        detail: format!("{e:?}"),
    }
}

/// Counts of what a subscriber saw; none of these is fatal.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ShmCounters {
    /// Valid blocks turned into records.
    pub blocks: u64,
    /// Blocks dropped for a bad header or body (magic, length, kind, channel count).
    pub bad_blocks: u64,
    /// Blocks dropped for a format version other than [`FORMAT_VERSION`].
    pub version_mismatches: u64,
    /// Times a stream's sequence number jumped forward by more than one.
    pub seq_gaps: u64,
    /// Blocks missing in those gaps, summed.
    pub missed_blocks: u64,
    /// Times a stream's sequence number repeated or went back (a restarted publisher).
    pub seq_resets: u64,
    /// Dead iceoryx2 nodes whose resources were removed at start.
    pub stale_nodes_removed: u64,
    /// Times the last publisher went away (a DAQ front end that stopped or died).
    pub publisher_losses: u64,
    /// Dead nodes removed while running (publishers that died).
    pub dead_nodes_removed: u64,
}

/// A change in the publishers a subscriber sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PublisherChange {
    /// A publisher is connected where there was none.
    Connected { publishers: usize },
    /// The last publisher went away; `dead_nodes_removed` of them had died without cleanup.
    Lost { dead_nodes_removed: u64 },
}

/// The iceoryx2 node configuration with an optional root directory.
fn node(root: Option<&std::path::Path>) -> Result<(Node<Svc>, u64), ShmError> {
    let mut config = Config::default();
    if let Some(root) = root {
        let text = root.to_string_lossy();
        let mut text = text.into_owned();
        if !text.ends_with('/') {
            text.push('/');
        }
        let path = Path::new(text.as_bytes()).map_err(|e| ShmError::Name {
            what: "root path",
            value: text.clone(),
            detail: format!("{e:?}"),
        })?;
        config.global.set_root_path(&path);
    }
    // Dead nodes are cleaned up explicitly below, so that the number removed can be reported.
    config.global.node.cleanup_dead_nodes_on_creation = false;
    let node = NodeBuilder::new()
        .config(&config)
        // The daemon handles SIGINT and SIGTERM itself.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(ipc("node creation"))?;
    let cleaned = node.try_cleanup_dead_nodes();
    Ok((node, cleaned.cleanups))
}

/// Opens (or creates) the block service with the settings both sides agree on.
fn open_service(
    node: &Node<Svc>,
    service_name: &str,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], ()>, ShmError>
{
    let name = ServiceName::new(service_name).map_err(|e| ShmError::Name {
        what: "service name",
        value: service_name.to_string(),
        detail: format!("{e:?}"),
    })?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_publishers(MAX_PUBLISHERS)
        .history_size(0)
        .open_or_create()
        .map_err(ipc("service open"))
}

/// Publishes sample and encoder records as blocks.
pub struct ShmPublisher {
    publisher: Publisher<Svc, [u8], ()>,
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], ()>,
    max_block_bytes: usize,
    encoder_seq: u64,
    stale_nodes_removed: u64,
    // The node owns the service and ports; it is dropped last.
    _node: Node<Svc>,
}

impl std::fmt::Debug for ShmPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmPublisher")
            .field("max_block_bytes", &self.max_block_bytes)
            .field("encoder_seq", &self.encoder_seq)
            .finish_non_exhaustive()
    }
}

impl ShmPublisher {
    /// A publisher on `service_name` for blocks of at most `max_block_bytes`, under iceoryx2's
    /// default root.
    pub fn new(service_name: &str, max_block_bytes: usize) -> Result<ShmPublisher, ShmError> {
        ShmPublisher::with_root(service_name, max_block_bytes, None)
    }

    /// A publisher with an explicit iceoryx2 root directory (see the module docs).
    pub fn with_root(
        service_name: &str,
        max_block_bytes: usize,
        root: Option<&std::path::Path>,
    ) -> Result<ShmPublisher, ShmError> {
        let (node, stale_nodes_removed) = node(root)?;
        let service = open_service(&node, service_name)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_block_bytes.max(HEADER_LEN))
            .allocation_strategy(AllocationStrategy::Static)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(ipc("publisher creation"))?;
        Ok(ShmPublisher {
            publisher,
            service,
            max_block_bytes: max_block_bytes.max(HEADER_LEN),
            encoder_seq: 0,
            stale_nodes_removed,
            _node: node,
        })
    }

    /// Dead nodes whose resources were removed when this publisher started.
    pub fn stale_nodes_removed(&self) -> u64 {
        self.stale_nodes_removed
    }

    /// The subscribers connected to the service now: a front end can wait for the daemon
    /// before it publishes, since blocks sent to no subscriber are gone.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Publishes one sample or encoder record, encoded straight into a loaned shared-memory
    /// slice.
    pub fn publish(&mut self, record: &Record) -> Result<(), ShmError> {
        let len = encoded_len(record)?;
        if len > self.max_block_bytes {
            return Err(ShmError::TooLarge {
                what: "block length",
                max: self.max_block_bytes as u64,
                actual: len as u64,
            });
        }
        let mut sample = self.publisher.loan_slice(len).map_err(ipc("loan"))?;
        codec::encode_into(record, self.encoder_seq, sample.payload_mut())?;
        sample.send().map_err(ipc("send"))?;
        if matches!(record, Record::Encoder(_)) {
            self.encoder_seq += 1;
        }
        Ok(())
    }

    /// Publishes raw bytes as one block, unchecked: for tests and tools that must put a
    /// malformed block on the wire.
    pub fn publish_raw(&mut self, bytes: &[u8]) -> Result<(), ShmError> {
        if bytes.len() > self.max_block_bytes {
            return Err(ShmError::TooLarge {
                what: "block length",
                max: self.max_block_bytes as u64,
                actual: bytes.len() as u64,
            });
        }
        let sample = self
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(ipc("loan"))?;
        sample.write_from_slice(bytes).send().map_err(ipc("send"))?;
        Ok(())
    }
}

/// The last sequence number seen on each stream.
#[derive(Debug, Default, Clone, Copy)]
struct SeqTracker {
    samples: Option<u64>,
    encoder: Option<u64>,
}

/// Receives blocks, validates them and turns them into records.
pub struct ShmSubscriber {
    subscriber: Subscriber<Svc, [u8], ()>,
    counters: ShmCounters,
    last: SeqTracker,
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], ()>,
    /// Publishers connected at the last [`ShmSubscriber::watch_publishers`].
    publishers: usize,
    node: Node<Svc>,
}

impl std::fmt::Debug for ShmSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmSubscriber")
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

impl ShmSubscriber {
    /// A subscriber on `service_name` under iceoryx2's default root.
    pub fn new(service_name: &str) -> Result<ShmSubscriber, ShmError> {
        ShmSubscriber::with_root(service_name, None)
    }

    /// A subscriber with an explicit iceoryx2 root directory (see the module docs).
    pub fn with_root(
        service_name: &str,
        root: Option<&std::path::Path>,
    ) -> Result<ShmSubscriber, ShmError> {
        let (node, stale_nodes_removed) = node(root)?;
        let service = open_service(&node, service_name)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(SUBSCRIBER_BUFFER)
            .create()
            .map_err(ipc("subscriber creation"))?;
        Ok(ShmSubscriber {
            subscriber,
            counters: ShmCounters {
                stale_nodes_removed,
                ..ShmCounters::default()
            },
            last: SeqTracker::default(),
            service,
            publishers: 0,
            node,
        })
    }

    /// Looks at the publishers of the service: removes the resources of publishers whose
    /// process died (so a restarted front end finds a clean service) and reports when the
    /// last publisher went away or a first one came. Call it now and then (every second).
    pub fn watch_publishers(&mut self) -> Option<PublisherChange> {
        use iceoryx2::service::port_factory::PortFactory as _;
        let cleaned = self.node.try_cleanup_dead_nodes().cleanups;
        self.counters.dead_nodes_removed += cleaned;
        let now = self.service.dynamic_config().number_of_publishers();
        let before = std::mem::replace(&mut self.publishers, now);
        match (before, now) {
            (0, n) if n > 0 => Some(PublisherChange::Connected { publishers: n }),
            (b, 0) if b > 0 => {
                self.counters.publisher_losses += 1;
                Some(PublisherChange::Lost {
                    dead_nodes_removed: cleaned,
                })
            }
            _ => None,
        }
    }

    /// What this subscriber has seen so far.
    pub fn counters(&self) -> ShmCounters {
        self.counters
    }

    /// Appends every valid block that is waiting to `out`, without blocking, and returns how
    /// many records it appended. Bad blocks are dropped and counted; only a failure of
    /// iceoryx2 itself is an error.
    pub fn try_recv(&mut self, out: &mut Vec<Record>) -> Result<usize, ShmError> {
        let mut n = 0;
        while let Some(sample) = self.subscriber.receive().map_err(ipc("receive"))? {
            match decode_with_header(sample.payload()) {
                Ok((header, record)) => {
                    self.track_seq(&header);
                    self.counters.blocks += 1;
                    out.push(record);
                    n += 1;
                }
                Err(ShmError::Version { .. }) => self.counters.version_mismatches += 1,
                Err(_) => self.counters.bad_blocks += 1,
            }
        }
        Ok(n)
    }

    /// Like [`try_recv`](Self::try_recv), but waits up to `timeout` for at least one record.
    pub fn recv_timeout(
        &mut self,
        out: &mut Vec<Record>,
        timeout: Duration,
    ) -> Result<usize, ShmError> {
        let start = std::time::Instant::now();
        loop {
            let n = self.try_recv(out)?;
            if n > 0 || start.elapsed() >= timeout {
                return Ok(n);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// Checks a valid block's sequence number against its stream's last one.
    fn track_seq(&mut self, h: &BlockHeader) {
        let last = if h.kind == KIND_ENCODER {
            &mut self.last.encoder
        } else {
            &mut self.last.samples
        };
        if let Some(prev) = *last {
            match h.seq.checked_sub(prev) {
                Some(1) => {}
                Some(0) | None => self.counters.seq_resets += 1,
                Some(d) => {
                    self.counters.seq_gaps += 1;
                    self.counters.missed_blocks += d - 1;
                }
            }
        }
        *last = Some(h.seq);
    }
}
