//! The bodies of the fuzz targets, one function per target: libFuzzer calls them from the
//! targets beside this file, and `tests/suite/fuzz_inputs.rs` runs the seed inputs, the kept
//! regressions and their mutations through the same functions in the ordinary test suite.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use frictiond::config::overrides::parse_with_overrides;
use frictiond::config::Config;
use frictiond::record::{CanFrame, Record};
use frictiond::recording::reader::Reader;
use frictiond::sources::csv::{parse_bytes, Layout};
use frictiond::sources::shm::decode_with_header;

#[path = "demo_core.rs"]
mod demo_core;

/// Arbitrary CAN frames (ids, flags, payloads, times) through the core's DBC decode stage and
/// the rest of the core, on the demo config with its DBC.
pub fn can_decode(data: &[u8]) {
    let mut core = demo_core::core();
    let mut out = Vec::new();
    // Each frame: 4 bytes id, 1 flags, 1 length, 8 bytes time, then the payload.
    let mut rest = data;
    while rest.len() >= 14 {
        let id = u32::from_le_bytes(rest[0..4].try_into().unwrap());
        let flags = rest[4];
        let len = (rest[5] as usize).min(64).min(rest.len() - 14);
        let t_ns = i64::from_le_bytes(rest[6..14].try_into().unwrap());
        let frame = CanFrame {
            interface: "fuzz0".into(),
            id,
            flags,
            data: rest[14..14 + len].to_vec(),
            t_ns,
            hw_t_ns: None,
        };
        core.push(&Record::Can(frame), &mut out);
        out.clear();
        rest = &rest[14 + len..];
    }
}

/// Arbitrary text as a config file: TOML parsing, `--set` overrides and every check.
pub fn config_load(data: &[u8]) {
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
}

/// Arbitrary bytes as a CSV trace file, wide and long.
pub fn csv_import(data: &[u8]) {
    let path = Path::new("fuzz.csv");
    let _ = parse_bytes(data, path, Layout::Wide);
    let _ = parse_bytes(data, path, Layout::Long);
}

/// One file per process, rewritten for every input (on tmpfs where there is one).
fn mcap_path() -> &'static PathBuf {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let dir = if Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        dir.join(format!("frictiond-fuzz-{}.mcap", std::process::id()))
    })
}

/// Arbitrary bytes as a recording: the MCAP reader (which must survive truncation and corrupt
/// chunks) and every message it yields decoded.
pub fn mcap_replay(data: &[u8]) {
    let p = mcap_path();
    std::fs::write(p, data).expect("write the input");
    for item in Reader::open(p).take(100_000) {
        let _ = item;
    }
}

/// Arbitrary bytes as an iceoryx2 sample or encoder block: the header and body checks, and a
/// block that passes them through the core.
pub fn shm_block(data: &[u8]) {
    if let Ok((_, record)) = decode_with_header(data) {
        let mut core = demo_core::core();
        let mut out = Vec::new();
        core.push(&record, &mut out);
    }
}
