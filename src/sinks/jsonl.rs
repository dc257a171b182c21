//! Per-cycle results as JSON Lines, one object per engine cycle.

use std::io::{self, Write};

use crate::result::CycleResult;

/// Writes results as JSON Lines to any writer.
pub struct JsonlSink<W: Write> {
    out: W,
    line: String,
}

impl<W: Write> JsonlSink<W> {
    pub fn new(out: W) -> Self {
        JsonlSink {
            out,
            line: String::with_capacity(2048),
        }
    }

    pub fn write(&mut self, result: &CycleResult) -> io::Result<()> {
        self.line.clear();
        // Serializing plain structs of numbers, strings and maps cannot fail.
        let json = serde_json::to_string(result).map_err(io::Error::other)?;
        self.line.push_str(&json);
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}
