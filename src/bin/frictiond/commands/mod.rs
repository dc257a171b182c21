//! One module per command.

pub mod analyze;
pub mod bearing_inputs;
pub mod calibrate_tdc;
pub mod campaign;
pub mod demo;
pub mod export;
pub mod import;
pub mod replay;
pub mod run;
pub mod sim;
pub mod turbo;
pub mod validate;
