//! The simulated rig (`frictiond sim`): the simulator's records put onto the live transports
//! at real time, sample and encoder blocks over iceoryx2 and the slow signals (flange torque,
//! thermocouples) as CAN frames through the DBC, with the ground truth of every cycle.

use std::path::PathBuf;

use thiserror::Error;

use super::emit::{EmitCounters, EmitError, Emitter};
use super::Shutdown;
use crate::config::Config;
use crate::record::Record;
use crate::sim::{CycleTruth, SimError, Simulator};
use crate::sources::can::CanPort;
use crate::sources::shm::{ShmError, ShmPublisher, HEADER_LEN};

#[derive(Debug, Error)]
pub enum RigError {
    #[error("simulator: {0}")]
    Sim(#[from] SimError),
    #[error("shared memory: {0}")]
    Shm(#[from] ShmError),
    #[error("{0}")]
    Emit(#[from] EmitError),
}

/// Where and how long the simulated rig runs.
#[derive(Debug, Clone)]
pub struct RigOptions {
    pub shm_service: String,
    pub shm_root: Option<PathBuf>,
    /// Where the CAN frames go (`None`: the slow signals are not sent).
    pub can: Option<CanPort>,
    /// Stop after this much simulated time (s); otherwise only the shutdown signal stops.
    pub duration_s: Option<f64>,
}

/// What the rig did.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct RigSummary {
    pub cycles: u64,
    pub emitted: EmitCounters,
    pub stale_nodes_removed: u64,
}

/// The largest block the simulator publishes (one revolution of every sampled channel), with
/// room to spare.
fn max_block_bytes(config: &Config) -> usize {
    let rig = &config.core;
    let samples = rig.encoder.edges_per_rev as usize * rig.channels.len().max(1);
    2 * (HEADER_LEN + 4 * rig.channels.len() + 9 * samples + 4 * samples)
}

/// Runs the rig at real time until `shutdown` or the duration; calls `on_cycle` with the
/// ground truth of every cycle once its records are out. The truth's `t_end_ns` is on the
/// emitted time base (shifted like the blocks' timestamps), so it equals the `t_end_ns` of the
/// daemon's result for the same cycle.
pub fn run_rig(
    config: &Config,
    options: &RigOptions,
    shutdown: &Shutdown,
    mut on_cycle: impl FnMut(&CycleTruth),
) -> Result<RigSummary, RigError> {
    let mut sim = Simulator::new(&config.core, &config.sim)?;
    let publisher = ShmPublisher::with_root(
        &options.shm_service,
        max_block_bytes(config),
        options.shm_root.as_deref(),
    )?;
    let stale_nodes_removed = publisher.stale_nodes_removed();
    let mut emitter = Emitter::new(
        Some(publisher),
        options.can.as_ref(),
        config.core.signal_map.as_deref(),
    )?;
    let mut batch: Vec<Record> = Vec::new();
    let mut cycles = 0;
    while !shutdown.is_triggered() {
        batch.clear();
        let mut truth = sim.next_cycle(&mut batch);
        emitter.emit_all(&batch);
        truth.t_end_ns += emitter.restamp_ns();
        on_cycle(&truth);
        cycles += 1;
        let done = batch
            .iter()
            .rev()
            .find_map(|r| emitter.elapsed_record_s(r))
            .is_some_and(|s| options.duration_s.is_some_and(|d| s >= d));
        if done {
            break;
        }
    }
    Ok(RigSummary {
        cycles,
        emitted: emitter.counters(),
        stale_nodes_removed,
    })
}
