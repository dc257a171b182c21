//! An in-process CAN bus for machines whose kernel has no CAN, and for tests.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use tokio::sync::broadcast;

use super::{realtime_now_ns, wire_id, CanError};
use crate::record::CanFrame;

/// How many frames a receiver may fall behind before it misses the oldest ones.
pub const DEFAULT_BUS_CAPACITY: usize = 4096;

#[derive(Clone)]
enum BusMsg {
    Frame(CanFrame),
    Down,
}

struct BusInner {
    name: String,
    tx: broadcast::Sender<BusMsg>,
    up: AtomicBool,
}

/// An in-process CAN bus: every frame a [`super::CanTx`] of the bus sends reaches every
/// [`super::CanRx`] of the same bus that was open at the time, stamped with CLOCK_REALTIME at
/// send as the kernel would stamp it at receive. The sender's [`CanFrame::hw_t_ns`] reaches the
/// receivers unchanged: the bus stands for an adapter with a hardware clock, whose stamp the
/// sender (the simulated rig) knows. A receiver that falls more than the bus's
/// capacity behind misses the oldest frames, which it counts ([`super::CanRx::lagged`]); the
/// sender never blocks.
///
/// [`InProcessBus::set_up`] takes the bus down and up like `ip link set ... down/up`: open
/// receivers see one [`CanError::LinkDown`], and opening or sending fails while it is down.
#[derive(Clone)]
pub struct InProcessBus {
    inner: Arc<BusInner>,
}

impl fmt::Debug for InProcessBus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("InProcessBus")
            .field("name", &self.inner.name)
            .field("up", &self.is_up())
            .field("receivers", &self.inner.tx.receiver_count())
            .finish()
    }
}

impl InProcessBus {
    /// A bus named like an interface, with [`DEFAULT_BUS_CAPACITY`].
    pub fn new(name: &str) -> Self {
        Self::with_capacity(name, DEFAULT_BUS_CAPACITY)
    }

    /// A bus whose receivers may fall `capacity` frames behind (at least 1).
    pub fn with_capacity(name: &str, capacity: usize) -> Self {
        let (tx, _) = broadcast::channel(capacity.max(1));
        InProcessBus {
            inner: Arc::new(BusInner {
                name: name.to_string(),
                tx,
                up: AtomicBool::new(true),
            }),
        }
    }

    /// The bus's name, used as the frames' interface.
    pub fn name(&self) -> &str {
        &self.inner.name
    }

    /// Whether the bus is up.
    pub fn is_up(&self) -> bool {
        self.inner.up.load(Ordering::SeqCst)
    }

    /// How many receivers are open on the bus.
    pub fn receiver_count(&self) -> usize {
        self.inner.tx.receiver_count()
    }

    /// Takes the bus down or brings it up again.
    pub fn set_up(&self, up: bool) {
        let was = self.inner.up.swap(up, Ordering::SeqCst);
        if was && !up {
            // No receiver open is fine: there is nobody to tell.
            let _ = self.inner.tx.send(BusMsg::Down);
        }
    }

    fn down_error(&self, what: &str) -> CanError {
        CanError::LinkDown {
            interface: self.inner.name.clone(),
            reason: format!("{what}: the in-process bus is down"),
        }
    }

    pub(super) fn subscribe(&self) -> Result<BusRx, CanError> {
        if !self.is_up() {
            return Err(self.down_error("open"));
        }
        Ok(BusRx {
            bus: self.clone(),
            rx: self.inner.tx.subscribe(),
            lagged: 0,
            lost: false,
        })
    }

    pub(super) fn send(&self, frame: &CanFrame) -> Result<(), CanError> {
        wire_id(&self.inner.name, frame)?;
        if !self.is_up() {
            return Err(self.down_error("send"));
        }
        let stamped = CanFrame {
            interface: self.inner.name.clone(),
            id: frame.id,
            flags: frame.flags,
            data: frame.data.clone(),
            t_ns: realtime_now_ns(),
            hw_t_ns: frame.hw_t_ns,
        };
        // A bus without receivers drops the frame, like a bus nobody listens to.
        let _ = self.inner.tx.send(BusMsg::Frame(stamped));
        Ok(())
    }
}

/// The receiving end of an [`InProcessBus`].
pub(super) struct BusRx {
    bus: InProcessBus,
    rx: broadcast::Receiver<BusMsg>,
    lagged: u64,
    /// The link loss was reported: frames queued behind it belong to the bus's next life.
    lost: bool,
}

impl BusRx {
    pub(super) async fn recv(&mut self) -> Result<CanFrame, CanError> {
        loop {
            match self.rx.recv().await {
                Ok(BusMsg::Frame(frame)) => return Ok(frame),
                Ok(BusMsg::Down) => {
                    self.lost = true;
                    return Err(self.bus.down_error("receive"));
                }
                Err(broadcast::error::RecvError::Lagged(n)) => self.lagged += n,
                Err(broadcast::error::RecvError::Closed) => {
                    // The receiver holds the bus, so its sender outlives it; should it close
                    // all the same, it is a lost link, not a reason to panic.
                    return Err(self.bus.down_error("receive (bus closed)"));
                }
            }
        }
    }

    pub(super) fn try_recv(&mut self) -> Option<Result<CanFrame, CanError>> {
        if self.lost {
            return None;
        }
        loop {
            match self.rx.try_recv() {
                Ok(BusMsg::Frame(frame)) => return Some(Ok(frame)),
                Ok(BusMsg::Down) => {
                    self.lost = true;
                    return Some(Err(self.bus.down_error("receive")));
                }
                Err(broadcast::error::TryRecvError::Empty) => return None,
                Err(broadcast::error::TryRecvError::Lagged(n)) => self.lagged += n,
                Err(broadcast::error::TryRecvError::Closed) => {
                    return Some(Err(self.bus.down_error("receive (bus closed)")))
                }
            }
        }
    }

    pub(super) fn interface(&self) -> &str {
        self.bus.name()
    }

    pub(super) fn lagged(&self) -> u64 {
        self.lagged
    }
}
