//! systemd integration without a C library: readiness and watchdog notifications, and the
//! real-time helpers the daemon calls when its config asks for them.
//!
//! # Notifications
//!
//! systemd passes a `Type=notify` service the address of its notification socket in
//! `NOTIFY_SOCKET`: a filesystem path (`/run/systemd/notify`) or, with a leading `@`, a
//! Linux abstract socket name. A [`Notifier`] sends newline-separated `KEY=VALUE` assignments
//! there as one Unix datagram each, which is exactly what `sd_notify(3)` does. Without
//! `NOTIFY_SOCKET` (the daemon started from a shell, or by a test) every call is a no-op.
//!
//! The socket is non-blocking: if systemd's receive queue is full, a notification fails with
//! an error instead of stalling the caller (the core loop must never block on systemd).
//!
//! # Watchdog
//!
//! With `WatchdogSec=` systemd sets `WATCHDOG_USEC` (and `WATCHDOG_PID`, the process that must
//! ping) and restarts the service when no `WATCHDOG=1` arrives within that time.
//! [`watchdog_interval`] reads the interval, and a [`Watchdog`] pings at half of it from
//! wherever [`Watchdog::tick`] is called: call it from the loop whose liveness matters (the core
//! loop), so that a hung loop stops the pings and systemd restarts the daemon.
//!
//! # Environment
//!
//! Only [`Notifier::from_env`] and [`watchdog_interval`] read the environment; they pass the
//! values to [`Notifier::new`] and [`parse_watchdog`], which tests call directly.
//!
//! # Real-time scheduling and memory locking
//!
//! [`set_realtime`] puts the calling thread on `SCHED_FIFO` and [`lock_memory`] locks all
//! current and future pages of the process (`mlockall`). The shipped unit forbids both
//! (`RestrictRealtime=yes`, `SystemCallFilter=~@resources`, the default `LimitMEMLOCK`); the
//! optional drop-in `systemd/frictiond-realtime.conf` allows them.

use std::ffi::{OsStr, OsString};
use std::io;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What can go wrong talking to systemd or changing the scheduling of the process.
#[derive(Debug, thiserror::Error)]
pub enum SystemdError {
    /// `NOTIFY_SOCKET` holds something that is neither an absolute path nor an `@` name.
    #[error("invalid NOTIFY_SOCKET {value:?}: {reason}")]
    InvalidSocket {
        /// The value as given.
        value: OsString,
        /// Why it cannot be used.
        reason: &'static str,
    },
    /// The unbound datagram socket for sending could not be created.
    #[error("cannot create a Unix datagram socket for systemd notifications: {0}")]
    Socket(#[source] io::Error),
    /// A notification could not be sent.
    #[error("cannot send {message:?} to the notify socket {socket}: {source}")]
    Send {
        /// The notification (its first line).
        message: String,
        /// The socket address as given in `NOTIFY_SOCKET`.
        socket: String,
        /// The error of `sendto`.
        #[source]
        source: io::Error,
    },
    /// `WATCHDOG_USEC` or `WATCHDOG_PID` is not what systemd would have set.
    #[error("invalid {variable} {value:?}: {reason}")]
    InvalidWatchdog {
        /// The variable name.
        variable: &'static str,
        /// The value as given.
        value: OsString,
        /// Why it cannot be used.
        reason: &'static str,
    },
    /// The real-time priority lies outside the range the kernel accepts for `SCHED_FIFO`.
    #[error("real-time priority {priority} is outside the SCHED_FIFO range {min}..={max}")]
    PriorityRange {
        /// The requested priority.
        priority: u8,
        /// The lowest priority of `SCHED_FIFO`.
        min: i32,
        /// The highest priority of `SCHED_FIFO`.
        max: i32,
    },
    /// `sched_setscheduler` refused.
    #[error(
        "cannot switch to SCHED_FIFO priority {priority} (needs RLIMIT_RTPRIO >= {priority} or \
         CAP_SYS_NICE, RestrictRealtime=no and sched_setscheduler allowed by the syscall \
         filter): {source}"
    )]
    Realtime {
        /// The requested priority.
        priority: u8,
        /// The error of `sched_setscheduler`.
        #[source]
        source: io::Error,
    },
    /// `mlockall` refused.
    #[error(
        "cannot lock the process memory (needs RLIMIT_MEMLOCK large enough, e.g. \
         LimitMEMLOCK=infinity, or CAP_IPC_LOCK): {0}"
    )]
    MemoryLock(#[source] io::Error),
}

/// Where notifications go, once `NOTIFY_SOCKET` is parsed.
#[derive(Debug)]
struct Target {
    /// The address of systemd's notification socket.
    address: SocketAddr,
    /// The value of `NOTIFY_SOCKET`, for error messages.
    display: String,
    /// An unbound, non-blocking datagram socket to send from.
    socket: UnixDatagram,
}

/// Sends `sd_notify` messages to systemd; a no-op when not started by systemd.
///
/// Cloning is cheap and all clones share one socket, so the watchdog and the daemon's
/// lifecycle code can each hold one.
#[derive(Debug, Clone, Default)]
pub struct Notifier {
    target: Option<Arc<Target>>,
}

impl Notifier {
    /// The notifier for the socket in `NOTIFY_SOCKET`, or a disabled one when it is unset or
    /// empty. A value that cannot be a notify socket is an error, not a silent no-op: systemd
    /// would otherwise wait for a `READY=1` that never comes.
    pub fn from_env() -> Result<Notifier, SystemdError> {
        match std::env::var_os("NOTIFY_SOCKET") {
            Some(value) if !value.is_empty() => Notifier::new(value),
            _ => Ok(Notifier::disabled()),
        }
    }

    /// A notifier that sends nothing.
    pub fn disabled() -> Notifier {
        Notifier { target: None }
    }

    /// A notifier for one socket, given as in `NOTIFY_SOCKET`: an absolute path, or `@name`
    /// for the abstract socket `name`.
    pub fn new(socket: impl AsRef<OsStr>) -> Result<Notifier, SystemdError> {
        let value = socket.as_ref();
        let invalid = |reason| SystemdError::InvalidSocket {
            value: value.to_owned(),
            reason,
        };
        let bytes = value.as_bytes();
        let address = match bytes.first() {
            None => return Err(invalid("it is empty")),
            Some(b'@') if bytes.len() == 1 => return Err(invalid("the abstract name is empty")),
            Some(b'@') => SocketAddr::from_abstract_name(&bytes[1..])
                .map_err(|_| invalid("the abstract name is too long"))?,
            Some(b'/') => SocketAddr::from_pathname(Path::new(value))
                .map_err(|_| invalid("the path is too long for a Unix socket"))?,
            Some(_) => return Err(invalid("it is neither an absolute path nor an @ name")),
        };
        let socket = UnixDatagram::unbound().map_err(SystemdError::Socket)?;
        socket.set_nonblocking(true).map_err(SystemdError::Socket)?;
        Ok(Notifier {
            target: Some(Arc::new(Target {
                address,
                display: value.to_string_lossy().into_owned(),
                socket,
            })),
        })
    }

    /// Whether notifications are sent anywhere.
    pub fn is_enabled(&self) -> bool {
        self.target.is_some()
    }

    /// Sends one message of newline-separated `KEY=VALUE` assignments as it is.
    pub fn notify(&self, message: &str) -> Result<(), SystemdError> {
        let Some(target) = &self.target else {
            return Ok(());
        };
        match target
            .socket
            .send_to_addr(message.as_bytes(), &target.address)
        {
            Ok(_) => Ok(()),
            Err(source) => Err(SystemdError::Send {
                message: message.lines().next().unwrap_or_default().to_owned(),
                socket: target.display.clone(),
                source,
            }),
        }
    }

    /// `READY=1`: start-up is complete (sources open, recording started); systemd then
    /// considers the service started and runs units ordered after it.
    pub fn ready(&self) -> Result<(), SystemdError> {
        self.notify("READY=1")
    }

    /// `STATUS=...`: a one-line status that `systemctl status` shows. Line breaks are replaced
    /// by spaces, so that the text cannot smuggle in other assignments.
    pub fn status(&self, text: &str) -> Result<(), SystemdError> {
        self.notify(&format!("STATUS={}", one_line(text)))
    }

    /// `READY=1` together with a status line, in one datagram.
    pub fn ready_with_status(&self, text: &str) -> Result<(), SystemdError> {
        self.notify(&format!("READY=1\nSTATUS={}", one_line(text)))
    }

    /// `WATCHDOG=1`: the keep-alive ping. Prefer a [`Watchdog`], which paces it.
    pub fn watchdog(&self) -> Result<(), SystemdError> {
        self.notify("WATCHDOG=1")
    }

    /// `STOPPING=1`: shutdown has begun (send it on SIGTERM, before finishing the recording).
    pub fn stopping(&self) -> Result<(), SystemdError> {
        self.notify("STOPPING=1")
    }

    /// `RELOADING=1` with the `MONOTONIC_USEC` that systemd 253+ wants for
    /// `Type=notify-reload`; follow it with [`Notifier::ready`] when the reload is done.
    pub fn reloading(&self) -> Result<(), SystemdError> {
        if !self.is_enabled() {
            return Ok(());
        }
        let mut now = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `now` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut now) };
        let usec = now.tv_sec as u64 * 1_000_000 + now.tv_nsec as u64 / 1_000;
        self.notify(&format!("RELOADING=1\nMONOTONIC_USEC={usec}"))
    }
}

/// The text with every line break replaced by a space.
fn one_line(text: &str) -> String {
    text.replace(['\n', '\r'], " ")
}

/// The watchdog interval systemd asks for (`WATCHDOG_USEC`), if it asks this process
/// (`WATCHDOG_PID` unset or equal to our PID). `None` when there is no watchdog.
pub fn watchdog_interval() -> Result<Option<Duration>, SystemdError> {
    parse_watchdog(
        std::env::var_os("WATCHDOG_USEC").as_deref(),
        std::env::var_os("WATCHDOG_PID").as_deref(),
        std::process::id(),
    )
}

/// The rule of `sd_watchdog_enabled(3)` on given values: no `usec`, no watchdog; a `pid` other
/// than `own_pid` means the watchdog is meant for another process (an inherited environment).
/// A zero or malformed value is an error.
pub fn parse_watchdog(
    usec: Option<&OsStr>,
    pid: Option<&OsStr>,
    own_pid: u32,
) -> Result<Option<Duration>, SystemdError> {
    let Some(usec) = usec else {
        return Ok(None);
    };
    let number = |variable, value: &OsStr| {
        value
            .to_str()
            .and_then(|s| s.parse::<u64>().ok())
            .filter(|&n| n > 0)
            .ok_or_else(|| SystemdError::InvalidWatchdog {
                variable,
                value: value.to_owned(),
                reason: "not a positive integer",
            })
    };
    let micros = number("WATCHDOG_USEC", usec)?;
    if let Some(pid) = pid {
        if number("WATCHDOG_PID", pid)? != u64::from(own_pid) {
            return Ok(None);
        }
    }
    Ok(Some(Duration::from_micros(micros)))
}

/// Paces `WATCHDOG=1` at half the watchdog interval; cheap to call on every loop iteration.
#[derive(Debug)]
pub struct Watchdog {
    notifier: Notifier,
    /// Half the interval; `None` when there is no watchdog.
    period: Option<Duration>,
    /// When the next ping is due; `None` before the first one.
    next: Option<Instant>,
    /// Pings sent.
    pings: u64,
}

impl Watchdog {
    /// A watchdog for `interval` (from [`watchdog_interval`]); `None` disables it.
    pub fn new(interval: Option<Duration>, notifier: Notifier) -> Watchdog {
        let period = interval
            .filter(|_| notifier.is_enabled())
            .map(|i| (i / 2).max(Duration::from_millis(1)));
        Watchdog {
            notifier,
            period,
            next: None,
            pings: 0,
        }
    }

    /// Pings when one is due: on the first call and then every half interval. Between pings
    /// it only compares two instants.
    pub fn tick(&mut self, now: Instant) -> Result<(), SystemdError> {
        let Some(period) = self.period else {
            return Ok(());
        };
        if self.next.is_some_and(|next| now < next) {
            return Ok(());
        }
        // The next ping is due a period after this one, however late this one is, so that a
        // stall is followed by one ping and not by a burst.
        self.next = Some(now + period);
        self.pings += 1;
        self.notifier.watchdog()
    }

    /// How often it pings (half the interval); `None` when disabled. A loop that waits for
    /// input must wake at least this often (e.g. `recv_timeout(period)`) to keep ticking.
    pub fn period(&self) -> Option<Duration> {
        self.period
    }

    /// Pings sent so far.
    pub fn pings(&self) -> u64 {
        self.pings
    }
}

/// Puts the calling thread on `SCHED_FIFO` at `priority` (1 to 99 on Linux).
///
/// The policy belongs to the thread (Linux schedules threads), and threads spawned afterwards
/// inherit it: call it on the thread that must run real-time (the acquisition/core thread),
/// not at start-up before the HTTP and logger threads exist, unless they should be real-time
/// too.
pub fn set_realtime(priority: u8) -> Result<(), SystemdError> {
    // SAFETY: plain queries without pointers.
    let (min, max) = unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    };
    if i32::from(priority) < min || i32::from(priority) > max {
        return Err(SystemdError::PriorityRange { priority, min, max });
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: `param` is a valid sched_param; PID 0 is the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        return Err(SystemdError::Realtime {
            priority,
            source: io::Error::last_os_error(),
        });
    }
    Ok(())
}

/// Locks all current and future pages of the process into RAM (`mlockall(MCL_CURRENT |
/// MCL_FUTURE)`), so that the real-time path never waits for a page fault. This includes the
/// iceoryx2 segments mapped later; `LimitMEMLOCK=` must cover them.
pub fn lock_memory() -> Result<(), SystemdError> {
    // SAFETY: mlockall takes only flags.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Err(SystemdError::MemoryLock(io::Error::last_os_error()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU32, Ordering};

    /// A bound datagram socket in a temporary folder, standing in for systemd's.
    fn listener() -> (tempfile::TempDir, std::path::PathBuf, UnixDatagram) {
        let dir = tempfile::tempdir().expect("a temporary folder");
        let path = dir.path().join("notify");
        let socket = UnixDatagram::bind(&path).expect("bind the notify socket");
        socket.set_nonblocking(true).unwrap();
        (dir, path, socket)
    }

    /// The next datagram, or `None` when none is queued.
    fn received(socket: &UnixDatagram) -> Option<String> {
        let mut buf = [0u8; 4096];
        match socket.recv(&mut buf) {
            Ok(n) => Some(String::from_utf8(buf[..n].to_vec()).unwrap()),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => None,
            Err(e) => panic!("recv on the notify socket: {e}"),
        }
    }

    #[test]
    fn path_socket_receives_each_notification_as_one_datagram() {
        let (_dir, path, socket) = listener();
        let n = Notifier::new(&path).unwrap();
        assert!(n.is_enabled());
        n.ready().unwrap();
        n.status("recording to\nrun-7.mcap").unwrap();
        n.ready_with_status("running").unwrap();
        n.watchdog().unwrap();
        n.stopping().unwrap();
        n.notify("EXTEND_TIMEOUT_USEC=2000000").unwrap();
        assert_eq!(received(&socket).as_deref(), Some("READY=1"));
        assert_eq!(
            received(&socket).as_deref(),
            Some("STATUS=recording to run-7.mcap")
        );
        assert_eq!(
            received(&socket).as_deref(),
            Some("READY=1\nSTATUS=running")
        );
        assert_eq!(received(&socket).as_deref(), Some("WATCHDOG=1"));
        assert_eq!(received(&socket).as_deref(), Some("STOPPING=1"));
        assert_eq!(
            received(&socket).as_deref(),
            Some("EXTEND_TIMEOUT_USEC=2000000")
        );
        assert_eq!(received(&socket), None);
    }

    #[test]
    fn reloading_carries_the_monotonic_clock() {
        let (_dir, path, socket) = listener();
        Notifier::new(&path).unwrap().reloading().unwrap();
        let message = received(&socket).unwrap();
        let (first, second) = message.split_once('\n').unwrap();
        assert_eq!(first, "RELOADING=1");
        let usec = second.strip_prefix("MONOTONIC_USEC=").unwrap();
        assert!(usec.parse::<u64>().unwrap() > 0, "{message}");
    }

    #[test]
    fn abstract_socket_is_reached_by_its_at_name() {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let name = format!(
            "frictiond-test-{}-{}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        );
        let address = SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let socket = UnixDatagram::bind_addr(&address).expect("bind an abstract socket");
        socket.set_nonblocking(true).unwrap();
        let n = Notifier::new(format!("@{name}")).unwrap();
        n.ready().unwrap();
        assert_eq!(received(&socket).as_deref(), Some("READY=1"));
    }

    #[test]
    fn disabled_notifier_sends_nothing_and_succeeds() {
        let n = Notifier::disabled();
        assert!(!n.is_enabled());
        n.ready().unwrap();
        n.status("x").unwrap();
        n.reloading().unwrap();
        n.stopping().unwrap();
    }

    #[test]
    fn unusable_socket_values_are_errors() {
        for value in ["", "@", "relative/notify", "vsock:2:1234"] {
            match Notifier::new(value) {
                Err(SystemdError::InvalidSocket { .. }) => {}
                other => panic!("{value:?}: {other:?}"),
            }
        }
        let long = format!("/{}", "a".repeat(200));
        assert!(matches!(
            Notifier::new(long),
            Err(SystemdError::InvalidSocket { .. })
        ));
    }

    #[test]
    fn sending_to_a_missing_socket_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gone");
        let error = Notifier::new(&path).unwrap().ready().unwrap_err();
        let text = error.to_string();
        assert!(matches!(error, SystemdError::Send { .. }), "{text}");
        assert!(text.contains("READY=1") && text.contains("gone"), "{text}");
    }

    #[test]
    fn watchdog_interval_follows_sd_watchdog_enabled() {
        let os = |s: &'static str| Some(OsStr::new(s));
        assert_eq!(parse_watchdog(None, None, 42).unwrap(), None);
        assert_eq!(parse_watchdog(None, os("42"), 42).unwrap(), None);
        assert_eq!(
            parse_watchdog(os("5000000"), None, 42).unwrap(),
            Some(Duration::from_secs(5))
        );
        assert_eq!(
            parse_watchdog(os("5000000"), os("42"), 42).unwrap(),
            Some(Duration::from_secs(5))
        );
        assert_eq!(parse_watchdog(os("5000000"), os("43"), 42).unwrap(), None);
        for (usec, pid) in [("0", None), ("5s", None), ("-1", None), ("100", os("x"))] {
            assert!(
                matches!(
                    parse_watchdog(os(usec), pid, 42),
                    Err(SystemdError::InvalidWatchdog { .. })
                ),
                "{usec:?} {pid:?}"
            );
        }
    }

    #[test]
    fn watchdog_pings_at_half_the_interval() {
        let (_dir, path, socket) = listener();
        let notifier = Notifier::new(&path).unwrap();
        let mut dog = Watchdog::new(Some(Duration::from_secs(4)), notifier);
        assert_eq!(dog.period(), Some(Duration::from_secs(2)));
        let t0 = Instant::now();
        let at = |ms| t0 + Duration::from_millis(ms);

        dog.tick(t0).unwrap();
        assert_eq!(received(&socket).as_deref(), Some("WATCHDOG=1"));
        for ms in [1, 1000, 1999] {
            dog.tick(at(ms)).unwrap();
        }
        assert_eq!(received(&socket), None);
        dog.tick(at(2000)).unwrap();
        assert_eq!(received(&socket).as_deref(), Some("WATCHDOG=1"));
        // After a stall of several periods: one ping, then the pace resumes from there.
        dog.tick(at(9000)).unwrap();
        dog.tick(at(9001)).unwrap();
        dog.tick(at(10999)).unwrap();
        assert_eq!(received(&socket).as_deref(), Some("WATCHDOG=1"));
        assert_eq!(received(&socket), None);
        dog.tick(at(11000)).unwrap();
        assert_eq!(received(&socket).as_deref(), Some("WATCHDOG=1"));
        assert_eq!(dog.pings(), 4);
    }

    #[test]
    fn watchdog_without_interval_or_socket_never_pings() {
        let (_dir, path, socket) = listener();
        let mut dog = Watchdog::new(None, Notifier::new(&path).unwrap());
        assert_eq!(dog.period(), None);
        dog.tick(Instant::now()).unwrap();
        assert_eq!(received(&socket), None);
        let mut dog = Watchdog::new(Some(Duration::from_secs(1)), Notifier::disabled());
        assert_eq!(dog.period(), None);
        dog.tick(Instant::now()).unwrap();
        assert_eq!(dog.pings(), 0);
    }

    #[test]
    fn realtime_priority_out_of_range_is_refused_before_the_kernel_call() {
        for priority in [0, 100, 255] {
            assert!(
                matches!(
                    set_realtime(priority),
                    Err(SystemdError::PriorityRange { .. })
                ),
                "{priority}"
            );
        }
    }

    #[test]
    fn realtime_switches_the_calling_thread_to_fifo() {
        // A thread of its own, so that no other test runs real-time afterwards.
        let (result, policy) = std::thread::spawn(|| {
            let result = set_realtime(1);
            // SAFETY: a plain query of the calling thread.
            let policy = unsafe { libc::sched_getscheduler(0) };
            (result, policy)
        })
        .join()
        .unwrap();
        result.expect("SCHED_FIFO 1 (the tests run as root, or with RLIMIT_RTPRIO >= 1)");
        assert_eq!(policy, libc::SCHED_FIFO);
        // SAFETY: a plain query of the calling thread.
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_OTHER);
    }

    #[test]
    fn memory_can_be_locked() {
        lock_memory().expect("mlockall (the tests run as root, or with a large RLIMIT_MEMLOCK)");
        // SAFETY: munlockall takes no arguments; it undoes the lock for the other tests.
        assert_eq!(unsafe { libc::munlockall() }, 0);
    }
}
