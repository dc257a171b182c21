//! TDC determination (stub until the TDC work lands).
use super::kinematics::Geometry;
use super::trace::CycleTrace;
use std::collections::VecDeque;

pub fn loss_angle_offset_deg(_t: &CycleTrace, _loss: f64) -> Option<f64> {
    None
}
pub fn model_fit_offset_deg(_t: &CycleTrace, _g: &Geometry, _prior: f64) -> Option<f64> {
    None
}
pub struct TdcEstimate {
    pub offset_deg: f64,
    pub std_deg: f64,
    pub cycles: usize,
}
pub struct TdcEstimator {
    v: VecDeque<f64>,
}
impl TdcEstimator {
    pub fn new(_w: usize) -> Self {
        TdcEstimator { v: VecDeque::new() }
    }
    pub fn push(&mut self, x: Option<f64>) {
        if let Some(x) = x {
            self.v.push_back(x)
        }
    }
    pub fn estimate(&self) -> Option<TdcEstimate> {
        None
    }
}
