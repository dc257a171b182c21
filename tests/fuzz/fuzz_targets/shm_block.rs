//! Arbitrary bytes as an iceoryx2 sample or encoder block: the header and body checks, and a
//! block that passes them through the core.
#![no_main]

use frictiond::sources::shm::decode_with_header;
use libfuzzer_sys::fuzz_target;

#[path = "demo_core.rs"]
mod demo_core;

fuzz_target!(|data: &[u8]| {
    if let Ok((_, record)) = decode_with_header(data) {
        let mut core = demo_core::core();
        let mut out = Vec::new();
        core.push(&record, &mut out);
    }
});
