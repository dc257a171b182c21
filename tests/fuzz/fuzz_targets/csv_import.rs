//! The `csv_import` fuzz target; its body is `targets::csv_import`.
#![no_main]

#[path = "targets.rs"]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::csv_import(data));
