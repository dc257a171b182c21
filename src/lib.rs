//! frictiond: online friction (FMEP) analysis for motored engine test rigs.
//!
//! The crate is laid out as the pipeline it implements, in layers that import only downward
//! (README "Architecture"; `tests/suite/layers.rs` keeps them so):
//!
//! ```text
//! sources ──► core (pure, deterministic) ──► sinks
//! ```
//!
//! - [`record`] is the raw record model: what arrived from a source, before any processing
//!   (encoder edge blocks, angle- or time-clocked sample blocks, slow scalar samples).
//! - [`sources`] turn inputs into records: [`sources::shm`] takes sample blocks over iceoryx2,
//!   [`sources::can`] CAN frames over SocketCAN (or the in-process bus), [`can_codec::dbc`]
//!   decodes them through DBC files; [`sources::csv`] reads angle-resolved traces and
//!   [`sources::traces`] turns them into records with a synthetic encoder; the simulated rig in
//!   [`sim`] emits the records of a running engine together with its ground truth.
//! - [`core`] is the pipeline core, a pure state machine from records to per-cycle results:
//!   CAN decode, angle domain, cycle assembly, Butterworth filter, TDC, pegging, thermodynamics, friction
//!   and rolling statistics. It does no I/O and reads no clock.
//! - [`sequencer`] is the single merge point of a live run: every record gets its place in one
//!   sequence, which the logger writes and the core consumes.
//! - [`result`] is the per-cycle result, the JSON Lines contract, and the operating point (a
//!   steady hold or an operator's mark averaged).
//! - [`shutdown`] is the signal passed into every live loop, [`control`] the operator
//!   commands to a running core, [`status`] a live run's counters as the viewers read them:
//!   leaf types below the sinks.
//! - [`recording`] is MCAP: the sans-IO codec of topics and schemas, the `Recorder` (chunks,
//!   flush, rotation) and the file-order `Reader`, and `recover`.
//! - [`sinks`] write results: JSON Lines, console lines and summaries, the MCAP logger
//!   thread behind its bounded queue, and the `RESULTS_*` CAN frames for the test-bed
//!   automation ([`sinks::can_results`]); CSV and Parquet tables ([`sinks::table`]).
//! - [`daemon`] is the live daemon (`frictiond run`): the iceoryx2 thread and the CAN tasks
//!   (tokio) feed one bounded queue; the core thread sequences, logs and processes; the
//!   [`shutdown::Shutdown`] signal is a parameter. [`daemon::emit`] puts records back onto the
//!   transports at their pacing (`frictiond sim` in [`daemon::rig`], `replay --to-can`).
//! - [`live`] drives the simulated rig straight into the core (`demo --fast`, the determinism
//!   test); [`replay`] drives recordings through the same core.
//! - [`campaign`] turns recordings into friction campaigns: operating points, the friction
//!   map over speed x load x temperature, the strip-down breakdown, pictures (SVG, PNG) and
//!   the self-contained HTML report.
//! - [`config`] turns a TOML file and `--set` overrides into a validated [`config::Config`],
//!   reporting every problem with its key path.
//! - [`systemd`] is the daemon's systemd integration: readiness, status and watchdog
//!   notifications, and the real-time scheduling and memory-locking helpers.
//!
//! The binary (`src/bin/frictiond/`) parses the command line and drives a source through a
//! [`core::Core`] into sinks; pacing and signals live there, never in the core.

pub mod campaign;
pub mod can_codec;
pub mod config;
pub mod control;
pub mod core;
pub mod daemon;
pub mod pipeline;
pub mod record;
pub mod recording;
pub mod replay;
pub mod result;
pub mod sequencer;
pub mod shutdown;
pub mod sim;
pub mod simulated;
pub mod sinks;
pub mod sources;
pub mod status;
pub mod systemd;
