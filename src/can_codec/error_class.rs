//! Classification of CAN error frames after `linux/can/error.h`.

use crate::record::{can_flag, CanFrame};

/// The constants of `linux/can/error.h` that [`classify_error`] reads.
pub mod err {
    /// Class bits in the error frame's identifier.
    pub const TX_TIMEOUT: u32 = 0x0001;
    pub const LOSTARB: u32 = 0x0002;
    pub const CRTL: u32 = 0x0004;
    pub const PROT: u32 = 0x0008;
    pub const TRX: u32 = 0x0010;
    pub const ACK: u32 = 0x0020;
    pub const BUSOFF: u32 = 0x0040;
    pub const BUSERROR: u32 = 0x0080;
    pub const RESTARTED: u32 = 0x0100;
    /// `data[6]` and `data[7]` carry the tx and rx error counters.
    pub const CNT: u32 = 0x0200;

    /// Controller state bits in `data[1]` (with [`CRTL`]).
    pub const CRTL_RX_OVERFLOW: u8 = 0x01;
    pub const CRTL_TX_OVERFLOW: u8 = 0x02;
    pub const CRTL_RX_WARNING: u8 = 0x04;
    pub const CRTL_TX_WARNING: u8 = 0x08;
    pub const CRTL_RX_PASSIVE: u8 = 0x10;
    pub const CRTL_TX_PASSIVE: u8 = 0x20;
    pub const CRTL_ACTIVE: u8 = 0x40;
}

/// What an error frame reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ErrorClass {
    /// The class bits (`err::TX_TIMEOUT` ... `err::CNT`); 0 for a frame that is no error frame.
    pub classes: u32,
    /// The controller state bits of `data[1]` when the class has [`err::CRTL`], else 0.
    pub controller: u8,
    /// The protocol violation type (`data[2]`) and location (`data[3]`) with [`err::PROT`].
    pub protocol: Option<(u8, u8)>,
    /// The transceiver status (`data[4]`) with [`err::TRX`].
    pub transceiver: Option<u8>,
    /// The transmit and receive error counters (`data[6]`, `data[7]`) with [`err::CNT`].
    pub error_counters: Option<(u8, u8)>,
}

impl ErrorClass {
    /// The controller state reported; the most severe state wins.
    pub fn state(&self) -> CanErrorKind {
        if self.is_bus_off() {
            CanErrorKind::BusOff
        } else if self.is_error_passive() {
            CanErrorKind::Passive
        } else if self.is_error_warning() {
            CanErrorKind::Warning
        } else if self.is_restarted() || self.is_error_active() {
            CanErrorKind::Active
        } else {
            CanErrorKind::Other
        }
    }

    /// Whether this is no error at all (not an error frame, or one with no class bits).
    pub fn is_none(&self) -> bool {
        self.classes == 0
    }
    /// The controller went bus-off.
    pub fn is_bus_off(&self) -> bool {
        self.classes & err::BUSOFF != 0
    }
    /// The controller is error-passive (receive or transmit counter above 127).
    pub fn is_error_passive(&self) -> bool {
        self.controller & (err::CRTL_RX_PASSIVE | err::CRTL_TX_PASSIVE) != 0
    }
    /// The controller reached the error-warning level (a counter above 95).
    pub fn is_error_warning(&self) -> bool {
        self.controller & (err::CRTL_RX_WARNING | err::CRTL_TX_WARNING) != 0
    }
    /// The controller is back to error-active.
    pub fn is_error_active(&self) -> bool {
        self.controller & err::CRTL_ACTIVE != 0
    }
    /// The controller was restarted after bus-off.
    pub fn is_restarted(&self) -> bool {
        self.classes & err::RESTARTED != 0
    }
    /// The controller's receive or transmit buffer overflowed.
    pub fn is_controller_overflow(&self) -> bool {
        self.controller & (err::CRTL_RX_OVERFLOW | err::CRTL_TX_OVERFLOW) != 0
    }

    /// Short names of everything reported, for logs and events (`bus_off`, `error_passive`,
    /// ...), in the order of `linux/can/error.h`.
    pub fn names(&self) -> Vec<&'static str> {
        let mut names = Vec::new();
        let classes = [
            (err::TX_TIMEOUT, "tx_timeout"),
            (err::LOSTARB, "lost_arbitration"),
            (err::CRTL, "controller"),
            (err::PROT, "protocol_violation"),
            (err::TRX, "transceiver"),
            (err::ACK, "no_ack"),
            (err::BUSOFF, "bus_off"),
            (err::BUSERROR, "bus_error"),
            (err::RESTARTED, "restarted"),
            (err::CNT, "error_counters"),
        ];
        names.extend(
            classes
                .iter()
                .filter(|(bit, _)| self.classes & bit != 0)
                .map(|(_, name)| *name),
        );
        let controller = [
            (err::CRTL_RX_OVERFLOW, "rx_overflow"),
            (err::CRTL_TX_OVERFLOW, "tx_overflow"),
            (err::CRTL_RX_WARNING, "rx_warning"),
            (err::CRTL_TX_WARNING, "tx_warning"),
            (err::CRTL_RX_PASSIVE, "rx_passive"),
            (err::CRTL_TX_PASSIVE, "tx_passive"),
            (err::CRTL_ACTIVE, "error_active"),
        ];
        names.extend(
            controller
                .iter()
                .filter(|(bit, _)| self.controller & bit != 0)
                .map(|(_, name)| *name),
        );
        names
    }
}

/// What an error frame says about its controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum CanErrorKind {
    /// Back to normal: restarted after bus-off, or error-active again.
    Active,
    /// An error counter reached the warning level.
    Warning,
    /// The controller is error-passive.
    Passive,
    /// The controller is bus-off: it neither sends nor receives.
    BusOff,
    /// Another error (protocol, arbitration, transceiver, ACK): no change of state.
    Other,
}

/// Classifies an error frame: its class bits and, where the class says so, the controller
/// state, protocol violation, transceiver status and error counters from its data bytes. A
/// frame without the [`can_flag::ERROR`] flag classifies as [`ErrorClass::is_none`]; missing
/// data bytes read as 0. Pure.
pub fn classify_error(frame: &CanFrame) -> ErrorClass {
    if frame.flags & can_flag::ERROR == 0 {
        return ErrorClass::default();
    }
    let byte = |i: usize| frame.data.get(i).copied().unwrap_or(0);
    let classes = frame.id & super::EXTENDED_ID_MAX;
    ErrorClass {
        classes,
        controller: if classes & err::CRTL != 0 { byte(1) } else { 0 },
        protocol: (classes & err::PROT != 0).then(|| (byte(2), byte(3))),
        transceiver: (classes & err::TRX != 0).then(|| byte(4)),
        error_counters: (classes & err::CNT != 0).then(|| (byte(6), byte(7))),
    }
}
