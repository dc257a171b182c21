//! The `mcap_replay` fuzz target; its body is `targets::mcap_replay`.
#![no_main]

#[path = "targets.rs"]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::mcap_replay(data));
