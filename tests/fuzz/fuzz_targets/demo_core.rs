//! The core of the demo config (with its DBC), built once per fuzzing process and shared by
//! the targets that push records through it.

use std::sync::{Mutex, MutexGuard, OnceLock};

use frictiond::config::Config;
use frictiond::core::Core;

/// The shared core, locked (a panic in an earlier input does not poison it for the next).
pub fn core() -> MutexGuard<'static, Core> {
    static CORE: OnceLock<Mutex<Core>> = OnceLock::new();
    CORE.get_or_init(|| {
        // The fuzz crate lives two folders below the package; the package's own tests run
        // these targets too.
        let path = [
            concat!(env!("CARGO_MANIFEST_DIR"), "/config/demo.toml"),
            concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/demo.toml"),
        ]
        .into_iter()
        .map(std::path::Path::new)
        .find(|p| p.exists())
        .expect("the demo config");
        let config = Config::load(path, &[]).expect("demo config");
        Mutex::new(Core::new(&config.core).expect("core"))
    })
    .lock()
    .unwrap_or_else(|e| e.into_inner())
}
