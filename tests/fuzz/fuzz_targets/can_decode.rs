//! Arbitrary CAN frames (ids, flags, payloads, times) through the core's DBC decode stage and
//! the rest of the core, on the demo config with its DBC.
#![no_main]

use frictiond::record::{CanFrame, Record};
use libfuzzer_sys::fuzz_target;

#[path = "demo_core.rs"]
mod demo_core;

fuzz_target!(|data: &[u8]| {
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
});
