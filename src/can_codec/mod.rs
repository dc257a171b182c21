//! The pure CAN codec: DBC files parsed and joined with the signal mapping ([`dbc`]), error
//! frames classified ([`error_class`]), and results encoded as frames ([`results`]).
//!
//! **Architecture invariant:** no socket, no clock, no config. The core decodes frames
//! through this module; the sources' receive loop and the sinks' send loop wrap it. The one
//! file access, [`dbc::Dbc::load`], is a thin wrapper over [`dbc::Dbc::parse`] for tools and
//! tests: the pipeline takes the DBC texts the config carries.

pub mod dbc;
pub mod error_class;
pub mod results;

/// The largest data length of a classic CAN frame.
pub const CAN_MAX_DATA: usize = 8;
/// The largest data length of a CAN FD frame.
pub const CANFD_MAX_DATA: usize = 64;
/// The largest 11-bit identifier.
pub const STANDARD_ID_MAX: u32 = 0x7FF;
/// The largest 29-bit identifier (also the mask of an error frame's class bits).
pub const EXTENDED_ID_MAX: u32 = 0x1FFF_FFFF;
