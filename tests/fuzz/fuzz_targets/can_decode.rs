//! The `can_decode` fuzz target; its body is `targets::can_decode`.
#![no_main]

#[path = "targets.rs"]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::can_decode(data));
