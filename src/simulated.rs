//! The simulated rig run in process (`frictiond demo` without transports): simulator →
//! pipeline step (sequencer → MCAP logger and core) → results.
//!
//! The shutdown signal is a parameter (as in mini-redis), so tests drive it; pacing to real
//! time uses the wall clock here, in the driver, never in the core.

use thiserror::Error;

use crate::config::Config;
use crate::core::{Core, CoreError, Counters, Notice};
use crate::daemon::outputs::LiveState;
use crate::daemon::record_to::RecordTo;
use crate::daemon::Observer;
use crate::pipeline::Pipeline;
use crate::recording::writer::RecordingError;
use crate::sim::can_out::ScalarToCan;
use crate::sim::{SimError, Simulator};
use crate::sinks::mcap_logger::{Logger, LoggerReport};

/// The interface name of the simulated rig's CAN frames.
pub const SIM_CAN_INTERFACE: &str = "sim0";

/// How a simulated run goes.
#[derive(Debug, Clone, Default)]
pub struct SimulatedOptions {
    /// Stop after this much simulated time (s); otherwise only the shutdown signal stops.
    pub duration_s: Option<f64>,
    pub record: Option<RecordTo>,
}

#[derive(Debug, Error)]
pub enum SimulatedError {
    #[error("simulator: {0}")]
    Sim(#[from] SimError),
    #[error("core: {0}")]
    Core(#[from] CoreError),
    #[error("recording: {0}")]
    Recording(#[from] RecordingError),
}

/// What a simulated run did.
#[derive(Debug, Clone)]
pub struct SimulatedSummary {
    pub cycles: u64,
    pub records: u64,
    pub counters: Counters,
    pub logger: Option<LoggerReport>,
    /// The core's notices (unknown CAN ids, CAN error states), the first 100.
    pub notices: Vec<Notice>,
}

/// Runs the simulated rig through the core until `shutdown` is set or the duration is over;
/// tells `observer` of every record, result and trace.
pub fn run(
    config: &Config,
    options: &SimulatedOptions,
    shutdown: &crate::shutdown::Shutdown,
    observer: &mut impl Observer,
) -> Result<SimulatedSummary, SimulatedError> {
    let mut sim = Simulator::new(&config.core, &config.sim)?;
    let mut pipeline = Pipeline::new(Core::new(&config.core)?);
    let mut state = LiveState::start(options.record.as_ref(), config, None)?;
    // With a DBC mapping, the simulated rig sends its `[can]`-mapped channels as CAN frames,
    // so that the core's decode stage runs as on the rig.
    let mut to_can = config.core.signal_map.as_deref().map(ScalarToCan::new);
    let mut t0_ns: Option<i64> = None;
    let mut batch = Vec::new();
    while !shutdown.is_triggered() {
        batch.clear();
        let truth = sim.next_cycle(&mut batch);
        observer.truth(&truth);
        if let Some(c) = &mut to_can {
            c.convert_records(&mut batch, SIM_CAN_INTERFACE);
        }
        let mut out = state.outputs(&mut *observer, None);
        for record in batch.drain(..) {
            let Ok(_) = pipeline.push(record, &mut out);
        }
        let t0 = *t0_ns.get_or_insert(truth.t_end_ns);
        let sim_s = (truth.t_end_ns - t0) as f64 * 1e-9;
        if options.duration_s.is_some_and(|d| sim_s >= d) {
            break;
        }
    }
    let Ok(_) = pipeline.finish(&mut state.outputs(&mut *observer, None));
    Ok(SimulatedSummary {
        cycles: state.cycles,
        records: pipeline.next_seq(),
        counters: pipeline.counters(),
        logger: state.logger.map(Logger::finish),
        notices: state.notices,
    })
}
