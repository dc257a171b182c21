//! The core of the demo config (with its DBC), built once per fuzzing process and shared by
//! the targets that push records through it.

use std::sync::{Mutex, MutexGuard, OnceLock};

use frictiond::config::Config;
use frictiond::core::Core;

/// The shared core, locked (a panic in an earlier input does not poison it for the next).
pub fn core() -> MutexGuard<'static, Core> {
    static CORE: OnceLock<Mutex<Core>> = OnceLock::new();
    CORE.get_or_init(|| {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/demo.toml");
        let config = Config::load(std::path::Path::new(path), &[]).expect("demo config");
        Mutex::new(Core::new(&config).expect("core"))
    })
    .lock()
    .unwrap_or_else(|e| e.into_inner())
}
