//! Most integration tests, as modules of one test binary: one build and one link of the
//! library instead of one per file. The tests that measure time or load the machine (the
//! browser's CPU, valid cycles under load, the live daemon and fault runs, the campaign
//! reports) and the qemu SocketCAN guests keep binaries of their own, so that nothing else
//! runs beside them. Run one module with `cargo test --release --test suite MODULE::`.

#[path = "../common/mod.rs"]
mod common;
#[path = "../reference/mod.rs"]
mod reference;

mod accuracy;
mod butterworth_scipy;
mod calibrate_tdc;
mod campaign;
mod can_decode;
mod can_results;
mod cli;
mod combustion_reference;
mod config;
mod core_records;
mod core_slow;
mod csv_reader;
mod daq_frontend;
mod dataset;
mod dbc;
mod determinism;
mod export;
mod fired_sim;
mod foxglove;
mod fuzz_inputs;
mod golden;
mod http;
mod http_control;
mod kinematics_reference;
mod layers;
mod mdf4_reader;
mod pegging_reference;
mod raw_format;
mod raw_inputs;
mod real_measurement;
mod recording;
mod security;
mod shm;
mod sim_rig;
mod slow_coverage;
mod systemd;
mod tdc_holdout;
mod tdc_probe;
mod tdc_reference;
mod tidy;
