//! The `config_load` fuzz target; its body is `targets::config_load`.
#![no_main]

#[path = "targets.rs"]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::config_load(data));
