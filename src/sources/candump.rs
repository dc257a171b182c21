//! `candump -l` log files as raw CAN frame records.
//!
//! A line reads `(1436509052.249713) can0 123#DEADBEEF`: the kernel timestamp in seconds, the
//! interface and the frame in `cansend` notation — three hex digits for a standard id, eight for
//! an extended one (an id with bit 29 set is an error frame), `#R` for a remote frame, `##F` for
//! a CAN FD frame whose flags nibble `F` carries BRS (1) and ESI (2). Newer can-utils append a
//! direction (` R` or ` T`), which is accepted and ignored.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::record::{can_flag, CanFrame};

/// Why a candump line cannot be read. Every variant names the file and the 1-based line.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum CandumpError {
    #[error("{path}: cannot read: {message}")]
    Io { path: PathBuf, message: String },
    #[error("{path}:{line}: expected `(seconds.fraction) interface id#data`, found {found:?}")]
    Shape {
        path: PathBuf,
        line: usize,
        found: String,
    },
    #[error("{path}:{line}: timestamp {found:?} is not seconds.fraction")]
    Timestamp {
        path: PathBuf,
        line: usize,
        found: String,
    },
    #[error("{path}:{line}: CAN id {found:?} must be 3 (standard) or 8 (extended) hex digits")]
    Id {
        path: PathBuf,
        line: usize,
        found: String,
    },
    #[error(
        "{path}:{line}: data {found:?} is not an even number of hex digits of at most {max} bytes"
    )]
    Data {
        path: PathBuf,
        line: usize,
        found: String,
        max: usize,
    },
}

/// Bit 29 of a candump id marks an error frame (Linux `CAN_ERR_FLAG`).
const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// Parses a whole candump log; blank lines and lines starting with `#` are skipped.
pub fn parse(text: &str, path: &Path) -> Result<Vec<CanFrame>, CandumpError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        out.push(parse_line(line, path, line_no)?);
    }
    Ok(out)
}

/// Reads and parses a candump log file.
pub fn read_file(path: &Path) -> Result<Vec<CanFrame>, CandumpError> {
    let text = std::fs::read_to_string(path).map_err(|e| CandumpError::Io {
        path: path.to_owned(),
        message: e.to_string(),
    })?;
    parse(&text, path)
}

fn parse_line(line: &str, path: &Path, line_no: usize) -> Result<CanFrame, CandumpError> {
    let shape = || CandumpError::Shape {
        path: path.to_owned(),
        line: line_no,
        found: line.chars().take(80).collect(),
    };
    let mut parts = line.split_whitespace();
    let (Some(ts), Some(iface), Some(frame)) = (parts.next(), parts.next(), parts.next()) else {
        return Err(shape());
    };
    match parts.next() {
        None | Some("R") | Some("T") => {}
        Some(_) => return Err(shape()),
    }
    if parts.next().is_some() {
        return Err(shape());
    }
    let t_ns = parse_timestamp(ts).ok_or_else(|| CandumpError::Timestamp {
        path: path.to_owned(),
        line: line_no,
        found: ts.to_owned(),
    })?;
    let (id_text, rest) = frame.split_once('#').ok_or_else(shape)?;
    let id_err = || CandumpError::Id {
        path: path.to_owned(),
        line: line_no,
        found: id_text.to_owned(),
    };
    if !(id_text.len() == 3 || id_text.len() == 8) {
        return Err(id_err());
    }
    let raw_id = u32::from_str_radix(id_text, 16).map_err(|_| id_err())?;
    let mut flags = 0u8;
    let mut id = raw_id;
    if id_text.len() == 8 {
        if raw_id & CAN_ERR_FLAG != 0 {
            flags |= can_flag::ERROR;
            id &= !CAN_ERR_FLAG;
        } else {
            flags |= can_flag::EXTENDED;
        }
        if id > 0x1FFF_FFFF {
            return Err(id_err());
        }
    } else if raw_id > 0x7FF {
        return Err(id_err());
    }
    let (payload, max) = if let Some(fd) = rest.strip_prefix('#') {
        flags |= can_flag::FD;
        let mut chars = fd.chars();
        let nibble = chars
            .next()
            .and_then(|c| c.to_digit(16))
            .ok_or_else(shape)?;
        if nibble & 1 != 0 {
            flags |= can_flag::BRS;
        }
        if nibble & 2 != 0 {
            flags |= can_flag::ESI;
        }
        (&fd[1..], 64)
    } else if let Some(rtr) = rest.strip_prefix('R') {
        flags |= can_flag::RTR;
        // `#R` may carry a length digit, the frame has no data.
        if !(rtr.is_empty() || (rtr.len() == 1 && rtr.as_bytes()[0].is_ascii_digit())) {
            return Err(shape());
        }
        ("", 8)
    } else {
        (rest, 8)
    };
    let data_err = || CandumpError::Data {
        path: path.to_owned(),
        line: line_no,
        found: payload.to_owned(),
        max,
    };
    // cansend allows dots between bytes.
    let hex: String = payload.chars().filter(|&c| c != '.').collect();
    if hex.len() % 2 != 0 || hex.len() / 2 > max {
        return Err(data_err());
    }
    let data = (0..hex.len() / 2)
        .map(|k| u8::from_str_radix(&hex[2 * k..2 * k + 2], 16))
        .collect::<Result<Vec<u8>, _>>()
        .map_err(|_| data_err())?;
    Ok(CanFrame {
        interface: iface.to_owned(),
        id,
        flags,
        data,
        t_ns,
        hw_t_ns: None,
    })
}

/// `(1436509052.249713)` to nanoseconds.
fn parse_timestamp(ts: &str) -> Option<i64> {
    let inner = ts.strip_prefix('(')?.strip_suffix(')')?;
    let (s, frac) = inner.split_once('.')?;
    if s.is_empty() || frac.is_empty() || frac.len() > 9 {
        return None;
    }
    if !s.bytes().all(|b| b.is_ascii_digit()) || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let secs: i64 = s.parse().ok()?;
    let mut frac_ns: i64 = frac.parse().ok()?;
    for _ in frac.len()..9 {
        frac_ns *= 10;
    }
    secs.checked_mul(1_000_000_000)?.checked_add(frac_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(line: &str) -> Result<CanFrame, CandumpError> {
        parse(line, Path::new("log.txt")).map(|mut v| v.remove(0))
    }

    #[test]
    fn classic_extended_rtr_fd_and_error_frames() {
        let f = one("(1436509052.249713) vcan0 123#DEADBEEF").unwrap();
        assert_eq!(f.t_ns, 1_436_509_052_249_713_000);
        assert_eq!((f.interface.as_str(), f.id, f.flags), ("vcan0", 0x123, 0));
        assert_eq!(f.data, vec![0xDE, 0xAD, 0xBE, 0xEF]);
        let f = one("(1.5) can0 1F334455#1122334455667788").unwrap();
        assert_eq!(
            (f.id, f.flags, f.data.len()),
            (0x1F33_4455, can_flag::EXTENDED, 8)
        );
        let f = one("(2.000001) can0 7FF#R").unwrap();
        assert_eq!((f.id, f.flags, f.data.len()), (0x7FF, can_flag::RTR, 0));
        let f = one("(3.0) can1 123##1").unwrap();
        assert_eq!(f.flags, can_flag::FD | can_flag::BRS);
        let f = one(&format!("(3.0) can1 00000123##3{}", "ab".repeat(64))).unwrap();
        assert_eq!(
            f.flags,
            can_flag::EXTENDED | can_flag::FD | can_flag::BRS | can_flag::ESI
        );
        assert_eq!(f.data.len(), 64);
        let f = one("(4.0) can0 20000004#0004000000000000").unwrap();
        assert_eq!((f.id, f.flags), (4, can_flag::ERROR));
        let f = one("(5.0) can0 123#11.22.33 R").unwrap();
        assert_eq!(f.data, vec![0x11, 0x22, 0x33]);
        let f = one("(5.0) can0 123#").unwrap();
        assert!(f.data.is_empty());
    }

    #[test]
    fn bad_lines_name_file_line_and_what() {
        let text = "(1.0) can0 123#00\n\n(2.0) can0 12#00\n";
        let e = parse(text, Path::new("log.txt")).unwrap_err().to_string();
        assert!(e.starts_with("log.txt:3: CAN id \"12\""), "{e}");
        for (line, want) in [
            ("1.0 can0 123#00", "timestamp"),
            ("(1.x) can0 123#00", "timestamp"),
            ("(1.0) can0", "expected"),
            ("(1.0) can0 123-00", "expected"),
            ("(1.0) can0 800#00", "CAN id"),
            ("(1.0) can0 123#0", "data"),
            ("(1.0) can0 123#001122334455667788", "at most 8 bytes"),
            ("(1.0) can0 123#GG", "data"),
            ("(1.0) can0 123#00 X", "expected"),
            ("(1.0) can0 123##", "expected"),
        ] {
            let e = one(line).unwrap_err().to_string();
            assert!(e.contains("log.txt:1:"), "{line}: {e}");
            assert!(e.contains(want), "{line}: {e}");
        }
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_text_never_panics(s in "\\PC{0,80}") {
            let _ = parse(&s, Path::new("x"));
        }

        #[test]
        fn candump_like_text_never_panics(s in "\\([0-9.]{0,12}\\) [a-z0-9]{0,5} [0-9A-Fa-f#R.]{0,40}( [RTX])?") {
            let _ = parse(&s, Path::new("x"));
        }
    }
}
