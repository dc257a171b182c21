//! SocketCAN source and sink: CAN and CAN FD frames from and to a kernel CAN interface, or an
//! in-process bus on machines whose kernel has no CAN.
//!
//! # Ports
//!
//! A [`CanPort`] names where frames come from and go to: a kernel interface (`can0`, `vcan0`)
//! or an [`InProcessBus`]. [`CanPort::open_rx`] gives a [`CanRx`] that receives classic and FD
//! frames and error frames of every class, each stamped with the kernel's receive time
//! (`SO_TIMESTAMPING`, software, CLOCK_REALTIME, put on the daemon's step-free host clock:
//! [`realtime_now_ns`]) and the adapter's hardware time where the driver gives one. Frames the kernel dropped because the socket's receive queue was full are
//! counted (`SO_RXQ_OVFL`, [`CanRx::rx_overflow`]). [`CanPort::open_tx`] gives a [`CanTx`]
//! that sends classic or FD frames by their [`can_flag`] bits; error-flag frames are allowed
//! (vcan passes them on like any other frame).
//!
//! # The source loop
//!
//! [`run_can_source`] receives until its shutdown future resolves and passes every frame on
//! as [`Record::Can`]. When the interface goes down (`ip link set can0 down`: the socket's
//! receive fails once with `ENETDOWN`) or disappears (`ENODEV`), it reports a
//! `can_link_down` [`OperatorEvent`], polls the interface's flags with exponential backoff
//! (100 ms doubling to 5 s) and reopens once the interface is up again, reporting
//! `can_link_up`. Only a kernel without CAN support (or a missing privilege) ends the loop
//! with an error. The counts go to a shared [`CanSourceCounters`].
//!
//! # Error frames
//!
//! [`classify_error`](crate::can_codec::error_class::classify_error) decodes an error frame's class bits and controller state after
//! `linux/can/error.h`; the source counts bus-off, error-passive and error-warning reports.

mod inprocess;
mod kernel;
mod source;

use std::io;
use std::sync::atomic::{AtomicU64, Ordering};

use thiserror::Error;

pub use inprocess::{InProcessBus, DEFAULT_BUS_CAPACITY};
pub use kernel::{
    interface_exists, interface_is_up, kernel_can_available, DEFAULT_RECV_BUFFER_BYTES,
};
pub use source::{run_can_source, BACKOFF_MAX, BACKOFF_START, EVENT_LINK_DOWN, EVENT_LINK_UP};

use crate::can_codec::{CAN_MAX_DATA, EXTENDED_ID_MAX, STANDARD_ID_MAX};
#[cfg(doc)]
use crate::record::OperatorEvent;
#[cfg(doc)]
use crate::record::Record;
use crate::record::{can_flag, CanFrame};

/// What went wrong on a CAN port.
#[derive(Debug, Error)]
pub enum CanError {
    /// The kernel offers no AF_CAN sockets (this machine's kernel, for one).
    #[error("the kernel offers no CAN sockets (socket(PF_CAN) failed: {source}); SocketCAN needs a kernel with CAN support")]
    Unsupported {
        #[source]
        source: io::Error,
    },
    /// The process may not open CAN sockets.
    #[error("{interface}: not permitted to open a CAN socket (needs CAP_NET_RAW): {source}")]
    PermissionDenied {
        interface: String,
        #[source]
        source: io::Error,
    },
    /// The interface does not exist or went away, or it is down. The source loop waits for it.
    #[error("{interface}: {reason}")]
    LinkDown { interface: String, reason: String },
    /// A frame that cannot be sent or was received malformed.
    #[error("{interface}: invalid CAN frame: {reason}")]
    InvalidFrame { interface: String, reason: String },
    /// Any other socket error.
    #[error("{interface}: {op} failed: {source}")]
    Io {
        interface: String,
        op: &'static str,
        #[source]
        source: io::Error,
    },
}

impl CanError {
    /// Whether the error means the link is gone for now (down, removed, absent), so waiting
    /// for the interface and reopening may help.
    pub fn is_link_loss(&self) -> bool {
        matches!(self, CanError::LinkDown { .. })
    }

    /// Whether retrying cannot help: no CAN in the kernel, or no permission.
    pub fn is_fatal(&self) -> bool {
        matches!(
            self,
            CanError::Unsupported { .. } | CanError::PermissionDenied { .. }
        )
    }
}

/// Where CAN frames come from and go to.
#[derive(Clone, Debug)]
pub enum CanPort {
    /// A kernel CAN interface (`can0`, `vcan0`).
    Kernel { interface: String },
    /// An in-process bus, for machines whose kernel has no CAN and for tests.
    InProcess(InProcessBus),
}

impl CanPort {
    /// A kernel interface by name.
    pub fn kernel(interface: &str) -> Self {
        CanPort::Kernel {
            interface: interface.to_string(),
        }
    }

    /// The interface name (the bus name for an in-process bus).
    pub fn interface(&self) -> &str {
        match self {
            CanPort::Kernel { interface } => interface,
            CanPort::InProcess(bus) => bus.name(),
        }
    }

    /// Whether the interface exists and is administratively up.
    pub fn is_up(&self) -> bool {
        match self {
            CanPort::Kernel { interface } => interface_is_up(interface),
            CanPort::InProcess(bus) => bus.is_up(),
        }
    }

    /// Opens a receiver with the default receive buffer ([`DEFAULT_RECV_BUFFER_BYTES`]).
    ///
    /// It receives classic and FD frames and error frames of all classes. Fails with
    /// [`CanError::LinkDown`] when the interface is missing or down.
    pub async fn open_rx(&self) -> Result<CanRx, CanError> {
        self.open_rx_with(&RxOptions::default()).await
    }

    /// Opens a receiver with the given options.
    pub async fn open_rx_with(&self, options: &RxOptions) -> Result<CanRx, CanError> {
        let inner = match self {
            CanPort::Kernel { interface } => {
                RxInner::Kernel(kernel::KernelRx::open(interface, options)?)
            }
            CanPort::InProcess(bus) => RxInner::InProcess(bus.subscribe()?),
        };
        Ok(CanRx { inner })
    }

    /// Opens a sender.
    pub async fn open_tx(&self) -> Result<CanTx, CanError> {
        let inner = match self {
            CanPort::Kernel { interface } => TxInner::Kernel(kernel::KernelTx::open(interface)?),
            CanPort::InProcess(bus) => TxInner::InProcess(bus.clone()),
        };
        Ok(CanTx { inner })
    }
}

/// Options of a receiver.
#[derive(Clone, Debug)]
pub struct RxOptions {
    /// The socket's receive buffer (bytes; the kernel doubles it for bookkeeping). A kernel
    /// socket queues roughly one frame per kilobyte before it drops.
    pub recv_buffer_bytes: usize,
}

impl Default for RxOptions {
    fn default() -> Self {
        RxOptions {
            recv_buffer_bytes: DEFAULT_RECV_BUFFER_BYTES,
        }
    }
}

enum RxInner {
    Kernel(kernel::KernelRx),
    InProcess(inprocess::BusRx),
}

/// A receiver of CAN frames.
pub struct CanRx {
    inner: RxInner,
}

impl CanRx {
    /// The next frame, with the interface name and receive timestamps filled in.
    ///
    /// A link loss is reported once as [`CanError::LinkDown`]; the receiver should then be
    /// dropped and a new one opened when the interface is up again ([`run_can_source`] does).
    pub async fn recv(&mut self) -> Result<CanFrame, CanError> {
        match &mut self.inner {
            RxInner::Kernel(rx) => rx.recv().await,
            RxInner::InProcess(rx) => rx.recv().await,
        }
    }

    /// A frame already received, without waiting; `None` when none is queued. After a link
    /// loss, the frames that arrived before it are still queued behind the error: this takes
    /// them out.
    pub fn try_recv(&mut self) -> Option<Result<CanFrame, CanError>> {
        match &mut self.inner {
            RxInner::Kernel(rx) => rx.try_recv(),
            RxInner::InProcess(rx) => rx.try_recv(),
        }
    }

    /// The interface this receiver is bound to.
    pub fn interface(&self) -> &str {
        match &self.inner {
            RxInner::Kernel(rx) => rx.interface(),
            RxInner::InProcess(rx) => rx.interface(),
        }
    }

    /// Frames the kernel dropped because this socket's receive queue was full (cumulative
    /// for this receiver; `SO_RXQ_OVFL`). Always 0 for an in-process bus.
    pub fn rx_overflow(&self) -> u64 {
        match &self.inner {
            RxInner::Kernel(rx) => rx.rx_overflow(),
            RxInner::InProcess(_) => 0,
        }
    }

    /// Frames this in-process receiver missed because it lagged behind the bus (cumulative).
    /// Always 0 for a kernel socket (see [`CanRx::rx_overflow`]).
    pub fn lagged(&self) -> u64 {
        match &self.inner {
            RxInner::Kernel(_) => 0,
            RxInner::InProcess(rx) => rx.lagged(),
        }
    }
}

impl std::fmt::Debug for CanRx {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CanRx")
            .field("interface", &self.interface())
            .field("rx_overflow", &self.rx_overflow())
            .field("lagged", &self.lagged())
            .finish()
    }
}

enum TxInner {
    Kernel(kernel::KernelTx),
    InProcess(InProcessBus),
}

/// A sender of CAN frames.
pub struct CanTx {
    inner: TxInner,
}

impl CanTx {
    /// Sends one frame: classic, or FD when [`can_flag::FD`] is set (BRS and ESI by their
    /// flags); an error frame when [`can_flag::ERROR`] is set. `frame.interface` and
    /// `frame.t_ns` are ignored; `frame.hw_t_ns` reaches the receivers of an in-process bus
    /// (an adapter's hardware stamp) and is ignored by a kernel interface, where a sending
    /// process cannot set the receivers' stamps. Waits while the interface's transmit queue
    /// is full.
    pub async fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        match &mut self.inner {
            TxInner::Kernel(tx) => tx.send(frame).await,
            TxInner::InProcess(bus) => bus.send(frame),
        }
    }

    /// The interface this sender is bound to.
    pub fn interface(&self) -> &str {
        match &self.inner {
            TxInner::Kernel(tx) => tx.interface(),
            TxInner::InProcess(bus) => bus.name(),
        }
    }
}

impl std::fmt::Debug for CanTx {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CanTx")
            .field("interface", &self.interface())
            .finish()
    }
}

/// Checks that a frame can go on the wire: id width, data length for classic or FD, no
/// remote FD frames. Returns the wire identifier with the kernel's flag bits.
pub fn wire_id(interface: &str, frame: &CanFrame) -> Result<u32, CanError> {
    let invalid = |reason: String| CanError::InvalidFrame {
        interface: interface.to_string(),
        reason,
    };
    let fd = frame.flags & can_flag::FD != 0;
    let len = frame.data.len();
    if fd {
        if !is_fd_length(len) {
            return Err(invalid(format!(
                "a CAN FD frame carries 0-8, 12, 16, 20, 24, 32, 48 or 64 bytes, not {len}"
            )));
        }
        if frame.flags & can_flag::RTR != 0 {
            return Err(invalid("CAN FD has no remote frames".to_string()));
        }
    } else {
        if len > CAN_MAX_DATA {
            return Err(invalid(format!(
                "a classic CAN frame carries at most 8 bytes, not {len} (set the FD flag)"
            )));
        }
        if frame.flags & (can_flag::BRS | can_flag::ESI) != 0 {
            return Err(invalid(
                "BRS and ESI are CAN FD flags; the frame has no FD flag".to_string(),
            ));
        }
    }
    let id = frame.id;
    let extended = frame.flags & can_flag::EXTENDED != 0;
    // An error frame's id holds its 29 class bits, whatever the extended flag says.
    let (max, what) = if frame.flags & can_flag::ERROR != 0 {
        (EXTENDED_ID_MAX, "error class")
    } else if extended {
        (EXTENDED_ID_MAX, "extended id")
    } else {
        (STANDARD_ID_MAX, "standard id")
    };
    if id > max {
        let bits = if max == STANDARD_ID_MAX { 11 } else { 29 };
        return Err(invalid(format!("{what} 0x{id:X} exceeds {bits} bits")));
    }
    let mut id = id;
    if frame.flags & can_flag::ERROR != 0 {
        id |= libc::CAN_ERR_FLAG;
    }
    if extended {
        id |= libc::CAN_EFF_FLAG;
    }
    if frame.flags & can_flag::RTR != 0 {
        id |= libc::CAN_RTR_FLAG;
    }
    Ok(id)
}

/// Whether `len` is a valid CAN FD data length.
pub fn is_fd_length(len: usize) -> bool {
    matches!(len, 0..=8 | 12 | 16 | 20 | 24 | 32 | 48 | 64)
}

/// Splits a kernel `can_id` word into the record's id and [`can_flag`] bits (without FD,
/// BRS and ESI, which come from the frame's size and FD flags).
pub fn split_wire_id(can_id: u32) -> (u32, u8) {
    let mut flags = 0;
    if can_id & libc::CAN_RTR_FLAG != 0 {
        flags |= can_flag::RTR;
    }
    if can_id & libc::CAN_EFF_FLAG != 0 {
        flags |= can_flag::EXTENDED;
    }
    let id = if can_id & libc::CAN_ERR_FLAG != 0 {
        flags |= can_flag::ERROR;
        can_id & libc::CAN_ERR_MASK
    } else if can_id & libc::CAN_EFF_FLAG != 0 {
        can_id & libc::CAN_EFF_MASK
    } else {
        can_id & libc::CAN_SFF_MASK
    };
    (id, flags)
}

/// A clock of the process (ns).
fn clock_ns(clock: libc::clockid_t) -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_REALTIME and CLOCK_MONOTONIC always
    // exist.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec * 1_000_000_000 + ts.tv_nsec
}

/// `CLOCK_REALTIME` and `CLOCK_MONOTONIC` at the first use of the host clock.
static HOST_CLOCK_ORIGIN: std::sync::OnceLock<(i64, i64)> = std::sync::OnceLock::new();

/// The host clock the daemon stamps with, in nanoseconds since the Unix epoch:
/// `CLOCK_REALTIME` at its first use in the process plus `CLOCK_MONOTONIC` since. It runs at
/// the wall clock's rate (both are slewed alike by NTP) but never steps: a wall-clock jump
/// (`date -s`, an NTP step) would otherwise put the CAN frames an hour away from the sample
/// blocks, whose times do not jump, and the core would pair a cycle with the wrong slow
/// channels (`tests/faults_recording.rs` jumps the clock by an hour).
pub fn realtime_now_ns() -> i64 {
    let (real0, mono0) = *HOST_CLOCK_ORIGIN.get_or_init(|| {
        (
            clock_ns(libc::CLOCK_REALTIME),
            clock_ns(libc::CLOCK_MONOTONIC),
        )
    });
    real0 + (clock_ns(libc::CLOCK_MONOTONIC) - mono0)
}

/// A `CLOCK_REALTIME` stamp (the kernel's receive time of a frame) on the host clock of
/// [`realtime_now_ns`]: shifted by the steps the wall clock has made since the host clock
/// began, rounded to whole milliseconds (without a step the shift is 0, and the stamp is
/// the kernel's to the nanosecond).
pub fn host_time_of_realtime_ns(realtime_ns: i64) -> i64 {
    let host = realtime_now_ns();
    let step = host - clock_ns(libc::CLOCK_REALTIME);
    let step_ms = (step as f64 / 1e6).round() as i64;
    realtime_ns + step_ms * 1_000_000
}

/// Counts of one CAN source, shared with the daemon's status output.
#[derive(Default, Debug)]
pub struct CanSourceCounters {
    /// Frames passed on, error frames included.
    pub frames: AtomicU64,
    /// Of those, CAN FD frames.
    pub fd_frames: AtomicU64,
    /// Of those, error frames.
    pub error_frames: AtomicU64,
    /// Error frames reporting bus-off.
    pub bus_off: AtomicU64,
    /// Error frames reporting the controller error-passive (rx or tx).
    pub error_passive: AtomicU64,
    /// Error frames reporting the controller at the error-warning level (rx or tx).
    pub error_warning: AtomicU64,
    /// Error frames reporting a controller restart after bus-off.
    pub restarted: AtomicU64,
    /// Times the link was lost (down, removed, or absent at start).
    pub link_down: AtomicU64,
    /// Times the link came back.
    pub link_up: AtomicU64,
    /// Opens tried while the link was down.
    pub reopen_attempts: AtomicU64,
    /// Frames the kernel dropped because the receive queue was full (`SO_RXQ_OVFL`).
    pub rx_overflow: AtomicU64,
    /// Frames an in-process receiver missed because it lagged.
    pub lagged: AtomicU64,
    /// Malformed frames received (neither classic nor FD size) and dropped.
    pub malformed: AtomicU64,
    /// Times a receiver was opened (the first open, then one per link that came back).
    pub opens: AtomicU64,
}

/// A plain copy of [`CanSourceCounters`] at one moment.
#[derive(Default, Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct CanCountsSnapshot {
    pub frames: u64,
    pub fd_frames: u64,
    pub error_frames: u64,
    pub bus_off: u64,
    pub error_passive: u64,
    pub error_warning: u64,
    pub restarted: u64,
    pub link_down: u64,
    pub link_up: u64,
    pub reopen_attempts: u64,
    pub rx_overflow: u64,
    pub lagged: u64,
    pub malformed: u64,
    pub opens: u64,
}

impl CanSourceCounters {
    /// The counts now (each read relaxed; the set is not one atomic snapshot).
    pub fn snapshot(&self) -> CanCountsSnapshot {
        let r = |a: &AtomicU64| a.load(Ordering::Relaxed);
        CanCountsSnapshot {
            frames: r(&self.frames),
            fd_frames: r(&self.fd_frames),
            error_frames: r(&self.error_frames),
            bus_off: r(&self.bus_off),
            error_passive: r(&self.error_passive),
            error_warning: r(&self.error_warning),
            restarted: r(&self.restarted),
            link_down: r(&self.link_down),
            link_up: r(&self.link_up),
            reopen_attempts: r(&self.reopen_attempts),
            rx_overflow: r(&self.rx_overflow),
            lagged: r(&self.lagged),
            malformed: r(&self.malformed),
            opens: r(&self.opens),
        }
    }

    /// Counts one received frame (and its error class, for an error frame).
    pub fn count_frame(&self, frame: &CanFrame) {
        self.frames.fetch_add(1, Ordering::Relaxed);
        if frame.flags & can_flag::FD != 0 {
            self.fd_frames.fetch_add(1, Ordering::Relaxed);
        }
        if frame.flags & can_flag::ERROR != 0 {
            self.error_frames.fetch_add(1, Ordering::Relaxed);
            let class = crate::can_codec::error_class::classify_error(frame);
            let add = |a: &AtomicU64, yes: bool| {
                if yes {
                    a.fetch_add(1, Ordering::Relaxed);
                }
            };
            add(&self.bus_off, class.is_bus_off());
            add(&self.error_passive, class.is_error_passive());
            add(&self.error_warning, class.is_error_warning());
            add(&self.restarted, class.is_restarted());
        }
    }
}

#[cfg(test)]
mod tests;
