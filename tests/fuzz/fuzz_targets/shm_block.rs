//! The `shm_block` fuzz target; its body is `targets::shm_block`.
#![no_main]

#[path = "targets.rs"]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::shm_block(data));
