//! The core's first stage for CAN: raw frames → DBC decode → scalar samples, with counters of
//! every outcome, the controller's error state from error frames, and notices for the driver
//! to log (an unknown identifier once, each change of a bus's error state).
//!
//! Pure: the decoder is the config's [`SignalMap`](crate::can_codec::dbc::SignalMap), built
//! from DBC texts the config carries.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;

use crate::can_codec::dbc::DecodeOutcome;
use crate::can_codec::error_class::{classify_error, CanErrorKind};
use crate::record::CanFrame;

/// Counts of what became of the CAN frames the core saw.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct CanCounters {
    /// Frames decoded through a DBC message (mapped signals or not).
    pub decoded: u64,
    /// Samples the decoded frames gave.
    pub samples: u64,
    /// Decoded frames with a value outside its DBC range (the cycle is flagged).
    pub out_of_range: u64,
    /// Frames whose identifier no DBC message has.
    pub unknown_id: u64,
    /// Frames shorter than their mapped signals need.
    pub wrong_length: u64,
    /// Frames whose multiplexer value selects no signal.
    pub mux_without_signals: u64,
    /// Remote transmission requests (no data).
    pub rtr: u64,
    /// Error frames of every kind.
    pub error_frames: u64,
    pub bus_off: u64,
    pub error_passive: u64,
    pub error_warning: u64,
    /// Frames seen while the config had no DBC texts, so nothing could be decoded.
    pub undecoded: u64,
    /// Notices dropped because the driver did not drain them.
    pub notices_dropped: u64,
}

/// Something the driver should log once, not per frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Notice {
    /// The first frame of an identifier that no DBC message has, on this interface.
    UnknownCanId {
        interface: String,
        id: u32,
        extended: bool,
        t_ns: i64,
    },
    /// A bus's controller changed its error state (from error frames).
    CanErrorState {
        interface: String,
        state: CanErrorKind,
        t_ns: i64,
    },
}

impl fmt::Display for Notice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Notice::UnknownCanId {
                interface,
                id,
                extended,
                t_ns,
            } => {
                let width = if *extended { 8 } else { 3 };
                write!(
                    f,
                    "{interface}: CAN id {id:#0w$x} is in no DBC file (first at t = {t_ns} ns); its frames are counted, not decoded",
                    w = width + 2
                )
            }
            Notice::CanErrorState {
                interface,
                state,
                t_ns,
            } => {
                let what = match state {
                    CanErrorKind::Active => "error-active again",
                    CanErrorKind::Warning => "at the error warning level",
                    CanErrorKind::Passive => "error-passive",
                    CanErrorKind::BusOff => "BUS-OFF",
                    CanErrorKind::Other => "reporting errors",
                };
                write!(f, "{interface}: CAN controller {what} (t = {t_ns} ns)")
            }
        }
    }
}

/// At most this many distinct unknown identifiers are remembered (and noticed).
const MAX_UNKNOWN_IDS: usize = 4096;
/// At most this many notices wait for the driver; older ones are dropped and counted.
const MAX_NOTICES: usize = 1024;

/// The CAN state of the core besides the decoder: counters, notices, error states.
#[derive(Debug, Default)]
pub(crate) struct CanState {
    pub counters: CanCounters,
    unknown: BTreeSet<(String, u32, bool)>,
    error_state: BTreeMap<String, CanErrorKind>,
    pub notices: Vec<Notice>,
}

impl CanState {
    fn notice(&mut self, n: Notice) {
        if self.notices.len() >= MAX_NOTICES {
            self.notices.remove(0);
            self.counters.notices_dropped += 1;
        }
        self.notices.push(n);
    }

    /// Counts what became of one frame.
    pub fn count(&mut self, frame: &CanFrame, outcome: DecodeOutcome) {
        let c = &mut self.counters;
        match outcome {
            DecodeOutcome::Decoded {
                samples,
                out_of_range,
            } => {
                c.decoded += 1;
                c.samples += samples as u64;
                if out_of_range {
                    c.out_of_range += 1;
                }
            }
            DecodeOutcome::UnknownId { id, extended } => self.unknown_id(frame, id, extended),
            DecodeOutcome::WrongLength { .. } => c.wrong_length += 1,
            DecodeOutcome::MuxWithoutSignals { .. } => c.mux_without_signals += 1,
            DecodeOutcome::ErrorFrame => self.error_frame(frame),
            DecodeOutcome::Rtr => c.rtr += 1,
        }
    }

    /// Counts an unknown identifier; notices it the first time on its interface.
    fn unknown_id(&mut self, frame: &CanFrame, id: u32, extended: bool) {
        self.counters.unknown_id += 1;
        if self.unknown.len() >= MAX_UNKNOWN_IDS {
            return;
        }
        if self.unknown.insert((frame.interface.clone(), id, extended)) {
            self.notice(Notice::UnknownCanId {
                interface: frame.interface.clone(),
                id,
                extended,
                t_ns: frame.t_ns,
            });
        }
    }

    /// Counts an error frame; notices a change of the controller's state.
    pub fn error_frame(&mut self, frame: &CanFrame) {
        self.counters.error_frames += 1;
        let kind = classify_error(frame).state();
        match kind {
            CanErrorKind::BusOff => self.counters.bus_off += 1,
            CanErrorKind::Passive => self.counters.error_passive += 1,
            CanErrorKind::Warning => self.counters.error_warning += 1,
            CanErrorKind::Active | CanErrorKind::Other => {}
        }
        if kind == CanErrorKind::Other {
            return;
        }
        let before = self
            .error_state
            .get(&frame.interface)
            .copied()
            .unwrap_or(CanErrorKind::Active);
        if before != kind {
            self.error_state.insert(frame.interface.clone(), kind);
            self.notice(Notice::CanErrorState {
                interface: frame.interface.clone(),
                state: kind,
                t_ns: frame.t_ns,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can_codec::error_class::err;
    use crate::record::can_flag;

    fn kind(frame: &CanFrame) -> CanErrorKind {
        classify_error(frame).state()
    }

    fn error(id: u32, data1: u8) -> CanFrame {
        CanFrame {
            interface: "can0".into(),
            id,
            flags: can_flag::ERROR,
            data: vec![0, data1, 0, 0, 0, 0, 0, 0],
            t_ns: 5,
            hw_t_ns: None,
        }
    }

    #[test]
    fn error_frames_are_classified_by_class_and_controller_byte() {
        assert_eq!(kind(&error(err::BUSOFF, 0)), CanErrorKind::BusOff);
        assert_eq!(
            kind(&error(err::BUSOFF | err::CRTL, err::CRTL_RX_PASSIVE)),
            CanErrorKind::BusOff
        );
        for b in [err::CRTL_RX_PASSIVE, err::CRTL_TX_PASSIVE] {
            assert_eq!(kind(&error(err::CRTL, b)), CanErrorKind::Passive);
        }
        for b in [err::CRTL_RX_WARNING, err::CRTL_TX_WARNING] {
            assert_eq!(kind(&error(err::CRTL, b)), CanErrorKind::Warning);
        }
        // The controller byte only counts for a controller error.
        assert_eq!(
            kind(&error(0x08, err::CRTL_TX_PASSIVE)),
            CanErrorKind::Other
        );
        assert_eq!(kind(&error(err::RESTARTED, 0)), CanErrorKind::Active);
        // A short error frame is no panic.
        let mut f = error(err::CRTL, 0);
        f.data.clear();
        assert_eq!(kind(&f), CanErrorKind::Other);
    }

    #[test]
    fn a_state_change_is_noticed_once_and_unknown_ids_once_per_interface() {
        let mut s = CanState::default();
        s.error_frame(&error(err::CRTL, err::CRTL_RX_PASSIVE));
        s.error_frame(&error(err::CRTL, err::CRTL_RX_PASSIVE));
        s.error_frame(&error(err::BUSOFF, 0));
        s.error_frame(&error(0x08, 0));
        s.error_frame(&error(err::RESTARTED, 0));
        let states: Vec<CanErrorKind> = s
            .notices
            .iter()
            .map(|n| match n {
                Notice::CanErrorState { state, .. } => *state,
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(
            states,
            [
                CanErrorKind::Passive,
                CanErrorKind::BusOff,
                CanErrorKind::Active
            ]
        );
        assert_eq!(s.counters.error_frames, 5);
        assert_eq!(s.counters.error_passive, 2);
        assert_eq!(s.counters.bus_off, 1);
        s.notices.clear();
        let f = error(0x123, 0);
        s.unknown_id(&f, 0x123, false);
        s.unknown_id(&f, 0x123, false);
        let mut g = f.clone();
        g.interface = "can1".into();
        s.unknown_id(&g, 0x123, false);
        assert_eq!(s.counters.unknown_id, 3);
        assert_eq!(s.notices.len(), 2);
        assert_eq!(
            s.notices[0].to_string(),
            "can0: CAN id 0x123 is in no DBC file (first at t = 5 ns); its frames are counted, not decoded"
        );
    }
}
