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
