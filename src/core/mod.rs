//! The pipeline core: pure, deterministic, no I/O and no clock.

pub mod butterworth;
pub mod kinematics;
pub mod pegging;
pub mod tdc;
pub mod trace;
