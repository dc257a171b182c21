//! CSV trace reader: pressure (and other) traces per engine cycle from delimited text files.
//!
//! Two layouts are read here (the third, time-sampled files, streams through
//! [`super::time_csv`]):
//!
//! - [`Layout::Wide`]: column 1 is the crank angle in degrees and every further column is one
//!   cycle of pressure. The first row is a header when its first cell is not a number and is
//!   either empty or contains a letter (so `angle;1;2;3` is a header, while a mistyped angle
//!   such as `1..0` is reported as an error instead of being skipped silently).
//! - [`Layout::Long`]: a header row is required. The columns `cycle` and `angle_deg` (matched
//!   case-insensitively, in any position) give the cycle number and the crank angle; every other
//!   column is a data channel named by its header. Rows are grouped by non-decreasing cycle
//!   number, and every cycle must have the same angle grid as the first.
//!
//! The field separator is a tab, a semicolon or a comma, detected from the first data line (in
//! that order of preference). With a tab or semicolon separator a comma inside a cell is read as
//! a decimal point, so European exports (`-180,0;0,97`) work. A UTF-8 byte order mark, CRLF line
//! ends, trailing separators, spaces around cells, and blank lines before the data and at the end
//! of the file are tolerated; a blank line between data rows is an error. Cells `nan`, `inf` and
//! `-inf` (any case) are read as those floating-point values; the pipeline flags such cycles.
//!
//! Parsing is a single pass over the bytes with no allocation per cell: plain decimals are
//! converted by an exact fast path (`csv/cells.rs`, eight bytes at a time) and anything
//! else falls back to `str::parse::<f64>` on the cell's slice. `analyze` reads a wide file in
//! bands of cycle columns on a thread of its own while the core evaluates the first cycles
//! ([`TraceStream`], in `csv/bands.rs`), with this reader as its reference.

use std::fmt;
use std::path::{Path, PathBuf};

use thiserror::Error;

mod bands;
mod cells;
pub use bands::TraceStream;
pub(super) use cells::{scan_cell, Cell};

/// The UTF-8 byte order mark that some exports put first.
const BOM: &[u8] = b"\xEF\xBB\xBF";

/// How the traces are laid out in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// Column 1 crank angle, one column of pressure per cycle.
    Wide,
    /// Header row; columns `cycle`, `angle_deg` and named data columns, one row per sample.
    Long,
}

/// Traces read from one file.
#[derive(Debug, Clone, PartialEq)]
pub struct Traces {
    pub path: PathBuf,
    /// Angle of each row within a cycle (deg), uniform step, strictly increasing. These are the
    /// values of the file (of the first cycle for long files), not a regenerated grid.
    pub angles_deg: Vec<f64>,
    /// Mean angle step (deg): the angle span divided by the number of steps.
    pub step_deg: f64,
    /// Column names: for wide files `["pressure"]`, for long files the header names other than
    /// `cycle` and `angle_deg`, in file order.
    pub columns: Vec<String>,
    pub cycles: Vec<TraceCycle>,
}

impl Traces {
    /// The index into [`TraceCycle::data`] of the column with this name, if there is one.
    pub fn column_index(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }
}

/// The samples of one engine cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceCycle {
    /// Cycle number: from the `cycle` column for long files, 1, 2, ... in column order for wide
    /// files.
    pub number: u64,
    /// `data[c][i]`: column `c` (as in [`Traces::columns`]), row `i` (as in
    /// [`Traces::angles_deg`]).
    pub data: Vec<Vec<f64>>,
    /// First line number of this cycle in the file (1-based).
    pub line: usize,
}

impl TraceCycle {
    /// The values of the cycle, every column.
    pub fn samples(&self) -> usize {
        self.data.iter().map(Vec::len).sum()
    }
}

/// A column of the file, named in error messages by its 1-based index and its header name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Column {
    /// 1-based column index.
    pub index: usize,
    /// The header name, when the file has a header and the name is not empty.
    pub name: Option<String>,
}

impl fmt::Display for Column {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.name {
            Some(name) => write!(f, "column {} ({name:?})", self.index),
            None => write!(f, "column {}", self.index),
        }
    }
}

/// A number in an error message, rounded to 9 significant digits so that differences of
/// parsed decimals (0.19999999999998863) read as what they are (0.2).
struct Num(f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let x = self.0;
        if !x.is_finite() {
            return write!(f, "{x}");
        }
        let rounded: f64 = format!("{x:.8e}").parse().unwrap_or(x);
        write!(f, "{rounded:?}")
    }
}

fn num(x: &f64) -> Num {
    Num(*x)
}

/// Why a trace file could not be read. Every variant names the file and, where there is one,
/// the 1-based line and column.
#[derive(Debug, Error)]
pub enum CsvError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: invalid UTF-8 at byte offset {offset}")]
    InvalidUtf8 {
        path: PathBuf,
        line: usize,
        offset: usize,
    },
    #[error("{path}: file is empty (no data rows)")]
    Empty { path: PathBuf },
    #[error("{path}:{line}: {column}: {value:?} is not a number")]
    NotANumber {
        path: PathBuf,
        line: usize,
        column: Column,
        value: String,
    },
    #[error("{path}:{line}: {column}: empty cell")]
    EmptyCell {
        path: PathBuf,
        line: usize,
        column: Column,
    },
    #[error("{path}:{line}: row has {actual} cells, expected {expected}")]
    CellCount {
        path: PathBuf,
        line: usize,
        expected: usize,
        actual: usize,
    },
    #[error(
        "{path}:{line}: row has {cells} cell(s); need an angle column and at least one data column"
    )]
    NoDataColumns {
        path: PathBuf,
        line: usize,
        cells: usize,
    },
    #[error("{path}:{line}: blank line between data rows")]
    BlankLine { path: PathBuf, line: usize },
    #[error("{path}:{line}: {column}: angle {} deg is not finite", num(.angle))]
    NonFiniteAngle {
        path: PathBuf,
        line: usize,
        column: Column,
        angle: f64,
    },
    #[error("{path}:{line}: angle {} deg does not increase (previous {})", num(.angle), num(.previous))]
    AngleNotIncreasing {
        path: PathBuf,
        line: usize,
        angle: f64,
        previous: f64,
    },
    #[error("{path}:{line}: angle step {} deg differs from the first step {} deg (non-uniform angle grid)", num(.step), num(.first_step))]
    NonUniformStep {
        path: PathBuf,
        line: usize,
        step: f64,
        first_step: f64,
    },
    #[error("{path}:{line}: only {rows} data row(s) per cycle, need at least 3")]
    TooFewRows {
        path: PathBuf,
        line: usize,
        rows: usize,
    },
    #[error("{path}:{line}: missing column {name:?}")]
    MissingColumn {
        path: PathBuf,
        line: usize,
        name: String,
    },
    #[error("{path}:{line}: column {index} has the same name {name:?} as column {first}")]
    DuplicateColumn {
        path: PathBuf,
        line: usize,
        name: String,
        index: usize,
        first: usize,
    },
    #[error("{path}:{line}: column {index} has an empty header name")]
    EmptyColumnName {
        path: PathBuf,
        line: usize,
        index: usize,
    },
    #[error(
        "{path}:{line}: no time column {name:?}: the columns are {columns} (set csv.time_column)"
    )]
    NoTimeColumn {
        path: PathBuf,
        line: usize,
        name: String,
        columns: String,
    },
    #[error("{path}:{line}: time {} s does not increase (previous {} s)", num(.time), num(.previous))]
    TimeNotIncreasing {
        path: PathBuf,
        line: usize,
        time: f64,
        previous: f64,
    },
    #[error("{path}:{line}: {column}: cycle number {} is not a non-negative integer", num(.value))]
    BadCycleNumber {
        path: PathBuf,
        line: usize,
        column: Column,
        value: f64,
    },
    #[error("{path}:{line}: cycle {cycle} follows cycle {previous}; rows must be grouped by non-decreasing cycle number")]
    CycleOrder {
        path: PathBuf,
        line: usize,
        cycle: u64,
        previous: u64,
    },
    #[error("{path}:{line}: cycle {cycle} has {rows} rows, cycle {first} has {expected}")]
    CycleLength {
        path: PathBuf,
        line: usize,
        cycle: u64,
        rows: usize,
        first: u64,
        expected: usize,
    },
    #[error("{path}:{line}: cycle {cycle} row {row}: angle {} deg differs from {} deg in cycle {first}", num(.angle), num(.expected))]
    AngleGrid {
        path: PathBuf,
        line: usize,
        cycle: u64,
        row: usize,
        angle: f64,
        expected: f64,
        first: u64,
    },
}

/// Largest relative deviation of an angle step from the first step that still counts as a
/// uniform grid; this absorbs angles printed with few decimals (0.333, 0.334, 0.333).
const STEP_TOLERANCE: f64 = 1e-2;

/// Largest deviation, as a fraction of the step, of a long file's angle from the first cycle's
/// angle in the same row.
const GRID_TOLERANCE: f64 = 1e-3;

/// Cell text longer than this is shortened in error messages.
const MAX_SHOWN_CELL: usize = 40;

/// Reads and parses a trace file.
pub fn read_file(path: &Path, layout: Layout) -> Result<Traces, CsvError> {
    parse_bytes(&load(path)?, path, layout)
}

/// A trace file's bytes: mapped, or read whole from a pipe or a device.
enum Bytes {
    Mapped(memmap2::Mmap),
    Read(Vec<u8>),
}

impl std::ops::Deref for Bytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            Bytes::Mapped(map) => map,
            Bytes::Read(bytes) => bytes,
        }
    }
}

/// The bytes of a trace file. A regular file is mapped, not copied: its pages come straight
/// from the page cache (a read into a fresh buffer cost as much as the parse).
fn load(path: &Path) -> Result<Bytes, CsvError> {
    let io = |source| CsvError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let regular = file.metadata().map_err(io)?.is_file();
    if !regular {
        let mut bytes = Vec::new();
        std::io::Read::read_to_end(&mut &file, &mut bytes).map_err(io)?;
        return Ok(Bytes::Read(bytes));
    }
    // SAFETY: the map is only read, and only while the mapping lives (it keeps the file
    // open). Another process that truncates the file while it is parsed makes the read fault
    // (SIGBUS), as with any program that maps its input; trace files are complete before they
    // are analysed.
    let map = unsafe { memmap2::MmapOptions::new().map(&file) }.map_err(io)?;
    Ok(Bytes::Mapped(map))
}

/// Parses the raw bytes of a trace file; invalid UTF-8 is an error naming the byte offset.
pub fn parse_bytes(bytes: &[u8], path: &Path, layout: Layout) -> Result<Traces, CsvError> {
    match std::str::from_utf8(bytes) {
        Ok(text) => parse(text, path, layout),
        Err(e) => {
            let offset = e.valid_up_to();
            let line = 1 + bytes[..offset].iter().filter(|&&b| b == b'\n').count();
            Err(CsvError::InvalidUtf8 {
                path: path.to_path_buf(),
                line,
                offset,
            })
        }
    }
}

/// Parses the text of a trace file; `path` is only used in error messages and the result.
pub fn parse(text: &str, path: &Path, layout: Layout) -> Result<Traces, CsvError> {
    let bytes = text.as_bytes();
    let bytes = bytes.strip_prefix(BOM).unwrap_or(bytes);
    let mut parser = Parser::new(bytes, path, layout)?;
    match layout {
        Layout::Wide => parser.wide(),
        Layout::Long => parser.long(),
    }
}

/// One physical line: its 1-based number and the byte range of its content (without the line
/// end).
#[derive(Debug, Clone, Copy)]
struct LineSpan {
    number: usize,
    start: usize,
    end: usize,
}

/// Returns the line starting at `start` (line number `number`), or `None` at the end of input.
fn line_at(bytes: &[u8], start: usize, number: usize) -> Option<LineSpan> {
    if start >= bytes.len() {
        return None;
    }
    let rest = &bytes[start..];
    let len = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
    Some(LineSpan {
        number,
        start,
        end: start + len,
    })
}

/// Whether a line holds no data: only whitespace and separators.
pub(super) fn is_blank(line: &[u8]) -> bool {
    line.iter()
        .all(|b| matches!(b, b' ' | b'\t' | b'\r' | b';' | b','))
}

/// The next non-blank line at or after `start`.
fn next_nonblank(bytes: &[u8], mut start: usize, mut number: usize) -> Option<LineSpan> {
    while let Some(span) = line_at(bytes, start, number) {
        if !is_blank(&bytes[span.start..span.end]) {
            return Some(span);
        }
        start = span.end + 1;
        number += 1;
    }
    None
}

/// Whether the first line of a wide file is a header: its first cell (up to any separator) is
/// not a number and is empty or contains a letter.
fn is_header(line: &[u8]) -> bool {
    let first = line
        .split(|&b| matches!(b, b'\t' | b';' | b','))
        .next()
        .unwrap_or(&[])
        .trim_ascii();
    let text = String::from_utf8_lossy(first);
    let text = text.trim_matches('"');
    text.parse::<f64>().is_err() && (text.is_empty() || text.chars().any(char::is_alphabetic))
}

/// The field separator of a data line: tab, else semicolon, else comma. Whitespace at the ends
/// of the line does not count, so a comma file with a stray trailing tab is still a comma file.
/// A line without any of them has one cell; tab is returned then, and the row is rejected for
/// having too few cells.
pub(super) fn detect_separator(line: &[u8]) -> u8 {
    let line = line.trim_ascii();
    [b'\t', b';', b',']
        .into_iter()
        .find(|s| line.contains(s))
        .unwrap_or(b'\t')
}

/// The cell text for an error message, shortened if long.
pub(super) fn shown(bytes: &[u8]) -> String {
    let text = String::from_utf8_lossy(bytes);
    if text.chars().count() <= MAX_SHOWN_CELL {
        text.into_owned()
    } else {
        let head: String = text.chars().take(MAX_SHOWN_CELL).collect();
        format!("{head}...")
    }
}

/// Below this many bytes of rows a wide file is parsed in one piece.
const MIN_CHUNK_BYTES: usize = 1 << 20;

/// What one piece of a wide file held.
struct Piece {
    rows: usize,
    /// The first of the blank lines that end the piece, when it ends with some.
    trailing_blank: Option<usize>,
}

/// Splits `bytes[start..]` into up to `pieces` ranges of whole lines; returns their bounds.
fn chunk_bounds(bytes: &[u8], start: usize, pieces: usize) -> Vec<usize> {
    let start = start.min(bytes.len());
    let len = bytes.len() - start;
    let mut bounds = vec![start];
    for k in 1..pieces.max(1) {
        let at = start + len * k / pieces;
        let next = match bytes[at..].iter().position(|&b| b == b'\n') {
            Some(i) => at + i + 1,
            None => bytes.len(),
        };
        if next > *bounds.last().expect("bounds start with one") {
            bounds.push(next);
        }
    }
    if *bounds.last().expect("bounds start with one") < bytes.len() || bounds.len() == 1 {
        bounds.push(bytes.len());
    }
    bounds
}

/// Splits `rows` into consecutive parts of the given lengths.
fn split_rows<'a>(mut rows: &'a mut [f64], lengths: &[usize]) -> Vec<&'a mut [f64]> {
    lengths
        .iter()
        .map(|&n| {
            let (part, rest) = std::mem::take(&mut rows).split_at_mut(n);
            rows = rest;
            part
        })
        .collect()
}

/// Parsing state shared by both layouts.
struct Parser<'a> {
    bytes: &'a [u8],
    path: &'a Path,
    sep: u8,
    comma_decimal: bool,
    /// Header cells (trimmed, quotes removed), when the file has a header.
    header: Option<Vec<String>>,
    /// Line number of the header.
    header_line: usize,
    /// Start of the next line to read and its number.
    pos: usize,
    line: usize,
}

/// What [`Parser::read_row`] found.
enum RowKind {
    /// No data on the line (only whitespace and separators).
    Blank,
    /// The cells are in the row buffer.
    Cells,
    /// End of input.
    End,
}

impl<'a> Parser<'a> {
    /// Finds the header (if any) and the separator, and positions the parser at the first row
    /// after the header.
    fn new(bytes: &'a [u8], path: &'a Path, layout: Layout) -> Result<Self, CsvError> {
        let empty = || CsvError::Empty {
            path: path.to_path_buf(),
        };
        let first = next_nonblank(bytes, 0, 1).ok_or_else(empty)?;
        let first_text = &bytes[first.start..first.end];
        let has_header = match layout {
            Layout::Long => true,
            Layout::Wide => is_header(first_text),
        };
        let data_line = if has_header {
            next_nonblank(bytes, first.end + 1, first.number + 1)
        } else {
            Some(first)
        };
        let sep = detect_separator(match data_line {
            Some(span) => &bytes[span.start..span.end],
            None => first_text,
        });
        let header = has_header.then(|| {
            let mut cells: Vec<String> = String::from_utf8_lossy(first_text)
                .split(char::from(sep))
                .map(|c| c.trim().trim_matches('"').trim().to_string())
                .collect();
            while cells.last().is_some_and(|c| c.is_empty()) {
                cells.pop();
            }
            cells
        });
        let (pos, line) = if has_header {
            (first.end + 1, first.number + 1)
        } else {
            (first.start, first.number)
        };
        Ok(Parser {
            bytes,
            path,
            sep,
            comma_decimal: sep != b',',
            header,
            header_line: first.number,
            pos,
            line,
        })
    }

    fn path(&self) -> PathBuf {
        self.path.to_path_buf()
    }

    /// Column `index` (0-based) with its header name, for error messages.
    fn column(&self, index: usize) -> Column {
        let name = self
            .header
            .as_ref()
            .and_then(|h| h.get(index))
            .filter(|n| !n.is_empty())
            .cloned();
        Column {
            index: index + 1,
            name,
        }
    }

    /// Reads the next line's cells into `row`, checking that there are `expected` of them when
    /// that is known. Empty cells at the end of the line are trailing separators and dropped; an
    /// empty cell before a non-empty one, or where a value is expected, is an error. Returns the
    /// kind of line and its number.
    fn read_row(
        &mut self,
        row: &mut Vec<f64>,
        expected: Option<usize>,
    ) -> Result<(RowKind, usize), CsvError> {
        let line = self.line;
        if self.pos >= self.bytes.len() {
            return Ok((RowKind::End, line));
        }
        row.clear();
        let mut first_empty: Option<usize> = None;
        let mut cells = 0;
        let mut pos = self.pos;
        loop {
            let (cell, end) = scan_cell(self.bytes, pos, self.sep, self.comma_decimal);
            match cell {
                Cell::Number(value) => {
                    if let Some(empty) = first_empty {
                        return Err(CsvError::EmptyCell {
                            path: self.path(),
                            line,
                            column: self.column(empty),
                        });
                    }
                    row.push(value);
                }
                Cell::Empty => {
                    first_empty.get_or_insert(cells);
                }
                Cell::Bad(start, stop) => {
                    if let Some(empty) = first_empty {
                        return Err(CsvError::EmptyCell {
                            path: self.path(),
                            line,
                            column: self.column(empty),
                        });
                    }
                    return Err(CsvError::NotANumber {
                        path: self.path(),
                        line,
                        column: self.column(cells),
                        value: shown(&self.bytes[start..stop]),
                    });
                }
            }
            cells += 1;
            match self.bytes.get(end) {
                Some(&b) if b == self.sep => pos = end + 1,
                _ => {
                    pos = end + 1;
                    break;
                }
            }
        }
        self.pos = pos;
        self.line += 1;
        let actual = row.len();
        if actual == 0 {
            return Ok((RowKind::Blank, line));
        }
        if let Some(expected) = expected {
            if actual < expected && cells >= expected {
                return Err(CsvError::EmptyCell {
                    path: self.path(),
                    line,
                    column: self.column(actual),
                });
            }
            if actual != expected {
                return Err(CsvError::CellCount {
                    path: self.path(),
                    line,
                    expected,
                    actual,
                });
            }
        }
        Ok((RowKind::Cells, line))
    }

    /// Reads the next data row, skipping blank lines at the end of the input. A blank line
    /// followed by more data is an error.
    fn next_data_row(
        &mut self,
        row: &mut Vec<f64>,
        expected: Option<usize>,
    ) -> Result<Option<usize>, CsvError> {
        let mut blank: Option<usize> = None;
        loop {
            match self.read_row(row, expected)? {
                (RowKind::End, _) => return Ok(None),
                (RowKind::Blank, line) => {
                    blank.get_or_insert(line);
                }
                (RowKind::Cells, line) => {
                    return match blank {
                        Some(blank) => Err(CsvError::BlankLine {
                            path: self.path(),
                            line: blank,
                        }),
                        None => Ok(Some(line)),
                    };
                }
            }
        }
    }

    /// Reads the first data row (blank lines before it are allowed) and checks it has at least
    /// `min` cells. Returns its line number, or `None` if there is no data.
    fn first_data_row(
        &mut self,
        row: &mut Vec<f64>,
        expected: Option<usize>,
        min: usize,
    ) -> Result<Option<usize>, CsvError> {
        loop {
            match self.read_row(row, expected)? {
                (RowKind::End, _) => return Ok(None),
                (RowKind::Blank, _) => {}
                (RowKind::Cells, line) => {
                    if row.len() < min {
                        return Err(CsvError::NoDataColumns {
                            path: self.path(),
                            line,
                            cells: row.len(),
                        });
                    }
                    return Ok(Some(line));
                }
            }
        }
    }

    /// Checks that the angles are finite, strictly increasing and uniformly spaced, and at least
    /// three. `first_line` is the line of `angles[0]`; the rows are on consecutive lines.
    /// Returns the mean step.
    fn check_grid(
        &self,
        angles: &[f64],
        first_line: usize,
        angle_column: usize,
    ) -> Result<f64, CsvError> {
        let mut first_step = 0.0;
        for (i, &angle) in angles.iter().enumerate() {
            let line = first_line + i;
            if !angle.is_finite() {
                return Err(CsvError::NonFiniteAngle {
                    path: self.path(),
                    line,
                    column: self.column(angle_column),
                    angle,
                });
            }
            if i == 0 {
                continue;
            }
            let previous = angles[i - 1];
            let step = angle - previous;
            // The angles are finite here, so the step is never NaN.
            if step <= 0.0 {
                return Err(CsvError::AngleNotIncreasing {
                    path: self.path(),
                    line,
                    angle,
                    previous,
                });
            }
            if i == 1 {
                first_step = step;
            } else if (step - first_step).abs() > STEP_TOLERANCE * first_step {
                return Err(CsvError::NonUniformStep {
                    path: self.path(),
                    line,
                    step,
                    first_step,
                });
            }
        }
        if angles.len() < 3 {
            return Err(CsvError::TooFewRows {
                path: self.path(),
                line: first_line,
                rows: angles.len(),
            });
        }
        Ok((angles[angles.len() - 1] - angles[0]) / (angles.len() - 1) as f64)
    }

    fn wide(&mut self) -> Result<Traces, CsvError> {
        let body = self.bytes.len() - self.pos.min(self.bytes.len());
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get().min(8));
        self.wide_in_chunks(if body >= MIN_CHUNK_BYTES { threads } else { 1 })
    }

    /// The wide layout, its rows after the first parsed in up to `chunks` pieces side by side.
    /// The result, and the first error in file order, are those of one pass from the top.
    fn wide_in_chunks(&mut self, chunks: usize) -> Result<Traces, CsvError> {
        let expected = self.header.as_ref().map(Vec::len);
        if let Some(cells) = expected.filter(|&n| n < 2) {
            return Err(CsvError::NoDataColumns {
                path: self.path(),
                line: self.header_line,
                cells,
            });
        }
        let mut row = Vec::new();
        let Some(first_line) = self.first_data_row(&mut row, expected, 2)? else {
            return Err(self.no_rows());
        };
        let expected = row.len();
        let bounds = chunk_bounds(self.bytes, self.pos, chunks);
        // Each piece's lines, counted side by side: its first line number, and the rows it can
        // hold. Rows are lines here, since a blank line before a data row is an error anyway.
        let lines: Vec<usize> = std::thread::scope(|scope| {
            let handles: Vec<_> = bounds
                .windows(2)
                .map(|w| {
                    let piece = &self.bytes[w[0]..w[1]];
                    scope.spawn(move || {
                        let ends = memchr::memchr_iter(b'\n', piece).count();
                        ends + usize::from(piece.last().is_some_and(|&b| b != b'\n'))
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("a line count does not panic"))
                .collect()
        });
        let capacity = 1 + lines.iter().sum::<usize>();
        // Every value goes straight to its place in its cycle's column: the pieces write
        // disjoint row ranges of the same columns, and no value is copied twice.
        let mut angles = vec![0.0; capacity];
        let mut columns: Vec<Vec<f64>> = (1..expected).map(|_| vec![0.0; capacity]).collect();
        angles[0] = row[0];
        for (column, &value) in columns.iter_mut().zip(&row[1..]) {
            column[0] = value;
        }
        let mut angle_parts = split_rows(&mut angles[1..], &lines);
        let mut column_parts: Vec<Vec<&mut [f64]>> = lines.iter().map(|_| Vec::new()).collect();
        for column in &mut columns {
            for (k, part) in split_rows(&mut column[1..], &lines).into_iter().enumerate() {
                column_parts[k].push(part);
            }
        }
        let parts: Vec<Result<Piece, (CsvError, usize)>> = std::thread::scope(|scope| {
            let mut line = self.line;
            let handles: Vec<_> = bounds
                .windows(2)
                .zip(&lines)
                .zip(angle_parts.iter_mut().zip(column_parts.iter_mut()))
                .map(|((w, &count), (angles, columns))| {
                    let mut piece = Parser {
                        bytes: &self.bytes[..w[1]],
                        path: self.path,
                        sep: self.sep,
                        comma_decimal: self.comma_decimal,
                        header: self.header.clone(),
                        header_line: self.header_line,
                        pos: w[0],
                        line,
                    };
                    line += count;
                    scope.spawn(move || piece.wide_rows(expected, angles, columns))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("parsing a piece does not panic"))
                .collect()
        });
        // The pieces in file order, as one pass would meet them: a blank line is an error only
        // when data follows it, in its own piece or a later one.
        let mut blank: Option<usize> = None;
        let mut rows = 1;
        for part in parts {
            match part {
                Err((e, rows_before)) => {
                    return Err(match blank {
                        Some(line)
                            if rows_before > 0 || matches!(e, CsvError::BlankLine { .. }) =>
                        {
                            CsvError::BlankLine {
                                path: self.path(),
                                line,
                            }
                        }
                        _ => e,
                    });
                }
                Ok(piece) => {
                    if let (Some(line), true) = (blank, piece.rows > 0) {
                        return Err(CsvError::BlankLine {
                            path: self.path(),
                            line,
                        });
                    }
                    if piece.rows > 0 || blank.is_none() {
                        blank = piece.trailing_blank;
                    }
                    rows += piece.rows;
                }
            }
        }
        // Only the last pieces can hold fewer rows than lines (blank lines at the end), so the
        // rows are the first `rows` of each column.
        angles.truncate(rows);
        let step_deg = self.check_grid(&angles, first_line, 0)?;
        let cycles = columns
            .into_iter()
            .zip(1..)
            .map(|(mut column, number)| {
                column.truncate(rows);
                TraceCycle {
                    number,
                    data: vec![column],
                    line: first_line,
                }
            })
            .collect();
        Ok(Traces {
            path: self.path(),
            angles_deg: angles,
            step_deg,
            columns: vec!["pressure".to_string()],
            cycles,
        })
    }

    /// Reads the rest of this parser's bytes as wide rows of `expected` cells into `angles`
    /// and one slice per cycle column, all as long as the lines left. On an error, also says
    /// how many rows came before it.
    fn wide_rows(
        &mut self,
        expected: usize,
        angles: &mut [f64],
        columns: &mut [&mut [f64]],
    ) -> Result<Piece, (CsvError, usize)> {
        let mut row = Vec::with_capacity(expected);
        let mut blank: Option<usize> = None;
        let mut rows = 0;
        loop {
            match self.read_row(&mut row, Some(expected)) {
                Err(e) => return Err((e, rows)),
                Ok((RowKind::End, _)) => break,
                Ok((RowKind::Blank, line)) => {
                    blank.get_or_insert(line);
                }
                Ok((RowKind::Cells, _)) => {
                    if let Some(blank) = blank {
                        let e = CsvError::BlankLine {
                            path: self.path(),
                            line: blank,
                        };
                        return Err((e, rows));
                    }
                    angles[rows] = row[0];
                    for (column, &value) in columns.iter_mut().zip(&row[1..]) {
                        column[rows] = value;
                    }
                    rows += 1;
                }
            }
        }
        Ok(Piece {
            rows,
            trailing_blank: blank,
        })
    }

    /// The error for a file with a header but no data rows.
    fn no_rows(&self) -> CsvError {
        CsvError::TooFewRows {
            path: self.path(),
            line: self.header_line + 1,
            rows: 0,
        }
    }

    fn long(&mut self) -> Result<Traces, CsvError> {
        let header = self.header.clone().unwrap_or_default();
        let line = self.header_line;
        let find = |name: &str| -> Result<usize, CsvError> {
            header
                .iter()
                .position(|h| h.eq_ignore_ascii_case(name))
                .ok_or_else(|| CsvError::MissingColumn {
                    path: self.path(),
                    line,
                    name: name.to_string(),
                })
        };
        let cycle_index = find("cycle")?;
        let angle_index = find("angle_deg")?;
        for (index, name) in header.iter().enumerate() {
            if name.is_empty() {
                return Err(CsvError::EmptyColumnName {
                    path: self.path(),
                    line,
                    index: index + 1,
                });
            }
            if let Some(first) = header[..index].iter().position(|h| h == name) {
                return Err(CsvError::DuplicateColumn {
                    path: self.path(),
                    line,
                    name: name.clone(),
                    index: index + 1,
                    first: first + 1,
                });
            }
        }
        let data_indices: Vec<usize> = (0..header.len())
            .filter(|&i| i != cycle_index && i != angle_index)
            .collect();
        if data_indices.is_empty() {
            return Err(CsvError::NoDataColumns {
                path: self.path(),
                line,
                cells: header.len(),
            });
        }
        let columns: Vec<String> = data_indices.iter().map(|&i| header[i].clone()).collect();
        let expected = header.len();

        let mut row = Vec::new();
        let Some(mut line) = self.first_data_row(&mut row, Some(expected), 0)? else {
            return Err(self.no_rows());
        };
        let new_cycle = |number: u64, line: usize, capacity: usize| TraceCycle {
            number,
            data: vec![Vec::with_capacity(capacity); columns.len()],
            line,
        };
        let mut done: Vec<TraceCycle> = Vec::new();
        let mut current = new_cycle(
            self.cycle_number(row[cycle_index], line, cycle_index)?,
            line,
            0,
        );
        // The angle grid of the first cycle, and its step once that cycle is complete.
        let mut angles: Vec<f64> = Vec::new();
        let mut step_deg = 0.0;
        let mut rows = 0;
        loop {
            let number = self.cycle_number(row[cycle_index], line, cycle_index)?;
            if number != current.number {
                if number < current.number {
                    return Err(CsvError::CycleOrder {
                        path: self.path(),
                        line,
                        cycle: number,
                        previous: current.number,
                    });
                }
                self.finish_cycle(
                    &current,
                    done.first(),
                    &angles,
                    &mut step_deg,
                    rows,
                    angle_index,
                )?;
                let next = new_cycle(number, line, angles.len());
                done.push(std::mem::replace(&mut current, next));
                rows = 0;
            }
            let angle = row[angle_index];
            match done.first() {
                None => angles.push(angle),
                Some(first) => {
                    if let Some(&expected_angle) = angles.get(rows) {
                        let on_grid = (angle - expected_angle).abs() <= GRID_TOLERANCE * step_deg;
                        if !on_grid {
                            return Err(CsvError::AngleGrid {
                                path: self.path(),
                                line,
                                cycle: current.number,
                                row: rows + 1,
                                angle,
                                expected: expected_angle,
                                first: first.number,
                            });
                        }
                    }
                }
            }
            for (column, &index) in current.data.iter_mut().zip(&data_indices) {
                column.push(row[index]);
            }
            rows += 1;
            match self.next_data_row(&mut row, Some(expected))? {
                Some(next) => line = next,
                None => break,
            }
        }
        self.finish_cycle(
            &current,
            done.first(),
            &angles,
            &mut step_deg,
            rows,
            angle_index,
        )?;
        done.push(current);
        Ok(Traces {
            path: self.path(),
            angles_deg: angles,
            step_deg,
            columns,
            cycles: done,
        })
    }

    /// Converts a cycle cell to a cycle number.
    fn cycle_number(&self, value: f64, line: usize, column: usize) -> Result<u64, CsvError> {
        if value >= 0.0 && value.fract() == 0.0 && value <= 2f64.powi(53) {
            Ok(value as u64)
        } else {
            Err(CsvError::BadCycleNumber {
                path: self.path(),
                line,
                column: self.column(column),
                value,
            })
        }
    }

    /// Checks a complete cycle: the first cycle (`first` is `None`) fixes the angle grid and
    /// its step; later ones must have as many rows.
    fn finish_cycle(
        &self,
        cycle: &TraceCycle,
        first: Option<&TraceCycle>,
        angles: &[f64],
        step_deg: &mut f64,
        rows: usize,
        angle_index: usize,
    ) -> Result<(), CsvError> {
        match first {
            None => *step_deg = self.check_grid(angles, cycle.line, angle_index)?,
            Some(first) if rows != angles.len() => {
                return Err(CsvError::CycleLength {
                    path: self.path(),
                    line: cycle.line,
                    cycle: cycle.number,
                    rows,
                    first: first.number,
                    expected: angles.len(),
                });
            }
            Some(_) => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn wide(text: &str) -> Result<Traces, CsvError> {
        parse(text, Path::new("data.csv"), Layout::Wide)
    }

    fn long(text: &str) -> Result<Traces, CsvError> {
        parse(text, Path::new("data.csv"), Layout::Long)
    }

    /// The error message of a parse that must fail.
    fn message(result: Result<Traces, CsvError>) -> String {
        match result {
            Ok(t) => panic!("expected an error, got {} cycles", t.cycles.len()),
            Err(e) => e.to_string(),
        }
    }

    /// The wide layout of `text` parsed in `pieces` pieces side by side.
    fn wide_in(text: &str, pieces: usize) -> Result<Traces, CsvError> {
        let mut parser = Parser::new(text.as_bytes(), Path::new("data.csv"), Layout::Wide)?;
        parser.wide_in_chunks(pieces)
    }

    /// Asserts that every split into pieces gives what one piece gives: the same traces (NaN
    /// included, hence the debug text) or the same first error.
    fn pieces_agree(text: &str) {
        let shown = |r: Result<Traces, CsvError>| match r {
            Ok(t) => format!("{t:?}"),
            Err(e) => e.to_string(),
        };
        let one = shown(wide_in(text, 1));
        for pieces in 2..=6 {
            assert_eq!(
                shown(wide_in(text, pieces)),
                one,
                "{pieces} pieces of {text:?}"
            );
        }
    }

    /// A wide file of three columns whose lines are, by `kinds`: rows (0 to 6), blank lines
    /// (7, 8), a cell that is no number (9), a short row (10) and an empty cell (11).
    fn wide_text(kinds: &[u8], header: bool, newline_at_end: bool) -> String {
        let mut text = String::new();
        if header {
            text.push_str("angle;p1;p2\n");
        }
        for (i, &kind) in kinds.iter().enumerate() {
            let line = match kind {
                0..=6 => format!("{i};{}.5;{}", i * 3, kind),
                7 => String::new(),
                8 => " ;".to_string(),
                9 => format!("{i};x;1"),
                10 => format!("{i};1"),
                _ => format!("{i};;2"),
            };
            text.push_str(&line);
            text.push('\n');
        }
        if !newline_at_end {
            text.pop();
        }
        text
    }

    #[test]
    fn pieces_agree_on_the_small_error_files() {
        for text in [
            "0;1\n1;2\n2;3\n\n\n",
            "0;1\n1;2\n\n2;3\n",
            "0;1\n\n\n\n1;x\n",
            "0;1\n1;2\n2;3\n3;x\n\n",
            "0;1;2\n1;2\n2;3;4\n",
            "0;1\n1;2\n\n\n\n\n\n\n3;4\n",
            "0;1\n1;1\n2;1\n3;1\n4;1\n5;1",
        ] {
            pieces_agree(text);
        }
    }

    /// What `scan_cell` makes of `text` as a whole cell of a semicolon-separated file.
    fn cell_value(text: &str, sep: u8, comma_decimal: bool) -> Option<f64> {
        match scan_cell(text.as_bytes(), 0, sep, comma_decimal).0 {
            Cell::Number(v) => Some(v),
            Cell::Empty | Cell::Bad(..) => None,
        }
    }

    /// Checks that the reader agrees bit for bit with `str::parse` on `text`, alone and with a
    /// cell after it (where the eight-byte path has bytes to load).
    fn agrees(text: &str) {
        agrees_as(text, text);
        agrees_as(text, &format!("{text}\t12345678.9"));
    }

    fn agrees_as(text: &str, row: &str) {
        let expected = text.trim().parse::<f64>().ok();
        let actual = cell_value(row, b'\t', false);
        match (expected, actual) {
            (Some(e), Some(a)) => assert!(
                e.to_bits() == a.to_bits() || (e.is_nan() && a.is_nan()),
                "{text:?}: str::parse gives {e:?}, the reader {a:?}"
            ),
            (None, None) => {}
            _ => panic!("{text:?}: str::parse gives {expected:?}, the reader {actual:?}"),
        }
    }

    #[test]
    fn fast_path_matches_str_parse_exhaustively_on_short_decimals() {
        let mut checked = 0;
        for m in (0..200_000u64).chain([9_999_999, 1 << 53, (1 << 53) + 1, u64::MAX / 10]) {
            let digits = m.to_string();
            for point in 0..=digits.len() {
                let (int, frac) = digits.split_at(point);
                for sign in ["", "-", "+"] {
                    agrees(&format!("{sign}{int}.{frac}"));
                    checked += 1;
                }
            }
            agrees(&digits);
        }
        assert!(checked > 1_000_000);
    }

    #[test]
    fn eight_bytes_at_a_time_match_str_parse_for_every_split_of_digits() {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        for whole in 0..=9 {
            for part in 0..=9 {
                for _ in 0..300 {
                    let mut digit = || {
                        state ^= state << 13;
                        state ^= state >> 7;
                        state ^= state << 17;
                        char::from(b'0' + (state % 10) as u8)
                    };
                    let int: String = (0..whole).map(|_| digit()).collect();
                    let frac: String = (0..part).map(|_| digit()).collect();
                    agrees(&format!("{int}.{frac}"));
                    agrees(&format!("-{int}.{frac}"));
                    agrees(&int);
                }
            }
        }
    }

    #[test]
    fn fast_path_handles_edge_cases_like_str_parse() {
        let cases = [
            "0",
            "-0",
            "-0.0",
            "+0.0",
            ".5",
            "5.",
            "-.5",
            ".",
            "-",
            "+",
            "",
            " ",
            "1.2.3",
            "0.969240",
            "-180.000000",
            "539.800000",
            "9007199254740992",
            "9007199254740993",
            "9007199254740992.5",
            "0.1",
            "0.30000000000000004",
            "1234567890123456789",
            "12345678901234567890",
            "0.0000000000000000000001",
            "0.00000000000000000000001",
            "1.00000000000000000000000000001",
            "00000000000000000000000001",
            "1e5",
            "1E-3",
            "-2.5e+10",
            "nan",
            "NaN",
            "NAN",
            "inf",
            "-inf",
            "+inf",
            "Infinity",
            "-infinity",
            "infinit",
            "nana",
            "0x10",
            "1_000",
            "١",
            " 1.5",
            "1.5 ",
            " -1.5 ",
            "1 5",
            "--1",
        ];
        for case in cases {
            agrees(case);
        }
    }

    #[test]
    fn special_values_parse_to_floats() {
        assert!(cell_value("nan", b';', true).is_some_and(f64::is_nan));
        assert!(cell_value("NaN", b';', true).is_some_and(f64::is_nan));
        assert_eq!(cell_value("inf", b';', true), Some(f64::INFINITY));
        assert_eq!(cell_value("-inf", b';', true), Some(f64::NEG_INFINITY));
    }

    #[test]
    fn comma_is_a_decimal_point_only_when_allowed() {
        assert_eq!(cell_value("0,5", b';', true), Some(0.5));
        assert_eq!(cell_value("-1,25e2", b';', true), Some(-125.0));
        assert_eq!(cell_value("0.5", b';', true), Some(0.5));
        // With a comma separator the cell ends at the comma.
        assert_eq!(cell_value("0,5", b',', false), Some(0.0));
        assert_eq!(cell_value("1,2,3", b';', true), None);
    }

    #[test]
    fn cr_before_lf_ends_a_cell_but_a_lone_cr_does_not() {
        assert_eq!(cell_value("1.5\r", b'\t', false), Some(1.5));
        assert_eq!(cell_value("1.5\r\n", b'\t', false), Some(1.5));
        assert_eq!(cell_value("1.5\rx", b'\t', false), None);
    }

    proptest! {
        #[test]
        fn decimal_strings_agree_with_str_parse(s in "[+-]?[0-9]{0,21}(\\.[0-9]{0,24})?") {
            agrees(&s);
        }

        #[test]
        fn printed_floats_round_trip(x in proptest::num::f64::ANY, decimals in 0usize..20) {
            agrees(&format!("{x:.decimals$}"));
            agrees(&format!("{x}"));
            agrees(&format!("{x:e}"));
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = parse_bytes(&bytes, Path::new("x"), Layout::Wide);
            let _ = parse_bytes(&bytes, Path::new("x"), Layout::Long);
        }

        #[test]
        fn a_wide_file_in_pieces_reads_as_in_one(
            kinds in proptest::collection::vec(0u8..12, 1..40),
            header in any::<bool>(),
            newline_at_end in any::<bool>(),
        ) {
            pieces_agree(&wide_text(&kinds, header, newline_at_end));
        }

        #[test]
        fn arbitrary_text_in_pieces_reads_as_in_one(text in "[0-9.;\t\n -x]{0,120}") {
            pieces_agree(&text);
        }

        #[test]
        fn csv_like_text_never_panics(text in "[0-9.,;\t\n\r +\\-enaiyc_dgl\u{feff}]{0,200}") {
            let _ = wide(&text);
            let _ = long(&text);
            let _ = long(&format!("cycle;angle_deg;p\n{text}"));
        }
    }

    #[test]
    fn error_empty_file() {
        for text in ["", "\u{feff}", "\n\n", " \r\n\t\n", ";;;\n"] {
            let m = message(wide(text));
            assert_eq!(m, "data.csv: file is empty (no data rows)", "{text:?}");
        }
    }

    #[test]
    fn error_invalid_utf8_names_line_and_byte_offset() {
        let bytes = b"0\t1\n0.2\t1\n0.4\t\xff\n";
        let m = parse_bytes(bytes, Path::new("data.csv"), Layout::Wide)
            .unwrap_err()
            .to_string();
        assert_eq!(m, "data.csv:3: invalid UTF-8 at byte offset 14");
    }

    #[test]
    fn error_not_a_number_names_line_column_header_and_value() {
        let text = "angle;p_cyl1;p_cyl2\n0;1;1\n0,2;1;1\n0,4;1;1.2.3\n";
        assert_eq!(
            message(wide(text)),
            r#"data.csv:4: column 3 ("p_cyl2"): "1.2.3" is not a number"#
        );
        let text = "0\t1\n0.2\tabc\n";
        assert_eq!(
            message(wide(text)),
            r#"data.csv:2: column 2: "abc" is not a number"#
        );
    }

    #[test]
    fn error_not_a_number_shortens_long_cells() {
        let text = format!("0\t1\n0.2\t{}\n", "x".repeat(100));
        let m = message(wide(&text));
        assert!(m.starts_with("data.csv:2: column 2: \"xxxx"), "{m}");
        assert!(m.ends_with("...\" is not a number"), "{m}");
        assert!(m.len() < 100, "{m}");
    }

    #[test]
    fn error_empty_cell_in_the_middle_of_a_row() {
        let text = "0;1;1;1\n0,2;1;;1\n";
        assert_eq!(message(wide(text)), "data.csv:2: column 3: empty cell");
        let text = "angle;p1;p2;p3\n0;1;;x\n";
        assert_eq!(
            message(wide(text)),
            r#"data.csv:2: column 3 ("p2"): empty cell"#
        );
    }

    #[test]
    fn error_empty_cell_at_the_end_where_a_value_is_expected() {
        let text = "0\t1\t1\t\n0.2\t1\t\t\n";
        assert_eq!(message(wide(text)), "data.csv:2: column 3: empty cell");
    }

    #[test]
    fn error_cell_count() {
        let text = "0,1,1,1\n0.2,1,1,1\n0.4,1,1\n";
        assert_eq!(
            message(wide(text)),
            "data.csv:3: row has 3 cells, expected 4"
        );
        let text = "0,1\n0.2,1,1\n";
        assert_eq!(
            message(wide(text)),
            "data.csv:2: row has 3 cells, expected 2"
        );
    }

    #[test]
    fn error_no_data_columns() {
        assert_eq!(
            message(wide("0\n0.2\n0.4\n")),
            "data.csv:1: row has 1 cell(s); need an angle column and at least one data column"
        );
        assert_eq!(
            message(wide("angle\n0\n")),
            "data.csv:1: row has 1 cell(s); need an angle column and at least one data column"
        );
        assert_eq!(
            message(long("cycle,angle_deg\n1,0\n")),
            "data.csv:1: row has 2 cell(s); need an angle column and at least one data column"
        );
    }

    #[test]
    fn error_blank_line_between_rows() {
        let text = "0\t1\n0.2\t1\n\n0.4\t1\n";
        assert_eq!(
            message(wide(text)),
            "data.csv:3: blank line between data rows"
        );
    }

    #[test]
    fn error_angle_not_increasing() {
        let text = "9,1\n9.5,1\n10.0,1\n10.5,1\n11.0,1\n11.0,1\n";
        assert_eq!(
            message(wide(text)),
            "data.csv:6: angle 11.0 deg does not increase (previous 11.0)"
        );
        let text = "x;a\n10;1\n9,5;1\n";
        assert_eq!(
            message(wide(text)),
            "data.csv:3: angle 9.5 deg does not increase (previous 10.0)"
        );
    }

    #[test]
    fn error_non_finite_angle() {
        let text = "angle;p\n0;1\nnan;1\n1;1\n";
        assert_eq!(
            message(wide(text)),
            r#"data.csv:3: column 1 ("angle"): angle NaN deg is not finite"#
        );
    }

    #[test]
    fn error_non_uniform_step_names_the_line_and_both_steps() {
        let text = "-180.0\t1\n-179.8\t1\n-179.6\t1\n-179.2\t1\n";
        assert_eq!(
            message(wide(text)),
            "data.csv:4: angle step 0.4 deg differs from the first step 0.2 deg (non-uniform angle grid)"
        );
    }

    #[test]
    fn grid_with_rounded_angles_is_uniform() {
        let t = wide("0.000\t1\n0.333\t1\n0.667\t1\n1.000\t1\n").unwrap();
        assert!((t.step_deg - 1.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn error_too_few_rows() {
        assert_eq!(
            message(wide("0\t1\n0.2\t1\n")),
            "data.csv:1: only 2 data row(s) per cycle, need at least 3"
        );
        assert_eq!(
            message(wide("angle\tp\n")),
            "data.csv:2: only 0 data row(s) per cycle, need at least 3"
        );
        assert_eq!(
            message(long("cycle,angle_deg,p\n")),
            "data.csv:2: only 0 data row(s) per cycle, need at least 3"
        );
        let text = "cycle,angle_deg,p\n1,0,1\n1,1,1\n2,0,1\n2,1,1\n";
        assert_eq!(
            message(long(text)),
            "data.csv:2: only 2 data row(s) per cycle, need at least 3"
        );
    }

    #[test]
    fn error_missing_column() {
        assert_eq!(
            message(long("cycle,angle,p\n1,0,1\n")),
            r#"data.csv:1: missing column "angle_deg""#
        );
        assert_eq!(
            message(long("\n1,0,1\n1,1,1\n")),
            r#"data.csv:2: missing column "cycle""#
        );
    }

    #[test]
    fn error_duplicate_and_empty_column_names() {
        assert_eq!(
            message(long("cycle,angle_deg,p,t,p\n")),
            r#"data.csv:1: column 5 has the same name "p" as column 3"#
        );
        assert_eq!(
            message(long("cycle;angle_deg;;p\n")),
            "data.csv:1: column 3 has an empty header name"
        );
    }

    #[test]
    fn error_bad_cycle_number() {
        let text = "cycle,angle_deg,p\n1,0,1\n1.5,1,1\n";
        assert_eq!(
            message(long(text)),
            r#"data.csv:3: column 1 ("cycle"): cycle number 1.5 is not a non-negative integer"#
        );
        let text = "angle_deg;cycle;p\n0;-1;1\n";
        assert_eq!(
            message(long(text)),
            r#"data.csv:2: column 2 ("cycle"): cycle number -1.0 is not a non-negative integer"#
        );
        let text = "angle_deg;cycle;p\n0;nan;1\n";
        assert!(
            message(long(text)).starts_with("data.csv:2: column 2 (\"cycle\"): cycle number NaN")
        );
    }

    #[test]
    fn error_cycle_order() {
        let text = "cycle,angle_deg,p\n2,0,1\n2,1,1\n2,2,1\n1,0,1\n";
        assert_eq!(
            message(long(text)),
            "data.csv:5: cycle 1 follows cycle 2; rows must be grouped by non-decreasing cycle number"
        );
    }

    #[test]
    fn error_cycle_length_names_the_cycle_start() {
        let mut text = String::from("cycle,angle_deg,p\n");
        for cycle in 1..=3 {
            let rows = if cycle == 3 { 4 } else { 5 };
            for row in 0..rows {
                text.push_str(&format!("{cycle},{row},1\n"));
            }
        }
        assert_eq!(
            message(long(&text)),
            "data.csv:12: cycle 3 has 4 rows, cycle 1 has 5"
        );
        text.push_str("4,0,1\n");
        assert_eq!(
            message(long(&text)),
            "data.csv:12: cycle 3 has 4 rows, cycle 1 has 5"
        );
        let text = "cycle,angle_deg,p\n1,0,1\n1,1,1\n1,2,1\n2,0,1\n2,1,1\n2,2,1\n2,3,1\n";
        assert_eq!(
            message(long(text)),
            "data.csv:5: cycle 2 has 4 rows, cycle 1 has 3"
        );
    }

    #[test]
    fn error_angle_grid_differs_between_cycles() {
        let text = "cycle,angle_deg,p\n1,0,1\n1,1,1\n1,2,1\n2,0,1\n2,1.5,1\n2,2,1\n";
        assert_eq!(
            message(long(text)),
            "data.csv:6: cycle 2 row 2: angle 1.5 deg differs from 1.0 deg in cycle 1"
        );
    }

    #[test]
    fn error_io_names_the_file() {
        let path = Path::new("/nonexistent/frictiond/trace.csv");
        let m = read_file(path, Layout::Wide).unwrap_err().to_string();
        assert!(
            m.starts_with("/nonexistent/frictiond/trace.csv: cannot read: "),
            "{m}"
        );
    }

    #[test]
    fn separator_detection_ignores_whitespace_at_the_line_ends() {
        let t = wide("0,1,2\t\n1,1,2\n2,1,2 \t\n").unwrap();
        assert_eq!(t.cycles.len(), 2);
        assert_eq!(detect_separator(b"0;1,5\t"), b';');
        assert_eq!(detect_separator(b"0\t1\t"), b'\t');
        assert_eq!(detect_separator(b"0"), b'\t');
    }

    #[test]
    fn wide_header_detection() {
        // A header of cycle numbers is still a header because its first cell has letters.
        let t = wide("angle;1;2\n0;1;2\n1;1;2\n2;1;2\n").unwrap();
        assert_eq!(t.cycles.len(), 2);
        assert_eq!(t.cycles[0].line, 2);
        // An empty first header cell is a header too.
        let t = wide(",a,b\n0,1,2\n1,1,2\n2,1,2\n").unwrap();
        assert_eq!(t.angles_deg, vec![0.0, 1.0, 2.0]);
        // A mistyped first angle is an error, not a header.
        assert_eq!(
            message(wide("1..0;1\n2;1\n3;1\n")),
            r#"data.csv:1: column 1: "1..0" is not a number"#
        );
    }

    #[test]
    fn long_columns_may_be_in_any_order_and_any_case() {
        let text = "P1,Angle_Deg,Cycle\n5,0,7\n6,1,7\n7,2,7\n";
        let t = long(text).unwrap();
        assert_eq!(t.columns, vec!["P1".to_string()]);
        assert_eq!(t.cycles.len(), 1);
        assert_eq!(t.cycles[0].number, 7);
        assert_eq!(t.cycles[0].data, vec![vec![5.0, 6.0, 7.0]]);
        assert_eq!(t.column_index("P1"), Some(0));
        assert_eq!(t.column_index("p1"), None);
    }

    #[test]
    fn numbers_in_messages_are_rounded() {
        assert_eq!(Num(0.19999999999998863).to_string(), "0.2");
        assert_eq!(Num(10.0).to_string(), "10.0");
        assert_eq!(Num(10.0000001).to_string(), "10.0000001");
        assert_eq!(Num(-1e-300).to_string(), "-1e-300");
        assert_eq!(Num(f64::NAN).to_string(), "NaN");
        assert_eq!(Num(f64::NEG_INFINITY).to_string(), "-inf");
    }
}
