//! The simulated rig (placeholder; filled in by the simulator work).

use serde::{Deserialize, Serialize};

/// Simulator settings, the `[sim]` table of the config.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimParams {}

/// A problem in `[sim]`, named by its key below `sim.`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimProblem {
    pub key: String,
    pub message: String,
}

/// Checks the `[sim]` table.
pub fn validate(_p: &SimParams) -> Vec<SimProblem> {
    Vec::new()
}

#[derive(Debug, thiserror::Error)]
#[error("sim")]
pub struct SimError;
pub struct CycleTruth {
    pub t_end_ns: i64,
}
pub struct Simulator;
impl Simulator {
    pub fn new(_c: &crate::config::Config) -> Result<Self, SimError> {
        Err(SimError)
    }
    pub fn next_cycle(&mut self, _out: &mut Vec<crate::record::Record>) -> CycleTruth {
        CycleTruth { t_end_ns: 0 }
    }
}
