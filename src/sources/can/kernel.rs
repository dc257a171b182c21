//! Kernel SocketCAN (CAN_RAW) sockets in tokio: receive with `recvmsg` and control messages
//! (timestamps, drop count), send with `write`.

use std::ffi::CString;
use std::io;
use std::mem::{size_of, zeroed};
use std::os::fd::{AsRawFd, RawFd};
use std::time::Duration;

use socketcan::{CanFdSocket, Socket, SocketOptions};
use tokio::io::unix::AsyncFd;
use tokio::io::Interest;

use super::{
    host_time_of_realtime_ns, realtime_now_ns, split_wire_id, wire_id, CanError, RxOptions,
};
use crate::can_codec::CANFD_MAX_DATA;
use crate::record::{can_flag, CanFrame};

/// The receive buffer a receiver asks for by default (4 MiB, about 4000 queued frames): enough
/// for a busy 1 Mbit/s bus (~8000 frames/s) to wait half a second for a stalled reader.
pub const DEFAULT_RECV_BUFFER_BYTES: usize = 4 << 20;

/// `SOF_TIMESTAMPING_*` flags (linux/net_tstamp.h): software and raw hardware receive stamps,
/// reported in a control message.
const SOF_TIMESTAMPING_RX_HARDWARE: libc::c_int = 1 << 2;
const SOF_TIMESTAMPING_RX_SOFTWARE: libc::c_int = 1 << 3;
const SOF_TIMESTAMPING_SOFTWARE: libc::c_int = 1 << 4;
const SOF_TIMESTAMPING_RAW_HARDWARE: libc::c_int = 1 << 6;

/// Sizes of the kernel's frame structures: `struct can_frame` and `struct canfd_frame`.
const CAN_MTU: usize = 16;
const CANFD_MTU: usize = 72;
/// `canfd_frame.flags` bits.
const CANFD_BRS: u8 = 0x01;
const CANFD_ESI: u8 = 0x02;
const CANFD_FDF: u8 = 0x04;

/// How long a sender waits for the transmit queue (ENOBUFS) before it gives up.
const TX_QUEUE_WAIT_MAX: Duration = Duration::from_secs(5);

/// Whether this kernel offers AF_CAN at all: `socket(PF_CAN, SOCK_RAW, CAN_RAW)` succeeds.
pub fn kernel_can_available() -> bool {
    probe_can().is_ok()
}

/// Opens and closes a CAN_RAW socket; the error is the kernel's reason when it cannot.
fn probe_can() -> io::Result<()> {
    // SAFETY: plain socket(2); the descriptor is closed right away.
    let fd = unsafe {
        libc::socket(
            libc::PF_CAN,
            libc::SOCK_RAW | libc::SOCK_CLOEXEC,
            libc::CAN_RAW,
        )
    };
    if fd < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: `fd` is ours and open.
    unsafe { libc::close(fd) };
    Ok(())
}

/// The kernel's index of a network interface, if it exists.
fn if_index(name: &str) -> Option<u32> {
    let c = CString::new(name).ok()?;
    // SAFETY: `c` is a valid NUL-terminated string.
    let index = unsafe { libc::if_nametoindex(c.as_ptr()) };
    (index != 0).then_some(index)
}

/// Whether a kernel network interface of this name exists (e.g. `vcan0`).
pub fn interface_exists(name: &str) -> bool {
    if_index(name).is_some()
}

/// Whether a kernel network interface of this name exists and is administratively up
/// (`IFF_UP`, by `SIOCGIFFLAGS` on a CAN, UNIX or INET socket, else from sysfs). vcan reports no carrier (`operstate` stays `unknown`), so
/// the administrative flag is what tells a downed vcan from a live one.
pub fn interface_is_up(name: &str) -> bool {
    interface_flags(name).is_some_and(|flags| flags & libc::IFF_UP != 0)
}

fn interface_flags(name: &str) -> Option<libc::c_int> {
    if name.is_empty() || name.len() >= libc::IFNAMSIZ || name.contains('\0') {
        return None;
    }
    // Any socket can ask: a hardened unit may allow only some address families
    // (RestrictAddressFamilies=), so try CAN, then UNIX, then INET, then sysfs.
    let families = [
        (libc::AF_CAN, libc::SOCK_RAW, libc::CAN_RAW),
        (libc::AF_UNIX, libc::SOCK_DGRAM, 0),
        (libc::AF_INET, libc::SOCK_DGRAM, 0),
    ];
    for (family, kind, protocol) in families {
        // SAFETY: a socket only to issue the ioctl; closed below.
        let fd = unsafe { libc::socket(family, kind | libc::SOCK_CLOEXEC, protocol) };
        if fd < 0 {
            continue;
        }
        // SAFETY: `ifreq` is plain data; the name fits (checked above) and stays
        // NUL-terminated.
        let mut req: libc::ifreq = unsafe { zeroed() };
        for (dst, src) in req.ifr_name.iter_mut().zip(name.bytes()) {
            *dst = src as libc::c_char;
        }
        // SAFETY: SIOCGIFFLAGS reads the name and writes the flags into `req`.
        let rc = unsafe { libc::ioctl(fd, libc::SIOCGIFFLAGS, &mut req) };
        let errno = io::Error::last_os_error().raw_os_error();
        // SAFETY: `fd` is ours and open.
        unsafe { libc::close(fd) };
        if rc == 0 {
            // SAFETY: SIOCGIFFLAGS filled the flags member of the union.
            return Some(libc::c_int::from(unsafe { req.ifr_ifru.ifru_flags }));
        }
        if errno == Some(libc::ENODEV) {
            return None;
        }
    }
    let text = std::fs::read_to_string(format!("/sys/class/net/{name}/flags")).ok()?;
    libc::c_int::from_str_radix(text.trim().trim_start_matches("0x"), 16).ok()
}

/// Maps an error of opening or using a socket on `interface` to a [`CanError`].
fn map_io(interface: &str, op: &'static str, e: io::Error) -> CanError {
    match e.raw_os_error() {
        Some(libc::EAFNOSUPPORT) | Some(libc::EPROTONOSUPPORT) => {
            CanError::Unsupported { source: e }
        }
        Some(libc::EPERM) | Some(libc::EACCES) => CanError::PermissionDenied {
            interface: interface.to_string(),
            source: e,
        },
        Some(libc::ENETDOWN) => CanError::LinkDown {
            interface: interface.to_string(),
            reason: format!("{op}: the interface went down (ENETDOWN)"),
        },
        Some(libc::ENODEV) | Some(libc::ENXIO) => CanError::LinkDown {
            interface: interface.to_string(),
            reason: format!("{op}: no such interface, or it was removed (ENODEV)"),
        },
        _ => CanError::Io {
            interface: interface.to_string(),
            op,
            source: e,
        },
    }
}

fn set_int_option(
    fd: RawFd,
    level: libc::c_int,
    name: libc::c_int,
    value: libc::c_int,
) -> io::Result<()> {
    // SAFETY: `value` lives across the call and its size is passed.
    let rc = unsafe {
        libc::setsockopt(
            fd,
            level,
            name,
            (&value as *const libc::c_int).cast(),
            size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

fn get_int_option(fd: RawFd, level: libc::c_int, name: libc::c_int) -> io::Result<libc::c_int> {
    let mut value: libc::c_int = 0;
    let mut len = size_of::<libc::c_int>() as libc::socklen_t;
    // SAFETY: `value` and `len` are valid for writes of the sizes given.
    let rc = unsafe {
        libc::getsockopt(
            fd,
            level,
            name,
            (&mut value as *mut libc::c_int).cast(),
            &mut len,
        )
    };
    if rc == 0 {
        Ok(value)
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Opens a bound, non-blocking CAN_RAW socket with FD frames enabled.
fn open_socket(interface: &str) -> Result<CanFdSocket, CanError> {
    // Probed first, so a kernel without CAN says so even for an absent interface.
    probe_can().map_err(|e| map_io(interface, "open a CAN socket", e))?;
    if if_index(interface).is_none() {
        return Err(CanError::LinkDown {
            interface: interface.to_string(),
            reason: "open: no such interface".to_string(),
        });
    }
    let socket = CanFdSocket::open(interface).map_err(|e| map_io(interface, "open", e))?;
    socket
        .set_nonblocking(true)
        .map_err(|e| map_io(interface, "set non-blocking", e))?;
    Ok(socket)
}

/// Registers a socket with tokio's reactor.
fn register(
    interface: &str,
    socket: CanFdSocket,
    interest: Interest,
) -> Result<AsyncFd<CanFdSocket>, CanError> {
    // SAFETY: a `CanFdSocket` owns its descriptor until it is dropped, and `as_raw_fd` always
    // returns that one descriptor; the `AsyncFd` owns the socket.
    unsafe { AsyncFd::register_with_interest(socket, interest) }.map_err(|e| {
        let (_, cause) = e.into_parts();
        map_io(interface, "register with tokio", cause)
    })
}

/// A receiving CAN_RAW socket.
pub(super) struct KernelRx {
    fd: AsyncFd<CanFdSocket>,
    interface: String,
    /// The kernel's cumulative drop count of this socket, as last reported.
    overflow: u32,
}

impl KernelRx {
    pub(super) fn open(interface: &str, options: &RxOptions) -> Result<Self, CanError> {
        let socket = open_socket(interface)?;
        let fd = socket.as_raw_fd();
        let opt = |what: &'static str, r: io::Result<()>| r.map_err(|e| map_io(interface, what, e));
        opt("enable error frames", socket.set_error_filter_accept_all())?;
        opt(
            "enable receive timestamps",
            set_int_option(
                fd,
                libc::SOL_SOCKET,
                libc::SO_TIMESTAMPING,
                SOF_TIMESTAMPING_RX_SOFTWARE
                    | SOF_TIMESTAMPING_SOFTWARE
                    | SOF_TIMESTAMPING_RX_HARDWARE
                    | SOF_TIMESTAMPING_RAW_HARDWARE,
            ),
        )?;
        // The socket-level stamp is the fallback where SO_TIMESTAMPING gives none.
        opt(
            "enable SO_TIMESTAMPNS",
            set_int_option(fd, libc::SOL_SOCKET, libc::SO_TIMESTAMPNS, 1),
        )?;
        opt(
            "enable SO_RXQ_OVFL",
            set_int_option(fd, libc::SOL_SOCKET, libc::SO_RXQ_OVFL, 1),
        )?;
        let size = libc::c_int::try_from(options.recv_buffer_bytes).unwrap_or(libc::c_int::MAX);
        // SO_RCVBUFFORCE passes rmem_max with CAP_NET_ADMIN; without it SO_RCVBUF is capped.
        if set_int_option(fd, libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, size).is_err() {
            opt(
                "set the receive buffer",
                set_int_option(fd, libc::SOL_SOCKET, libc::SO_RCVBUF, size),
            )?;
        }
        let granted = get_int_option(fd, libc::SOL_SOCKET, libc::SO_RCVBUF).unwrap_or(0);
        // The kernel reports twice what was set (its bookkeeping share included).
        if (granted as usize) < options.recv_buffer_bytes.min(libc::c_int::MAX as usize) {
            tracing::warn!(
                interface = %interface,
                asked = options.recv_buffer_bytes,
                granted,
                "CAN receive buffer capped by net.core.rmem_max (SO_RCVBUFFORCE needs \
                 CAP_NET_ADMIN): frames may be dropped under load; raise the sysctl"
            );
        }
        // The interface may be down while bound: that is a lost link, not a working receiver.
        // Checked after binding, so a later down still reaches the socket as ENETDOWN.
        if !interface_is_up(interface) {
            return Err(CanError::LinkDown {
                interface: interface.to_string(),
                reason: "open: the interface is down".to_string(),
            });
        }
        let fd = register(interface, socket, Interest::READABLE | Interest::ERROR)?;
        Ok(KernelRx {
            fd,
            interface: interface.to_string(),
            overflow: 0,
        })
    }

    pub(super) fn interface(&self) -> &str {
        &self.interface
    }

    pub(super) fn rx_overflow(&self) -> u64 {
        u64::from(self.overflow)
    }

    pub(super) async fn recv(&mut self) -> Result<CanFrame, CanError> {
        loop {
            // ERROR readiness too: a downed interface sets the socket error and wakes the
            // reader with EPOLLERR only, which READABLE alone would never see.
            let mut guard = self
                .fd
                .ready(Interest::READABLE | Interest::ERROR)
                .await
                .map_err(|e| map_io(&self.interface, "wait for frames", e))?;
            let fd = guard.get_inner().as_raw_fd();
            match recv_one(fd) {
                Ok(raw) => {
                    if let Some(drops) = raw.drops {
                        self.overflow = self.overflow.max(drops);
                    }
                    return raw.into_frame(&self.interface);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => guard.clear_ready(),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(map_io(&self.interface, "receive", e)),
            }
        }
    }

    /// A frame already queued, without waiting; `None` when the queue is empty.
    pub(super) fn try_recv(&mut self) -> Option<Result<CanFrame, CanError>> {
        loop {
            match recv_one(self.fd.get_ref().as_raw_fd()) {
                Ok(raw) => {
                    if let Some(drops) = raw.drops {
                        self.overflow = self.overflow.max(drops);
                    }
                    return Some(raw.into_frame(&self.interface));
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return None,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Some(Err(map_io(&self.interface, "receive", e))),
            }
        }
    }
}

/// One datagram as `recvmsg` gave it.
struct RawRx {
    buf: [u8; CANFD_MTU],
    len: usize,
    sw_ns: Option<i64>,
    hw_ns: Option<i64>,
    socket_ns: Option<i64>,
    drops: Option<u32>,
}

fn timespec_ns(ts: &libc::timespec) -> Option<i64> {
    (ts.tv_sec != 0 || ts.tv_nsec != 0).then(|| ts.tv_sec * 1_000_000_000 + ts.tv_nsec)
}

impl RawRx {
    fn into_frame(self, interface: &str) -> Result<CanFrame, CanError> {
        let t_ns = self
            .sw_ns
            .or(self.socket_ns)
            .map_or_else(realtime_now_ns, host_time_of_realtime_ns);
        decode_frame(
            &self.buf[..self.len.min(CANFD_MTU)],
            self.len,
            interface,
            t_ns,
            self.hw_ns,
        )
    }
}

/// Decodes a kernel `can_frame` (16 bytes) or `canfd_frame` (72 bytes); `len` is the size the
/// kernel reported (it may exceed the buffer for an unexpected frame type).
pub(super) fn decode_frame(
    buf: &[u8],
    len: usize,
    interface: &str,
    t_ns: i64,
    hw_t_ns: Option<i64>,
) -> Result<CanFrame, CanError> {
    let invalid = |reason: String| CanError::InvalidFrame {
        interface: interface.to_string(),
        reason,
    };
    if len != CAN_MTU && len != CANFD_MTU {
        return Err(invalid(format!(
            "received {len} bytes, neither a CAN ({CAN_MTU}) nor a CAN FD ({CANFD_MTU}) frame"
        )));
    }
    let can_id = u32::from_ne_bytes([buf[0], buf[1], buf[2], buf[3]]);
    let (id, mut flags) = split_wire_id(can_id);
    let data_len = usize::from(buf[4]);
    let data = if len == CAN_MTU {
        &buf[8..8 + data_len.min(8)]
    } else {
        flags |= can_flag::FD;
        let fd_flags = buf[5];
        if fd_flags & CANFD_BRS != 0 {
            flags |= can_flag::BRS;
        }
        if fd_flags & CANFD_ESI != 0 {
            flags |= can_flag::ESI;
        }
        &buf[8..8 + data_len.min(CANFD_MAX_DATA)]
    };
    Ok(CanFrame {
        interface: interface.to_string(),
        id,
        flags,
        data: data.to_vec(),
        t_ns,
        hw_t_ns,
    })
}

/// Encodes a frame as the kernel's `can_frame` or `canfd_frame`; returns the bytes to write.
pub(super) fn encode_frame(
    interface: &str,
    frame: &CanFrame,
    buf: &mut [u8; CANFD_MTU],
) -> Result<usize, CanError> {
    let can_id = wire_id(interface, frame)?;
    buf.fill(0);
    buf[..4].copy_from_slice(&can_id.to_ne_bytes());
    buf[4] = frame.data.len() as u8;
    buf[8..8 + frame.data.len()].copy_from_slice(&frame.data);
    if frame.flags & can_flag::FD != 0 {
        let mut fd_flags = CANFD_FDF;
        if frame.flags & can_flag::BRS != 0 {
            fd_flags |= CANFD_BRS;
        }
        if frame.flags & can_flag::ESI != 0 {
            fd_flags |= CANFD_ESI;
        }
        buf[5] = fd_flags;
        Ok(CANFD_MTU)
    } else {
        Ok(CAN_MTU)
    }
}

/// Control-message space: SO_TIMESTAMPING (3 timespecs), SO_TIMESTAMPNS (1) and SO_RXQ_OVFL
/// (a u32), with headroom.
const CONTROL_LEN: usize = 256;

#[repr(C, align(8))]
struct ControlBuf([u8; CONTROL_LEN]);

/// One `recvmsg` on a non-blocking CAN_RAW socket.
fn recv_one(fd: RawFd) -> io::Result<RawRx> {
    let mut raw = RawRx {
        buf: [0; CANFD_MTU],
        len: 0,
        sw_ns: None,
        hw_ns: None,
        socket_ns: None,
        drops: None,
    };
    let mut control = ControlBuf([0; CONTROL_LEN]);
    let mut iov = libc::iovec {
        iov_base: raw.buf.as_mut_ptr().cast(),
        iov_len: raw.buf.len(),
    };
    // SAFETY: `msghdr` is plain data; the pointers set below outlive the call.
    let mut msg: libc::msghdr = unsafe { zeroed() };
    msg.msg_iov = &mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control.0.as_mut_ptr().cast();
    msg.msg_controllen = CONTROL_LEN as _;
    // MSG_TRUNC reports the datagram's real size, so an unexpected frame type shows.
    // SAFETY: `msg` describes valid buffers of the given sizes.
    let n = unsafe { libc::recvmsg(fd, &mut msg, libc::MSG_TRUNC | libc::MSG_DONTWAIT) };
    if n < 0 {
        return Err(io::Error::last_os_error());
    }
    raw.len = n as usize;
    // SAFETY: the CMSG_* macros walk the control buffer the kernel filled, bounded by
    // `msg_controllen`; payloads are read unaligned and only when long enough.
    unsafe {
        let mut cmsg = libc::CMSG_FIRSTHDR(&msg);
        while !cmsg.is_null() {
            let level = (*cmsg).cmsg_level;
            let kind = (*cmsg).cmsg_type;
            let len = (*cmsg).cmsg_len as usize;
            let data = libc::CMSG_DATA(cmsg);
            let fits = |bytes: usize| len >= libc::CMSG_LEN(bytes as u32) as usize;
            if level == libc::SOL_SOCKET {
                if kind == libc::SO_TIMESTAMPING && fits(3 * size_of::<libc::timespec>()) {
                    let ts = std::ptr::read_unaligned(data.cast::<[libc::timespec; 3]>());
                    raw.sw_ns = timespec_ns(&ts[0]);
                    raw.hw_ns = timespec_ns(&ts[2]);
                } else if kind == libc::SO_TIMESTAMPNS && fits(size_of::<libc::timespec>()) {
                    let ts = std::ptr::read_unaligned(data.cast::<libc::timespec>());
                    raw.socket_ns = timespec_ns(&ts);
                } else if kind == libc::SO_RXQ_OVFL && fits(size_of::<u32>()) {
                    raw.drops = Some(std::ptr::read_unaligned(data.cast::<u32>()));
                }
            }
            cmsg = libc::CMSG_NXTHDR(&msg, cmsg);
        }
    }
    Ok(raw)
}

/// A sending CAN_RAW socket. It receives nothing (all filters off), so its queue never fills.
pub(super) struct KernelTx {
    fd: AsyncFd<CanFdSocket>,
    interface: String,
}

impl KernelTx {
    pub(super) fn open(interface: &str) -> Result<Self, CanError> {
        let socket = open_socket(interface)?;
        socket
            .set_filter_drop_all()
            .map_err(|e| map_io(interface, "drop received frames", e))?;
        let fd = register(interface, socket, Interest::WRITABLE)?;
        Ok(KernelTx {
            fd,
            interface: interface.to_string(),
        })
    }

    pub(super) fn interface(&self) -> &str {
        &self.interface
    }

    pub(super) async fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let mut buf = [0u8; CANFD_MTU];
        let len = encode_frame(&self.interface, frame, &mut buf)?;
        let mut waited = Duration::ZERO;
        let mut pause = Duration::from_micros(100);
        loop {
            let mut guard = self
                .fd
                .writable()
                .await
                .map_err(|e| map_io(&self.interface, "wait to send", e))?;
            let fd = guard.get_inner().as_raw_fd();
            // SAFETY: `buf` holds `len` initialised bytes.
            let n = unsafe { libc::write(fd, buf.as_ptr().cast(), len) };
            if n == len as isize {
                return Ok(());
            }
            let e = if n < 0 {
                io::Error::last_os_error()
            } else {
                io::Error::new(
                    io::ErrorKind::WriteZero,
                    format!("wrote {n} of {len} bytes"),
                )
            };
            match e.raw_os_error() {
                Some(libc::EAGAIN) => guard.clear_ready(),
                Some(libc::EINTR) => {}
                // The interface's transmit queue is full: CAN sockets say so with ENOBUFS
                // instead of blocking. Wait a little and try again.
                Some(libc::ENOBUFS) if waited < TX_QUEUE_WAIT_MAX => {
                    drop(guard);
                    tokio::time::sleep(pause).await;
                    waited += pause;
                    pause = (pause * 2).min(Duration::from_millis(10));
                }
                Some(libc::EINVAL) => {
                    return Err(CanError::InvalidFrame {
                        interface: self.interface.clone(),
                        reason: format!(
                            "the kernel refused the frame (EINVAL){}",
                            if len == CANFD_MTU {
                                "; a CAN FD frame needs an interface with MTU 72"
                            } else {
                                ""
                            }
                        ),
                    })
                }
                _ => return Err(map_io(&self.interface, "send", e)),
            }
        }
    }
}
