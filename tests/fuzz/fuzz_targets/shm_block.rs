//! Arbitrary bytes as an iceoryx2 sample or encoder block: the header and body checks, and a
//! block that passes them through the core.
#![no_main]

use std::sync::{Mutex, OnceLock};

use frictiond::config::Config;
use frictiond::core::Core;
use frictiond::sources::shm::decode_with_header;
use libfuzzer_sys::fuzz_target;

fn core() -> &'static Mutex<Core> {
    static CORE: OnceLock<Mutex<Core>> = OnceLock::new();
    CORE.get_or_init(|| {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/demo.toml");
        let config = Config::load(std::path::Path::new(path), &[]).expect("demo config");
        Mutex::new(Core::new(&config).expect("core"))
    })
}

fuzz_target!(|data: &[u8]| {
    if let Ok((_, record)) = decode_with_header(data) {
        let mut core = core().lock().unwrap_or_else(|e| e.into_inner());
        let mut out = Vec::new();
        core.push(&record, &mut out);
    }
});
