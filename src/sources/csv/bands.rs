//! The wide layout read in bands of cycle columns, so that the core evaluates the first cycles
//! while a thread of their own parses the rest.
//!
//! A wide file holds one cycle per column, so a cycle is complete only when every row has been
//! read. The rows' starts are found first (a vector search for the line ends); then every row
//! is read a few cells further for each band, from where the previous band stopped. The angles
//! are read before [`TraceStream::open`] returns, since the encoder the config needs comes from
//! them; the bands of cycles follow from a thread.
//!
//! The band reader is a strict fast path: it takes a row only as numbers separated by the
//! separator, ended by the line end (after trailing separators, if any). Anything else (blank
//! lines, damaged or empty cells, rows of another length, a grid the angles do not make) hands
//! the whole file to the row reader of [`super::parse_bytes`], so the values, the cycles and
//! the first error in file order are always those of one pass from the top.

use std::path::Path;
use std::sync::mpsc;

use super::cells::fast_decimal;
use super::{load, parse_bytes, scan_cell, Bytes, Cell, CsvError, Layout, Parser, TraceCycle};
use super::{Traces, BOM};

/// Cycle columns per band: the first cycles reach the core after 1/60 of a 1000-cycle file,
/// and each row is entered about 60 times.
const BAND_COLUMNS: usize = 16;

/// Rows read side by side.
const ROWS_AT_ONCE: usize = 4;

/// Groups of rows ahead whose next cells are asked of the memory while a group is read: a
/// band enters a new row every few cells, and the line a row goes on in is rarely cached.
const PREFETCH_GROUPS: usize = 2;

/// Asks for the cache lines of `len` bytes from `at` (clamped to the bytes), without waiting.
fn prefetch(bytes: &[u8], at: usize, len: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        let end = (at + len).min(bytes.len());
        let mut line = at;
        while line < end {
            // SAFETY: the address lies inside `bytes`; a prefetch never faults or writes.
            unsafe {
                std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                    bytes.as_ptr().add(line).cast(),
                )
            };
            line += 64;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (bytes, at, len);
}

/// The traces of a file, complete or still arriving from the reading thread.
pub struct TraceStream {
    /// The file's angles, step and columns; [`Traces::cycles`] holds the cycles read so far.
    pub traces: Traces,
    more: Option<mpsc::Receiver<Result<Vec<TraceCycle>, CsvError>>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl TraceStream {
    /// Traces read whole.
    pub fn whole(traces: Traces) -> TraceStream {
        TraceStream {
            traces,
            more: None,
            reader: None,
        }
    }

    /// Opens a wide file: reads its angles and starts a thread on the bands of cycles.
    pub fn open(path: &Path) -> Result<TraceStream, CsvError> {
        TraceStream::open_bytes(load(path)?, path, BAND_COLUMNS)
    }

    /// [`TraceStream::open`] of a file's bytes, in bands of `band_columns` cycles.
    fn open_bytes(bytes: Bytes, path: &Path, band_columns: usize) -> Result<TraceStream, CsvError> {
        let Some(mut reader) = BandReader::start(&bytes, path, band_columns) else {
            return parse_bytes(&bytes, path, Layout::Wide).map(TraceStream::whole);
        };
        let Some(traces) = reader.angles(&bytes, path) else {
            return parse_bytes(&bytes, path, Layout::Wide).map(TraceStream::whole);
        };
        let (tx, rx) = mpsc::sync_channel(4);
        let path = path.to_path_buf();
        let reader = std::thread::spawn(move || reader.rest(&bytes, &path, &tx));
        Ok(TraceStream {
            traces,
            more: Some(rx),
            reader: Some(reader),
        })
    }

    /// Waits for the next band of cycles; false when every cycle has arrived. A problem of the
    /// file found while the bands are read is an error here, as it would have been at the start.
    pub fn more(&mut self) -> Result<bool, CsvError> {
        let Some(rx) = &self.more else {
            return Ok(false);
        };
        match rx.recv() {
            Ok(Ok(cycles)) => {
                self.traces.cycles.extend(cycles);
                Ok(true)
            }
            Ok(Err(e)) => {
                self.more = None;
                Err(e)
            }
            Err(mpsc::RecvError) => {
                self.more = None;
                // The thread has ended: done, or its panic goes on here rather than the cycles
                // it did not send being lost without a word.
                if let Some(Err(panic)) = self.reader.take().map(|r| r.join()) {
                    std::panic::resume_unwind(panic);
                }
                Ok(false)
            }
        }
    }

    /// Waits for every cycle.
    pub fn read_all(&mut self) -> Result<(), CsvError> {
        while self.more()? {}
        Ok(())
    }
}

/// Where each row's reading stands.
struct BandReader {
    sep: u8,
    comma_decimal: bool,
    /// Cells per row: the angle and one per cycle.
    cells: usize,
    /// The first row's values, read by the row reader.
    first_row: Vec<f64>,
    first_line: usize,
    /// The next cell's offset in each row after the first.
    cursors: Vec<usize>,
    /// The first cycle column (1-based) of the next band.
    next_column: usize,
    band_columns: usize,
}

impl BandReader {
    /// Reads the header and the first row as the row reader does and finds the other rows;
    /// None where the file is not for the band reader.
    fn start(bytes: &Bytes, path: &Path, band_columns: usize) -> Option<BandReader> {
        let bytes = bytes.strip_prefix(BOM).unwrap_or(bytes);
        let mut parser = Parser::new(bytes, path, Layout::Wide).ok()?;
        let expected = parser.header.as_ref().map(Vec::len);
        if expected.is_some_and(|n| n < 2) {
            return None;
        }
        let mut first_row = Vec::new();
        let first_line = parser.first_data_row(&mut first_row, expected, 2).ok()??;
        // The rows are checked cell by cell below (digits, signs, separators and cells that
        // `str` parsed); what comes before them is checked here.
        std::str::from_utf8(&bytes[..parser.pos.min(bytes.len())]).ok()?;
        let body = parser.pos.min(bytes.len());
        let mut cursors = vec![body];
        // The line ends in two halves side by side (the scan also maps the file's pages).
        let mid = body + (bytes.len() - body) / 2;
        let starts = |from: usize, to: usize| -> Vec<usize> {
            memchr::memchr_iter(b'\n', &bytes[from..to])
                .map(|i| from + i + 1)
                .collect()
        };
        let (first, second) = std::thread::scope(|scope| {
            let second = scope.spawn(|| starts(mid, bytes.len()));
            (
                starts(body, mid),
                second.join().expect("a line scan does not panic"),
            )
        });
        cursors.extend(first);
        cursors.extend(second);
        if cursors.last() == Some(&bytes.len()) {
            cursors.pop();
        }
        Some(BandReader {
            sep: parser.sep,
            comma_decimal: parser.comma_decimal,
            cells: first_row.len(),
            first_row,
            first_line,
            cursors,
            next_column: 1,
            band_columns: band_columns.max(1),
        })
    }

    /// The file's traces without their cycles: the angles, checked as a grid.
    fn angles(&mut self, bytes: &Bytes, path: &Path) -> Option<Traces> {
        let bytes = bytes.strip_prefix(BOM).unwrap_or(bytes);
        let rows = 1 + self.cursors.len();
        let mut angles = Vec::with_capacity(rows);
        angles.push(self.first_row[0]);
        for r in 0..self.cursors.len() {
            let (cell, end) = scan_cell(bytes, self.cursors[r], self.sep, self.comma_decimal);
            let Cell::Number(angle) = cell else {
                return None;
            };
            self.cursors[r] = after(bytes, end, 0, self.cells, self.sep)?;
            angles.push(angle);
        }
        let parser = Parser::new(bytes, path, Layout::Wide).ok()?;
        let step_deg = parser.check_grid(&angles, self.first_line, 0).ok()?;
        Some(Traces {
            path: path.to_path_buf(),
            angles_deg: angles,
            step_deg,
            columns: vec!["pressure".to_string()],
            cycles: Vec::new(),
        })
    }

    /// The next band's cycles, or None where a row is not for the band reader.
    fn band(&mut self, bytes: &[u8]) -> Option<Vec<TraceCycle>> {
        let lo = self.next_column;
        let hi = (lo + self.band_columns).min(self.cells);
        let rows = 1 + self.cursors.len();
        let mut columns: Vec<Vec<f64>> = (lo..hi)
            .map(|c| {
                let mut column = vec![0.0; rows];
                column[0] = self.first_row[c];
                column
            })
            .collect();
        let span = self.cursors.first().map_or(0, |&c| {
            let cell = bytes[c..].iter().take(64).position(|&b| b == self.sep);
            (hi - lo) * cell.map_or(16, |n| n + 1)
        });
        // Rows in groups: a cell's end is known only once it is read, so the cells of one row
        // form a chain, and four rows read side by side keep four chains in flight.
        let ahead = ROWS_AT_ONCE * PREFETCH_GROUPS;
        for first in (0..self.cursors.len()).step_by(ROWS_AT_ONCE) {
            for &at in self.cursors.iter().skip(first + ahead).take(ROWS_AT_ONCE) {
                prefetch(bytes, at, span);
            }
            let end = (first + ROWS_AT_ONCE).min(self.cursors.len());
            let group = &mut self.cursors[first..end];
            for (k, column) in columns.iter_mut().enumerate() {
                for (j, at) in group.iter_mut().enumerate() {
                    let (value, next) =
                        cell(bytes, *at, lo + k, self.cells, self.sep, self.comma_decimal)?;
                    column[1 + first + j] = value;
                    *at = next;
                }
            }
        }
        self.next_column = hi;
        Some(
            columns
                .into_iter()
                .zip(lo as u64..)
                .map(|(column, number)| TraceCycle {
                    number,
                    data: vec![column],
                    line: self.first_line,
                })
                .collect(),
        )
    }

    /// The bands, sent as they are read; where a row is not for the band reader, the row
    /// reader's cycles after those sent (or its error).
    fn rest(
        mut self,
        bytes: &Bytes,
        path: &Path,
        tx: &mpsc::SyncSender<Result<Vec<TraceCycle>, CsvError>>,
    ) {
        let mut sent = 0;
        let body = bytes.strip_prefix(BOM).unwrap_or(bytes);
        while self.next_column < self.cells {
            match self.band(body) {
                Some(cycles) => {
                    sent += cycles.len();
                    if tx.send(Ok(cycles)).is_err() {
                        return;
                    }
                }
                None => {
                    let whole = parse_bytes(bytes, path, Layout::Wide)
                        .map(|t| t.cycles.into_iter().skip(sent).collect());
                    let _ = tx.send(whole);
                    return;
                }
            }
        }
    }
}

/// The number in the cell of `column` at `at` and the start of the next cell; None where the
/// row reader would read it otherwise.
#[inline(always)]
fn cell(
    bytes: &[u8],
    at: usize,
    column: usize,
    cells: usize,
    sep: u8,
    comma_decimal: bool,
) -> Option<(f64, usize)> {
    let (value, end) = match fast_decimal(bytes, at, sep, comma_decimal) {
        Some(parsed) => parsed,
        None => match scan_cell(bytes, at, sep, comma_decimal) {
            (Cell::Number(value), end) => (value, end),
            _ => return None,
        },
    };
    Some((value, after(bytes, end, column, cells, sep)?))
}

/// The start of the cell after the one of `column` that ended at `end`: past a separator
/// inside the row; past the line end after its last cell, and past the empty cells of
/// trailing separators before it; None where the row ends otherwise.
fn after(bytes: &[u8], end: usize, column: usize, cells: usize, sep: u8) -> Option<usize> {
    let last = column + 1 == cells;
    match bytes.get(end) {
        Some(&b) if b == sep && !last => Some(end + 1),
        Some(b'\n') if last => Some(end + 1),
        None if last => Some(end),
        Some(&b) if b == sep => {
            let mut at = end + 1;
            loop {
                // Whether a cell is empty does not depend on its decimal mark.
                let (Cell::Empty, end) = scan_cell(bytes, at, sep, false) else {
                    return None;
                };
                match bytes.get(end) {
                    Some(&b) if b == sep => at = end + 1,
                    Some(_) => return Some(end + 1),
                    None => return Some(end),
                }
            }
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use proptest::prelude::*;

    use super::{Bytes, TraceStream};
    use crate::sources::csv::{parse_bytes, Layout};

    /// The band reader's traces (or error) of `text` in bands of `columns` cycles.
    fn in_bands(text: &str, columns: usize) -> Result<super::Traces, String> {
        let bytes = Bytes::Read(text.as_bytes().to_vec());
        let mut stream = TraceStream::open_bytes(bytes, Path::new("w.csv"), columns)
            .map_err(|e| e.to_string())?;
        stream.read_all().map_err(|e| e.to_string())?;
        Ok(stream.traces)
    }

    /// The band reader gives what the row reader gives, in bands of one, two and many cycles.
    fn agrees(text: &str) {
        let rows = parse_bytes(text.as_bytes(), Path::new("w.csv"), Layout::Wide)
            .map_err(|e| e.to_string());
        for columns in [1, 2, 16] {
            assert_eq!(
                in_bands(text, columns),
                rows,
                "bands of {columns} in {text:?}"
            );
        }
    }

    /// A wide file of `cycles` columns and `rows` rows; the cycle numbers make each cell distinct.
    fn wide(rows: usize, cycles: usize, sep: &str, end: &str) -> String {
        (0..rows)
            .map(|r| {
                let cells: Vec<String> = std::iter::once(format!("{:.1}", -180.0 + r as f64 * 0.5))
                    .chain((0..cycles).map(|c| format!("{:.6}", (r * 7 + c) as f64 * 0.013 - 1.0)))
                    .collect();
                cells.join(sep) + end
            })
            .collect()
    }

    #[test]
    fn bands_read_what_the_row_reader_reads() {
        agrees(&wide(40, 5, "\t", "\n"));
        agrees(&wide(40, 33, ";", "\r\n"));
        agrees(&("angle\t1\t2\t3\n".to_string() + &wide(12, 3, "\t", "\n")));
        agrees(&("\u{feff}".to_string() + &wide(12, 3, "\t", "\t\t\n")));
        agrees(&wide(12, 3, "\t", "\n").replace('.', ","));
        agrees(wide(12, 3, "\t", "\n").trim_end());
        agrees(&(wide(12, 3, "\t", "\n") + "\n\n"));
        agrees(&wide(12, 3, " \t ", " \n"));
        agrees(&wide(12, 3, "\t", "\n").replace("0.012000", "nan"));
    }

    #[test]
    fn a_damaged_cell_after_the_first_band_is_the_row_readers_error() {
        let good = wide(30, 9, "\t", "\n");
        let lines: Vec<&str> = good.lines().collect();
        let mut damaged = lines.clone();
        let mut cells: Vec<String> = lines[20].split('\t').map(String::from).collect();
        cells[8].insert(0, 'x');
        let bad = cells.join("\t");
        damaged[20] = &bad;
        let text = damaged.join("\n") + "\n";
        let error = in_bands(&text, 2).unwrap_err();
        assert!(error.starts_with("w.csv:21: column 9: \"x"), "{error}");
        agrees(&text);
        // A row one cell short, and one cell long, in the last band.
        for edit in [
            lines[25].rsplit_once('\t').unwrap().0.to_string(),
            lines[25].to_string() + "\t1.0",
        ] {
            let mut damaged = lines.clone();
            damaged[25] = &edit;
            agrees(&(damaged.join("\n") + "\n"));
        }
    }

    proptest! {
        #[test]
        fn arbitrary_text_in_bands_reads_as_by_rows(text in "[0-9.;\t\n -x]{0,160}") {
            agrees(&text);
        }
    }
}
