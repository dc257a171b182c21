//! Arbitrary bytes as a recording: the MCAP reader (which must survive truncation and corrupt
//! chunks) and every message it yields decoded.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use frictiond::recording::reader::Reader;
use libfuzzer_sys::fuzz_target;

/// One file per fuzzing process, rewritten for every input (on tmpfs where there is one).
fn path() -> &'static PathBuf {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let dir = if std::path::Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        dir.join(format!("frictiond-fuzz-{}.mcap", std::process::id()))
    })
}

fuzz_target!(|data: &[u8]| {
    let p = path();
    std::fs::write(p, data).expect("write the input");
    for item in Reader::open(p).take(100_000) {
        let _ = item;
    }
});
