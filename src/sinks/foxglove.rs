//! The Foxglove WebSocket server of the daemon (`[foxglove]`): the recording's topics live, so
//! the Foxglove app connects with the layouts it uses for recordings.
//!
//! ```text
//!  core thread ── FoxgloveFeed::record / result / trace ──► foxglove RawChannel::log
//!     (encodes only for a channel that has a subscriber)        │ per client: bounded queue
//!                                                               ▼
//!                       frictiond-foxglove runtime: one task per client writes its socket
//! ```
//!
//! Built on the official SDK (the `foxglove` crate, its `websocket` feature). Every topic of
//! [`codec::TOPICS`] is one channel with the recording's schema name, schema encoding, schema
//! data (the raw topics' protobuf descriptor set, the results' JSON Schema) and message
//! encoding, and every payload is the recording's bytes
//! ([`codec::encode_into`], [`codec::encode_result`], [`codec::encode_trace`]). A message's
//! timestamp is the `log_time` the recorder gives it ([`MessageClock`]): the record's own time,
//! `t_end_ns` for results and traces.
//!
//! The server speaks the SDK's subprotocols `foxglove.sdk.v1` (schemas inline in `advertise`)
//! and `foxglove.sdk.v1.1`; it refuses the old `foxglove.websocket.v1` of the ws-protocol
//! servers. It runs on its own small tokio runtime (`frictiond-foxglove`, one worker).
//!
//! # Cost on the core thread
//!
//! A channel knows whether a client subscribed to it (`RawChannel::has_sinks`, an atomic
//! load); without one, [`FoxgloveFeed`] only updates the record clock and counts the message
//! as skipped ([`FeedCounts`]), so a server nobody watches costs no encoding. With a
//! subscriber, the payload is encoded into a reused buffer and handed to the SDK, which copies
//! it into one WebSocket frame per subscribed client and puts that on the client's queue with
//! a non-blocking `try_send`: the core thread never waits for a socket.
//!
//! # Slow clients (what the SDK does)
//!
//! Each client has a bounded data queue of `message_backlog_size` messages (the SDK's default,
//! 1024, which this module keeps). When it is full, the SDK drops the *oldest* queued message
//! to make room (it tries 10 times, and drops the new message if the queue is still full; it
//! logs "outbox for client … full" at most every 30 s, and counts nothing we could read), so a
//! slow client gets the newest data with gaps and the server's memory stays bounded (1024
//! messages a client, whatever their size: the raw blocks come to about 17 kB a revolution,
//! one undecimated trace to some 30 kB); the client is not
//! disconnected for it. `demo --fast` produces far faster than real time, so a client of it
//! sees such gaps. Only if its separate control queue (advertisements,
//! status, same size) overflows is the client disconnected. There is no send timeout: a
//! client that stops reading just keeps a full queue until it goes away.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use thiserror::Error;

use crate::recording::codec::{self, TOPICS};
use crate::recording::writer::{log_time, MessageClock};
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};
use crate::sequencer::Sequenced;

/// The validated `[foxglove]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct FoxgloveSpec {
    pub enabled: bool,
    pub listen: std::net::SocketAddr,
}

impl FoxgloveSpec {
    /// Whether only this machine can reach the server.
    pub fn is_loopback(&self) -> bool {
        self.listen.ip().is_loopback()
    }

    /// A warning for a listen address other machines can reach, if it is one.
    pub fn exposure_warning(&self) -> Option<String> {
        (self.enabled && !self.is_loopback()).then(|| {
            format!(
                "foxglove.listen = \"{}\" is not a loopback address: every topic, raw data included, is open to the network, without authentication",
                self.listen
            )
        })
    }
}

/// The name the server gives itself in `serverInfo`.
pub const SERVER_NAME: &str = "frictiond";

#[derive(Debug, Error)]
pub enum FoxgloveError {
    #[error("foxglove.listen = \"{addr}\": cannot listen: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot start the Foxglove runtime: {0}")]
    Runtime(std::io::Error),
    #[error("cannot start the Foxglove server: {0}")]
    Server(foxglove::FoxgloveError),
}

/// How the server runs.
#[derive(Debug, Clone)]
pub struct FoxgloveOptions {
    pub listen: SocketAddr,
}

impl FoxgloveOptions {
    /// The `[foxglove]` settings of a config.
    pub fn from_spec(spec: &FoxgloveSpec) -> FoxgloveOptions {
        FoxgloveOptions {
            listen: spec.listen,
        }
    }
}

/// A running server; [`FoxgloveServer::stop`] (or dropping it) ends it.
pub struct FoxgloveServer {
    addr: SocketAddr,
    handle: Option<foxglove::WebSocketServerHandle>,
    runtime: Option<tokio::runtime::Runtime>,
}

impl FoxgloveServer {
    /// The address the server listens on (with the port chosen for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The address to give the Foxglove app (`ws://ADDR/`).
    pub fn url(&self) -> String {
        format!("ws://{}/", self.addr)
    }

    /// The clients connected now.
    pub fn client_count(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// Closes the client connections and ends the runtime.
    pub fn stop(mut self) {
        self.shut_down();
    }

    fn shut_down(&mut self) {
        let Some(rt) = self.runtime.take() else {
            return;
        };
        if let Some(handle) = self.handle.take() {
            let wait = handle.stop();
            // Each client gets its close frame if it comes within the time; the rest are
            // aborted with the runtime.
            rt.block_on(async {
                let _ = tokio::time::timeout(Duration::from_millis(200), wait.wait()).await;
            });
        }
        rt.shutdown_timeout(Duration::from_millis(200));
    }
}

impl Drop for FoxgloveServer {
    fn drop(&mut self) {
        self.shut_down();
    }
}

/// Binds the listen address and starts the server on its own runtime; the feed is the core
/// thread's end.
pub fn start(options: &FoxgloveOptions) -> Result<(FoxgloveServer, FoxgloveFeed), FoxgloveError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("frictiond-foxglove")
        .enable_all()
        .build()
        .map_err(FoxgloveError::Runtime)?;
    // A context of our own: the channels are this server's only, not the SDK's global ones.
    let context = Context::new();
    let channels = TOPICS.map(|spec| {
        ChannelBuilder::new(spec.topic)
            .context(&context)
            .message_encoding(spec.message_encoding)
            .schema(Schema::new(
                spec.schema_name,
                spec.schema_encoding,
                spec.schema_data.bytes(),
            ))
            .build_raw()
    });
    let channels = match channels.into_iter().collect::<Result<Vec<_>, _>>() {
        Ok(c) => c,
        Err(e) => return Err(FoxgloveError::Server(e)),
    };
    let ip = options.listen.ip();
    // The SDK binds "HOST:PORT" as text, so an IPv6 host needs its brackets.
    let host = if ip.is_ipv6() {
        format!("[{ip}]")
    } else {
        ip.to_string()
    };
    let server = WebSocketServer::new()
        .name(SERVER_NAME)
        .context(&context)
        .bind(host, options.listen.port());
    // Started inside our runtime, the server spawns its tasks there.
    let handle = runtime.block_on(server.start()).map_err(|e| match e {
        foxglove::FoxgloveError::Bind(source) => FoxgloveError::Bind {
            addr: options.listen,
            source,
        },
        other => FoxgloveError::Server(other),
    })?;
    let addr = SocketAddr::new(ip, handle.port());
    Ok((
        FoxgloveServer {
            addr,
            handle: Some(handle),
            runtime: Some(runtime),
        },
        FoxgloveFeed {
            channels,
            _context: context,
            clock: MessageClock::default(),
            buf: Vec::new(),
            counts: FeedCounts::default(),
        },
    ))
}

/// What the feed did per topic, in the order of [`codec::TOPICS`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FeedCounts {
    /// Messages encoded and handed to the server (the topic had a subscriber).
    pub encoded: [u64; TOPICS.len()],
    /// Messages not encoded because no client was subscribed to the topic.
    pub skipped: [u64; TOPICS.len()],
}

impl FeedCounts {
    /// Messages encoded over all topics.
    pub fn total_encoded(&self) -> u64 {
        self.encoded.iter().sum()
    }

    /// Messages encoded on `topic` (0 for a topic that is not one of ours).
    pub fn encoded_on(&self, topic: &str) -> u64 {
        codec::topic_index(topic).map_or(0, |i| self.encoded[i])
    }

    /// Messages skipped on `topic` (0 for a topic that is not one of ours).
    pub fn skipped_on(&self, topic: &str) -> u64 {
        codec::topic_index(topic).map_or(0, |i| self.skipped[i])
    }
}

/// The core thread's end: hands records, results and traces to the subscribed clients
/// without waiting for any.
pub struct FoxgloveFeed {
    /// One channel per topic, in the order of [`codec::TOPICS`].
    channels: Vec<Arc<RawChannel>>,
    /// The channels live as long as their context.
    _context: Arc<Context>,
    clock: MessageClock,
    buf: Vec<u8>,
    counts: FeedCounts,
}

impl FoxgloveFeed {
    /// A raw record, on its topic with its sequence number.
    pub fn record(&mut self, s: &Sequenced) {
        // The clock sees every record, subscribed or not, so the times stay the recorder's.
        let t_ns = self.clock.raw(&s.record);
        let index = codec::topic_index_of(&s.record);
        if !self.subscribed(index) {
            return;
        }
        let mut buf = std::mem::take(&mut self.buf);
        codec::encode_into(s.seq, &s.record, &mut buf);
        self.log(index, t_ns, &buf);
        self.buf = buf;
    }

    /// A per-cycle result, on `/results/cycle` at its `t_end_ns`.
    pub fn result(&mut self, r: &CycleResult) {
        let t_ns = self.clock.note(r.t_end_ns);
        if self.subscribed(codec::CYCLE_INDEX) {
            self.log(codec::CYCLE_INDEX, t_ns, &codec::encode_result(r));
        }
    }

    /// A processed trace, on `/results/trace` at its `t_end_ns`.
    pub fn trace(&mut self, t: &ProcessedTrace) {
        let t_ns = self.clock.note(t.t_end_ns);
        if self.subscribed(codec::TRACE_INDEX) {
            self.log(codec::TRACE_INDEX, t_ns, &codec::encode_trace(t));
        }
    }

    /// An operating point, on `/results/operating_point` at its `t_end_ns`.
    pub fn point(&mut self, p: &OperatingPoint) {
        let t_ns = self.clock.note(p.t_end_ns);
        if self.subscribed(codec::POINT_INDEX) {
            self.log(codec::POINT_INDEX, t_ns, &codec::encode_point(p));
        }
    }

    /// Whether a client is subscribed to `topic` now (false for a topic that is not ours).
    pub fn has_subscriber(&self, topic: &str) -> bool {
        codec::topic_index(topic).is_some_and(|i| self.channels[i].has_sinks())
    }

    /// What the feed has encoded and skipped so far.
    pub fn counts(&self) -> FeedCounts {
        self.counts
    }

    /// Whether a client subscribed to topic `index`; counts the message as skipped if not.
    fn subscribed(&mut self, index: usize) -> bool {
        let yes = self.channels[index].has_sinks();
        if !yes {
            self.counts.skipped[index] += 1;
        }
        yes
    }

    fn log(&mut self, index: usize, t_ns: i64, payload: &[u8]) {
        self.counts.encoded[index] += 1;
        self.channels[index].log_with_meta(
            payload,
            PartialMetadata {
                log_time: Some(log_time(t_ns)),
            },
        );
    }
}
