//! Arbitrary text as a config file: TOML parsing, `--set` overrides and every check.
#![no_main]

use std::path::Path;

use frictiond::config::overrides::parse_with_overrides;
use frictiond::config::Config;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    // The first line, if it looks like one, is a `--set` override.
    let (sets, body) = match text.split_once('\n') {
        Some((first, rest)) if first.contains('=') && !first.starts_with('[') => {
            (vec![first.to_string()], rest)
        }
        _ => (Vec::new(), text),
    };
    if let Ok(raw) = parse_with_overrides(body, Path::new("fuzz.toml"), &sets) {
        let _ = Config::compile(raw);
    }
});
