//! Pegging (stub until the pegging work lands).
use super::trace::{CycleTrace, VolumeTable};
use crate::config::Pegging;

#[derive(Debug, thiserror::Error)]
pub enum PegError {
    #[error("x")]
    X,
}
pub fn peg_offset_bar(
    _m: &Pegging,
    _t: &CycleTrace,
    _v: &VolumeTable,
    _r: Option<&[f64]>,
) -> Result<f64, PegError> {
    Ok(0.0)
}
