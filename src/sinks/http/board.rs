//! What the operator page shows beyond the latest result: the FMEP trend of the last cycles,
//! the latest processed pressure trace of every cylinder, and whether the operating point is
//! steady.
//!
//! The core thread updates the board under a short lock (a push onto a ring, an `Arc` swap);
//! the handlers copy out what they serve.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

use crate::core::steady::{Steadiness, SteadyBands, SteadyDetector};
use crate::result::{CycleResult, ProcessedTrace};

/// Cycles in the trend.
pub const TREND_CYCLES: usize = 600;

/// One cycle of the trend.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TrendPoint {
    pub cycle: u64,
    pub t_end_ns: i64,
    pub valid: bool,
    pub fmep_bar: Option<f64>,
    /// The rolling mean and its 95 % half-width, when there are statistics.
    pub fmep_mean_bar: Option<f64>,
    pub fmep_ci95_bar: Option<f64>,
    pub friction_torque_nm: Option<f64>,
    pub speed_rpm: Option<f64>,
}

/// The body of `/api/v1/trend`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Trend {
    pub points: Vec<TrendPoint>,
    pub steady: Steadiness,
}

/// The body of `/api/v1/traces`: the latest trace of each cylinder.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Traces {
    pub traces: Vec<Arc<ProcessedTrace>>,
}

#[derive(Debug)]
pub struct Board {
    trend: VecDeque<TrendPoint>,
    traces: BTreeMap<u32, Arc<ProcessedTrace>>,
    steady: SteadyDetector,
}

impl Board {
    pub fn new(bands: SteadyBands) -> Board {
        Board {
            trend: VecDeque::with_capacity(TREND_CYCLES),
            traces: BTreeMap::new(),
            steady: SteadyDetector::new(bands),
        }
    }

    pub fn result(&mut self, r: &CycleResult) {
        if self.trend.len() == TREND_CYCLES {
            self.trend.pop_front();
        }
        self.trend.push_back(TrendPoint {
            cycle: r.cycle,
            t_end_ns: r.t_end_ns,
            valid: r.valid,
            fmep_bar: r.fmep_bar,
            fmep_mean_bar: r.stats.as_ref().map(|s| s.fmep_mean_bar),
            fmep_ci95_bar: r.stats.as_ref().map(|s| s.fmep_ci95_bar),
            friction_torque_nm: r.friction_torque_nm,
            speed_rpm: r.speed_rpm,
        });
        self.steady.push(r);
    }

    pub fn trace(&mut self, t: &ProcessedTrace) {
        self.traces.insert(t.cylinder, Arc::new(t.clone()));
    }

    pub fn trend(&self) -> Trend {
        Trend {
            points: self.trend.iter().copied().collect(),
            steady: self.steady.steadiness(),
        }
    }

    pub fn steadiness(&self) -> Steadiness {
        self.steady.steadiness()
    }

    pub fn traces(&self) -> Traces {
        Traces {
            traces: self.traces.values().cloned().collect(),
        }
    }
}
