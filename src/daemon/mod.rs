//! The live daemon (`frictiond run`): transports → sequencer → logger and core → results.
//!
//! ```text
//!  iceoryx2 thread ─┐                      ┌─► MCAP logger thread (raw first, then results)
//!                   ├─► bounded queue ─► core thread: sequencer → core ─► observer (console,
//!  tokio: CAN tasks ┘   (crossbeam)                                        watchdog, sinks)
//! ```
//!
//! The shared-memory subscriber polls on its own thread; the CAN sources are tasks on a small
//! tokio runtime. Both hand raw records with their arrival instant to one bounded crossbeam
//! queue. The core thread (the caller's) takes them in arrival order, gives each its place in
//! the one sequence, hands it to the logger and then to the core: the log order is the
//! processing order (architecture invariant 2), so a replay of the recording reproduces the
//! live results bit for bit. Nothing here blocks on the logger: a full logger queue is
//! counted, the live results go on.
//!
//! The shutdown signal is a parameter ([`Shutdown`]), so tests stop a run the way SIGTERM
//! does. After it, the sources stop within about 50 ms, the core drains the queue, finishes
//! the cycles that are complete and the logger closes the recording.

pub mod emit;
pub mod fanout;
pub mod latency;
pub(crate) mod outputs;
pub mod record_to;
pub mod rig;

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, RecvTimeoutError, Sender, TrySendError};
use thiserror::Error;

use crate::can_codec::results::ResultFrames;
use crate::config::Config;
use crate::core::{Core, CoreError, Counters, Notice};
use crate::cpus::{CpuSet, Placement, Restore};
use crate::pipeline::Pipeline;
use crate::record::{OperatorEvent, Record};
use crate::recording::writer::RecordingError;
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};
use crate::sequencer::Sequenced;
use crate::sinks::can_results::{run_result_sender, ResultSenderCounters};
use crate::sinks::mcap_logger::{Logger, LoggerReport};
use crate::sources::can::{run_can_source, CanPort, CanSourceCounters};
use crate::sources::shm::{PublisherChange, ShmCounters, ShmError, ShmSubscriber};
use outputs::LiveState;
use record_to::RecordTo;

pub use crate::shutdown::Shutdown;
pub use latency::{LatencyHistogram, LatencySummary};
// The leaf types live below the sinks; the daemon's paths to them stay.
pub use crate::control;
pub use crate::status::{CanStatus, LiveStatus, LoggerStatus};

/// How long the shared-memory thread waits for a block before it looks at the shutdown
/// signal again.
const SHM_POLL: Duration = Duration::from_millis(20);
/// How often the shared-memory thread looks for publishers that came or went.
const PUBLISHER_WATCH: Duration = Duration::from_millis(500);
/// How long the core thread waits for a record before it calls [`Observer::tick`].
const CORE_POLL: Duration = Duration::from_millis(50);
/// How long the core thread keeps draining after the shutdown signal before it stops
/// waiting for sources that do not end.
const DRAIN_LIMIT: Duration = Duration::from_millis(500);
/// How long the start waits for the CAN sources to open their receivers.
const OPEN_LIMIT: Duration = Duration::from_secs(2);
/// How often the core thread hands [`LiveStatus`] to [`Observer::status`].
const STATUS_EVERY: Duration = Duration::from_millis(100);

/// The shared-memory input of a run.
#[derive(Debug, Clone)]
pub struct ShmInput {
    pub service: String,
    /// iceoryx2's root folder (`None`: iceoryx2's default).
    pub root: Option<PathBuf>,
}

impl ShmInput {
    /// The `[live]` settings of a config.
    pub fn from_config(config: &Config) -> ShmInput {
        ShmInput {
            service: config.raw.live.shm_service.clone(),
            root: config.raw.live.shm_root.as_ref().map(PathBuf::from),
        }
    }

    /// Opens the subscriber (and cleans up the resources of dead nodes).
    pub fn subscribe(&self) -> Result<ShmSubscriber, ShmError> {
        ShmSubscriber::with_root(&self.service, self.root.as_deref())
    }
}

/// Where the records of a run come from.
#[derive(Debug, Clone, Default)]
pub struct Inputs {
    pub shm: Option<ShmInput>,
    pub can: Vec<CanPort>,
    /// Operator commands (the HTTP control endpoints).
    pub control: Option<control::ControlReceiver>,
}

/// Where the results go as CAN frames for the test-bed automation (`[can_out]`).
#[derive(Debug, Clone)]
pub struct ResultsToCan {
    pub port: CanPort,
    pub encoder: ResultFrames,
    /// The latest result at most this often; zero: every cycle.
    pub period: Duration,
}

/// How a run goes.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub record: Option<RecordTo>,
    /// Records the queue from the sources to the core holds.
    pub queue_records: usize,
    pub results_to_can: Option<ResultsToCan>,
}

impl RunOptions {
    /// The `[live]` settings of a config, recording as `record` says.
    pub fn from_config(config: &Config, record: Option<RecordTo>) -> RunOptions {
        RunOptions {
            record,
            queue_records: config.raw.live.queue_records,
            results_to_can: None,
        }
    }
}

#[derive(Debug, Error)]
pub enum DaemonError {
    #[error("core: {0}")]
    Core(#[from] CoreError),
    #[error("recording: {0}")]
    Recording(#[from] RecordingError),
    #[error("shared memory: {0}")]
    Shm(#[from] ShmError),
    #[error("cannot start the {what}: {source}")]
    Start {
        what: &'static str,
        source: std::io::Error,
    },
}

/// What the core thread tells its caller while the run goes on. Every method runs on the
/// core thread and must be quick (a slow observer delays the results, never the sources).
pub trait Observer {
    /// The sources are up (systemd `READY=1`).
    fn ready(&mut self) {}
    /// A cycle's result has left the core; `completed` is when the record that completed the
    /// cycle arrived (the end of the run for the cycles finished at shutdown).
    fn result(&mut self, _result: &CycleResult, _completed: Instant) {}
    /// A raw record has its sequence number and goes into the core.
    fn record(&mut self, _record: &Sequenced) {}
    /// A processed trace (`record.trace_every_cycles`) has left the core.
    fn trace(&mut self, _trace: &ProcessedTrace) {}
    /// An operating point (a steady hold or an operator's mark, averaged) has left the core.
    fn point(&mut self, _point: &OperatingPoint) {}
    /// Called at least every 50 ms, also while no records come (systemd watchdog).
    fn tick(&mut self, _now: Instant) {}
    /// The run's counters so far, at most every 100 ms (for the HTTP status and metrics).
    fn status(&mut self, _status: &LiveStatus) {}
    /// The simulator's ground truth of a cycle it has just generated (simulated runs only).
    fn truth(&mut self, _truth: &crate::sim::CycleTruth) {}
}

/// An observer that only takes the results.
pub struct OnResult<F>(pub F);

impl<F: FnMut(&CycleResult)> Observer for OnResult<F> {
    fn result(&mut self, result: &CycleResult, _completed: Instant) {
        (self.0)(result)
    }
}

/// Counts of one CAN source, by interface.
#[derive(Debug, Clone)]
pub struct CanInputReport {
    pub interface: String,
    pub counters: Arc<CanSourceCounters>,
}

/// What a run did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunSummary {
    pub cycles: u64,
    pub records: u64,
    /// Records the sources could not queue because the core's queue was full.
    pub dropped: u64,
    pub counters: Counters,
    pub shm: Option<ShmCounters>,
    #[serde(serialize_with = "can_snapshots")]
    pub can: Vec<CanInputReport>,
    pub latency: LatencySummary,
    /// What the results sender did (`[can_out]`).
    pub results_to_can: Option<Arc<ResultSenderCounters>>,
    /// The core's notices (unknown CAN ids, CAN error states), the first 100.
    #[serde(serialize_with = "as_strings")]
    pub notices: Vec<Notice>,
    pub logger: Option<LoggerReport>,
}

fn can_snapshots<S: serde::Serializer>(can: &[CanInputReport], s: S) -> Result<S::Ok, S::Error> {
    #[derive(serde::Serialize)]
    struct Entry<'a> {
        interface: &'a str,
        counters: crate::sources::can::CanCountsSnapshot,
    }
    s.collect_seq(can.iter().map(|c| Entry {
        interface: &c.interface,
        counters: c.counters.snapshot(),
    }))
}

fn as_strings<S: serde::Serializer>(notices: &[Notice], s: S) -> Result<S::Ok, S::Error> {
    s.collect_seq(notices.iter().map(|n| n.to_string()))
}

/// A raw record and the instant it arrived.
type Arrival = (Record, Instant);

/// Runs the live pipeline on the caller's thread until `shutdown` is triggered.
pub fn run(
    config: &Config,
    inputs: &Inputs,
    options: &RunOptions,
    shutdown: &Shutdown,
    observer: &mut impl Observer,
) -> Result<RunSummary, DaemonError> {
    let mut pipeline = Pipeline::new(Core::new(&config.core)?);
    // Placed before the other threads start, so that they inherit the run's CPUs.
    let (_restore, logger_cpus) = place_threads();
    let mut state = LiveState::start(options.record.as_ref(), config, logger_cpus)?;
    let (tx, rx) = bounded::<Arrival>(options.queue_records.max(1));
    let dropped = Arc::new(AtomicU64::new(0));

    let shm_live = Arc::new(std::sync::Mutex::new(ShmCounters::default()));
    let shm_thread = match &inputs.shm {
        Some(input) => Some(spawn_shm(
            input.subscribe()?,
            tx.clone(),
            shutdown.clone(),
            shm_live.clone(),
        )?),
        None => None,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("frictiond-io")
        .enable_all()
        .build()
        .map_err(|source| DaemonError::Start {
            what: "I/O runtime",
            source,
        })?;
    let (can, can_tasks) = spawn_can(&runtime, &inputs.can, &tx, &dropped, shutdown);
    drop(tx);
    state.results_out = options
        .results_to_can
        .clone()
        .map(|out| spawn_result_sender(&runtime, out, shutdown));
    wait_until_open(&can, &can_tasks);
    observer.ready();

    let mut stopping_since: Option<Instant> = None;
    let mut last_status: Option<Instant> = None;
    // Recordings the operator stopped, still closing.
    let mut closing = Vec::new();
    // The latest record time seen: the time of an operator's mark.
    let mut last_t_ns = i64::MIN;
    loop {
        match rx.recv_timeout(CORE_POLL) {
            Ok((record, arrived)) => {
                if let Some(t) = record.end_ns() {
                    last_t_ns = last_t_ns.max(t);
                }
                let mut out = state.outputs(&mut *observer, Some(arrived));
                let Ok(_) = pipeline.push(record, &mut out);
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if let Some(c) = &inputs.control {
            while let Ok(req) = c.0.try_recv() {
                let answer = match req.command {
                    control::Command::Mark { text } => {
                        let t_ns = if last_t_ns == i64::MIN { 0 } else { last_t_ns };
                        let mark = Record::Event(OperatorEvent {
                            t_ns,
                            kind: "mark".into(),
                            text,
                        });
                        let mut out = state.outputs(&mut *observer, Some(Instant::now()));
                        let Ok(seq) = pipeline.push(mark, &mut out);
                        Ok(control::Done::Marked { seq, t_ns })
                    }
                    control::Command::StopRecording => {
                        Ok(stop_recording(&mut state.logger, &mut closing))
                    }
                    control::Command::StartRecording => start_recording(
                        &mut state.logger,
                        options.record.as_ref(),
                        config,
                        logger_cpus,
                    ),
                };
                tracing::info!(?answer, "operator command");
                let _ = req.reply.send(answer);
            }
        }
        let now = Instant::now();
        observer.tick(now);
        if last_status.is_none_or(|t| now - t >= STATUS_EVERY) {
            last_status = Some(now);
            observer.status(&LiveStatus {
                cycles: state.cycles,
                records: pipeline.next_seq(),
                dropped: dropped.load(Ordering::Relaxed),
                counters: pipeline.counters(),
                shm: inputs
                    .shm
                    .as_ref()
                    .map(|_| *shm_live.lock().unwrap_or_else(|e| e.into_inner())),
                can: can_status(&can),
                logger: state.logger.as_ref().map(Logger::status),
                record_dir: options.record.as_ref().map(|r| r.dir.clone()),
            });
        }
        if shutdown.is_triggered() {
            let since = *stopping_since.get_or_insert(now);
            if now - since > DRAIN_LIMIT {
                tracing::warn!("a source did not stop within 500 ms of the shutdown signal");
                break;
            }
        }
    }
    let Ok(_) = pipeline.finish(&mut state.outputs(&mut *observer, None));
    runtime.shutdown_timeout(Duration::from_millis(200));
    for h in closing {
        let _ = h.join();
    }
    let shm = shm_thread.and_then(|h| h.join().ok());
    Ok(RunSummary {
        cycles: state.cycles,
        records: pipeline.next_seq(),
        dropped: dropped.load(Ordering::Relaxed),
        counters: pipeline.counters(),
        shm,
        can,
        latency: state.latency.summary(),
        results_to_can: state.results_out.map(|(_, c)| c),
        notices: state.notices,
        logger: state.logger.map(Logger::finish),
    })
}

/// The latest result for the CAN results sender, and what the sender did.
pub(crate) type ResultsOut = (
    tokio::sync::watch::Sender<Option<Arc<CycleResult>>>,
    Arc<ResultSenderCounters>,
);

/// Starts one receive task per CAN port on `runtime`; each queues its frames for the core.
fn spawn_can(
    runtime: &tokio::runtime::Runtime,
    ports: &[CanPort],
    tx: &Sender<Arrival>,
    dropped: &Arc<AtomicU64>,
    shutdown: &Shutdown,
) -> (Vec<CanInputReport>, Vec<tokio::task::JoinHandle<()>>) {
    let mut can = Vec::new();
    let mut tasks = Vec::new();
    for port in ports {
        let counters = Arc::new(CanSourceCounters::default());
        can.push(CanInputReport {
            interface: port.interface().to_string(),
            counters: counters.clone(),
        });
        let tx = tx.clone();
        let dropped = dropped.clone();
        let stop = shutdown.clone();
        let port = port.clone();
        tasks.push(runtime.spawn(async move {
            let interface = port.interface().to_string();
            let out = move |record: Record| queue(&tx, &dropped, record);
            if let Err(e) = run_can_source(port, counters, out, stop.wait()).await {
                tracing::error!(interface, error = %e, "CAN source stopped");
            }
        }));
    }
    (can, tasks)
}

/// Starts the results sender on `runtime`. It takes the latest result from a watch channel:
/// the core only swaps a pointer, a slow or failing bus never holds it up.
fn spawn_result_sender(
    runtime: &tokio::runtime::Runtime,
    out: ResultsToCan,
    shutdown: &Shutdown,
) -> ResultsOut {
    let (results_tx, results_rx) = tokio::sync::watch::channel(None);
    let counters = Arc::new(ResultSenderCounters::default());
    let interface = out.port.interface().to_string();
    let task = run_result_sender(
        out.port,
        out.encoder,
        results_rx,
        out.period,
        shutdown.clone(),
        counters.clone(),
    );
    runtime.spawn(async move {
        if let Err(e) = task.await {
            tracing::error!(interface, error = %e, "results to CAN stopped");
        }
    });
    (results_tx, counters)
}

/// The operator's "stop recording": the logger closes its file in the background.
fn stop_recording(
    logger: &mut Option<Logger>,
    closing: &mut Vec<std::thread::JoinHandle<()>>,
) -> control::Done {
    match logger.take() {
        Some(l) => {
            let file = l.status().file;
            closing.extend(finish_in_background(l));
            control::Done::RecordingStopped { file }
        }
        None => control::Done::Unchanged { recording: false },
    }
}

/// The operator's "start recording": a new recording in the run's folder, if it has one.
fn start_recording(
    logger: &mut Option<Logger>,
    to: Option<&RecordTo>,
    config: &Config,
    logger_cpus: Option<CpuSet>,
) -> Result<control::Done, control::Refused> {
    match (&logger, to) {
        (Some(_), _) => Ok(control::Done::Unchanged { recording: true }),
        (None, None) => Err(control::Refused::NotRecording),
        (None, Some(to)) => match to.start_logger(config, logger_cpus) {
            Ok(l) => {
                *logger = Some(l);
                Ok(control::Done::RecordingStarted {
                    dir: to.dir.clone(),
                })
            }
            Err(e) => Err(control::Refused::Start(e.to_string())),
        },
    }
}

/// Places the run's threads (see [`crate::cpus`]) within the CPUs the calling thread may
/// use: pins the calling thread to the run's CPUs until the guard drops, and returns the
/// logger's. Nothing is placed with one CPU or where the set cannot be read.
fn place_threads() -> (Option<Restore>, Option<CpuSet>) {
    let Some(placement) = CpuSet::of_this_thread()
        .map_err(|e| tracing::warn!(error = %e, "the CPUs of the core thread are unknown"))
        .ok()
        .and_then(|allowed| Placement::within(&allowed))
    else {
        return (None, None);
    };
    tracing::debug!(logger = ?placement.logger, others = ?placement.others, "thread placement");
    let restore = Restore::pin(&placement.others)
        .map_err(|e| tracing::warn!(error = %e, "the core thread stays on all CPUs"))
        .ok();
    (restore, Some(placement.logger))
}

/// The CAN sources' counters now, by interface.
fn can_status(can: &[CanInputReport]) -> Vec<CanStatus> {
    can.iter()
        .map(|c| CanStatus {
            interface: c.interface.clone(),
            counters: c.counters.snapshot(),
        })
        .collect()
}

/// Finishes a recording that an operator stopped on a thread of its own, so that the core
/// goes on while the logger drains its queue and closes the file.
fn finish_in_background(logger: Logger) -> Option<std::thread::JoinHandle<()>> {
    let spawned = std::thread::Builder::new()
        .name("frictiond-logger-finish".into())
        .spawn(move || {
            let report = logger.finish();
            match &report.status.error {
                None => tracing::info!(
                    written = report.status.written,
                    "recording stopped by the operator"
                ),
                Some(e) => tracing::error!(error = %e, "the stopped recording failed"),
            }
        });
    spawned
        .map_err(
            |e| tracing::error!(error = %e, "cannot start the thread that closes the recording"),
        )
        .ok()
}

/// Waits (up to [`OPEN_LIMIT`]) until every CAN source has its receiver open, has reported its
/// link down (it waits for the interface then), or has ended, so that nothing sent after
/// "ready" is missed.
fn wait_until_open(can: &[CanInputReport], tasks: &[tokio::task::JoinHandle<()>]) {
    let start = Instant::now();
    let pending = || {
        can.iter().zip(tasks).any(|(c, t)| {
            let s = c.counters.snapshot();
            s.opens == 0 && s.link_down == 0 && !t.is_finished()
        })
    };
    while pending() && start.elapsed() < OPEN_LIMIT {
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Queues a record from an async source without blocking it; a full queue is counted.
fn queue(tx: &Sender<Arrival>, dropped: &AtomicU64, record: Record) {
    match tx.try_send((record, Instant::now())) {
        Ok(()) => {}
        Err(TrySendError::Full(_)) => {
            dropped.fetch_add(1, Ordering::Relaxed);
        }
        // The core has stopped: the run is ending.
        Err(TrySendError::Disconnected(_)) => {}
    }
}

/// Logs a change of the shared-memory publishers and turns it into an event for the log.
fn publisher_event(change: PublisherChange) -> Record {
    let (kind, text) = match change {
        PublisherChange::Connected { publishers } => {
            tracing::info!(publishers, "shared memory: DAQ front end connected");
            (
                "shm_publisher_connected",
                format!("{publishers} publisher(s)"),
            )
        }
        PublisherChange::Lost { dead_nodes_removed } => {
            tracing::warn!(
                dead_nodes_removed,
                "shared memory: the DAQ front end went away; waiting for it to come back"
            );
            (
                "shm_publisher_lost",
                format!("{dead_nodes_removed} dead node(s) cleaned up"),
            )
        }
    };
    Record::Event(OperatorEvent {
        t_ns: emit::realtime_ns(),
        kind: kind.into(),
        text,
    })
}

/// The shared-memory thread: polls the subscriber and queues its records until shutdown.
fn spawn_shm(
    mut subscriber: ShmSubscriber,
    tx: Sender<Arrival>,
    shutdown: Shutdown,
    live: Arc<std::sync::Mutex<ShmCounters>>,
) -> Result<std::thread::JoinHandle<ShmCounters>, DaemonError> {
    std::thread::Builder::new()
        .name("frictiond-shm".into())
        .spawn(move || {
            let mut records = Vec::new();
            let mut last_watch = Instant::now() - PUBLISHER_WATCH;
            let mut last_share = Instant::now() - STATUS_EVERY;
            while !shutdown.is_triggered() {
                if last_share.elapsed() >= STATUS_EVERY {
                    last_share = Instant::now();
                    *live.lock().unwrap_or_else(|e| e.into_inner()) = subscriber.counters();
                }
                if last_watch.elapsed() >= PUBLISHER_WATCH {
                    last_watch = Instant::now();
                    if let Some(change) = subscriber.watch_publishers() {
                        records.push(publisher_event(change));
                    }
                }
                if let Err(e) = subscriber.recv_timeout(&mut records, SHM_POLL) {
                    tracing::error!(error = %e, "shared-memory source failed");
                    std::thread::sleep(SHM_POLL);
                }
                let arrived = Instant::now();
                for record in records.drain(..) {
                    // The shared-memory queue keeps its own history: blocking here holds the
                    // blocks in iceoryx2's buffer, where an overrun shows as a counted gap.
                    if tx.send((record, arrived)).is_err() {
                        return subscriber.counters();
                    }
                }
            }
            subscriber.counters()
        })
        .map_err(|source| DaemonError::Start {
            what: "shared-memory thread",
            source,
        })
}
