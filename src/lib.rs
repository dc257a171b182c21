//! frictiond: online friction (FMEP) analysis for motored engine test rigs.

pub mod config;
pub mod core;
pub mod record;
pub mod result;
pub mod sim;
pub mod sinks;
pub mod sources;
