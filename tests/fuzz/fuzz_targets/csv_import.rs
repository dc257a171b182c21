//! Arbitrary bytes as a CSV trace file, wide and long.
#![no_main]

use std::path::Path;

use frictiond::sources::csv::{parse_bytes, Layout};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.csv");
    let _ = parse_bytes(data, path, Layout::Wide);
    let _ = parse_bytes(data, path, Layout::Long);
});
