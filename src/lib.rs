//! frictiond: online friction (FMEP) analysis for motored engine test rigs.
//!
//! The crate is laid out as the pipeline it implements, in layers that import only downward
//! (README "Architecture"; `tests/suite/layers.rs` keeps them so):
//!
//! ```text
//! sources ──► pipeline step: sequencer → log → core (pure, deterministic) ──► sinks
//! ```
//!
//! Bottom to top:
//!
//! - [`record`] is the raw record model (encoder edge blocks, angle- or time-clocked sample
//!   blocks, slow scalar samples, CAN frames); [`result`] the per-cycle result, the JSON Lines
//!   contract, and the operating point; [`sequencer`] gives every record of a run its place;
//!   [`shutdown`] is the signal passed into every live loop and [`control`] the operator
//!   commands to a running core.
//! - [`can_codec`] is the pure CAN codec: DBC decode and encode, error classes, the results'
//!   frames.
//! - [`core`] is the pipeline core, a pure state machine from records to per-cycle results
//!   (CAN decode, angle domain, cycle assembly, Butterworth filter, TDC, pegging,
//!   thermodynamics, friction, rolling statistics), built from its own [`core::spec::CoreSpec`].
//!   It does no I/O and reads no clock.
//! - The components own their specs: [`pipeline`] is the one step every driver runs ("raw
//!   first" holds there); [`sources`] turn inputs into records (iceoryx2, SocketCAN, CSV traces,
//!   candump logs); [`sim`] is the simulated rig with its ground truth; [`recording`] is MCAP
//!   (the sans-IO codec, the `Recorder`, the file-order `Reader`, `recover`); [`sinks`] write
//!   results (JSON Lines, console, the MCAP logger thread, HTTP, Foxglove, CAN, tables);
//!   [`systemd`] is the daemon's systemd integration; [`status`] a live run's counters as the
//!   viewers read them.
//! - [`config`] is the assembly layer: it turns a TOML file and `--set` overrides into a
//!   validated [`config::Config`], reporting every problem with its key path, and builds the
//!   components' specs.
//! - The drivers: [`daemon`] is the live daemon (`frictiond run`: the iceoryx2 thread and the
//!   CAN tasks feed one bounded queue, the core thread runs the step; [`daemon::emit`] puts
//!   records back onto the transports for `frictiond sim` and `replay --to-can`);
//!   [`simulated`] runs the simulated rig in process (`demo --fast`, the determinism test);
//!   [`replay`] drives recordings through the same step; [`analyze`] drives trace files
//!   (CSV, MDF4) through a core, for `analyze`, `import`, `calibrate-tdc` and the Python
//!   bindings (`bindings/`).
//! - [`campaign`] turns recordings into friction campaigns: operating points, the friction map
//!   over speed x load x temperature, the strip-down breakdown, pictures and the HTML report.
//!
//! The binary (`src/bin/frictiond/`) parses the command line and drives a source through a
//! [`core::Core`] into sinks; pacing and signals live there, never in the core.

pub mod analyze;
pub mod campaign;
pub mod can_codec;
pub mod config;
pub mod control;
pub mod core;
pub mod cpus;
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
