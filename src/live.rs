//! The live path with the simulated rig (the first form of `frictiond demo`): simulator →
//! sequencer → MCAP logger and core → results.
//!
//! The shutdown signal is a parameter (as in mini-redis), so tests drive it; pacing to real
//! time uses the wall clock here, in the driver, never in the core.

use std::time::Instant;

use thiserror::Error;

use crate::config::Config;
use crate::core::{Core, CoreError, Counters, Notice};
pub use crate::daemon::record_to::{RecordTo, DBC_MEDIA_TYPE};
use crate::daemon::{drain_traces_and_notices, Observer};
use crate::recording::writer::RecordingError;
use crate::result::CycleResult;
use crate::sequencer::Sequencer;
use crate::sim::can_out::ScalarToCan;
use crate::sim::{SimError, Simulator};
use crate::sinks::mcap_logger::{Logger, LoggerReport};

/// The interface name of the simulated rig's CAN frames.
pub const SIM_CAN_INTERFACE: &str = "sim0";

/// How a live run goes.
#[derive(Debug, Clone, Default)]
pub struct LiveOptions {
    /// Stop after this much simulated time (s); otherwise only the shutdown signal stops.
    pub duration_s: Option<f64>,
    pub record: Option<RecordTo>,
}

#[derive(Debug, Error)]
pub enum LiveError {
    #[error("simulator: {0}")]
    Sim(#[from] SimError),
    #[error("core: {0}")]
    Core(#[from] CoreError),
    #[error("recording: {0}")]
    Recording(#[from] RecordingError),
}

/// What a live run did.
#[derive(Debug, Clone)]
pub struct LiveSummary {
    pub cycles: u64,
    pub records: u64,
    pub counters: Counters,
    pub logger: Option<LoggerReport>,
    /// The core's notices (unknown CAN ids, CAN error states), the first 100.
    pub notices: Vec<Notice>,
}

/// Hands the finished cycles to the log and the observer; returns how many there were.
fn emit(
    results: &mut Vec<CycleResult>,
    logger: &Option<Logger>,
    observer: &mut impl Observer,
) -> u64 {
    let now = Instant::now();
    let n = results.len() as u64;
    for r in results.drain(..) {
        if let Some(l) = logger {
            l.result(&r);
        }
        observer.result(&r, now);
    }
    n
}

/// Runs the simulated rig through the core until `shutdown` is set or the duration is over;
/// tells `observer` of every record, result and trace.
pub fn run_simulated(
    config: &Config,
    options: &LiveOptions,
    shutdown: &crate::daemon::Shutdown,
    observer: &mut impl Observer,
) -> Result<LiveSummary, LiveError> {
    let mut sim = Simulator::new(&config.core, &config.sim)?;
    let mut core = Core::new(&config.core)?;
    let logger = match &options.record {
        Some(to) => Some(to.start_logger(config)?),
        None => None,
    };
    // With a DBC mapping, the simulated rig sends its `[can]`-mapped channels as CAN frames,
    // so that the core's decode stage runs as on the rig.
    let mut to_can = config.core.signal_map.as_deref().map(ScalarToCan::new);
    let mut sequencer = Sequencer::new();
    let mut t0_ns: Option<i64> = None;
    let mut batch = Vec::new();
    let mut results = Vec::new();
    let mut cycles = 0u64;
    let mut notices = Vec::new();
    while !shutdown.is_triggered() {
        batch.clear();
        let truth = sim.next_cycle(&mut batch);
        observer.truth(&truth);
        if let Some(c) = &mut to_can {
            c.convert_records(&mut batch, SIM_CAN_INTERFACE);
        }
        for record in batch.drain(..) {
            let s = sequencer.assign(record);
            observer.record(&s);
            // Raw first: the log gets the record before the core processes it.
            if let Some(l) = &logger {
                l.raw(s.clone());
            }
            core.push(&s.record, &mut results);
        }
        cycles += emit(&mut results, &logger, observer);
        drain_traces_and_notices(&mut core, &logger, observer, &mut notices);
        let t0 = *t0_ns.get_or_insert(truth.t_end_ns);
        let sim_s = (truth.t_end_ns - t0) as f64 * 1e-9;
        if options.duration_s.is_some_and(|d| sim_s >= d) {
            break;
        }
    }
    core.finish(&mut results);
    cycles += emit(&mut results, &logger, observer);
    drain_traces_and_notices(&mut core, &logger, observer, &mut notices);
    Ok(LiveSummary {
        cycles,
        records: sequencer.next_seq(),
        counters: core.counters(),
        logger: logger.map(Logger::finish),
        notices,
    })
}
