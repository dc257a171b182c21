//! ASAM MDF4 files (`.mf4`, read by asammdf, CANape, Concerto and the AVL tools), written
//! through the `mf4-rs` crate: a table of results as one channel group, and processed
//! pressure traces as one channel group per cylinder over crank angle.
//!
//! ```text
//!  TableWriter (.mf4) ─► Mdf4Table::create(path, columns, header) ─► row … ─► finish
//!  traces             ─► Mdf4Traces::create(path, header) ─► push … ─► finish
//! ```
//!
//! The crate writes blocks where the file ends and allows one open data block, so everything
//! that describes the data (names, units, comments, the header comment) is written when the
//! file is created, before any record. A table streams its rows into its one data block; the
//! traces are spooled per cylinder into files beside the output and copied into their groups,
//! one after another, when the file is finished.
//!
//! What the file holds:
//! - The header comment (`HDcomment` XML): a line of text, and as `common_properties` the
//!   recording's metadata (software version, engine, the effective config as TOML).
//! - A file history entry naming frictiond, which the standard asks for.
//! - Each channel's name, unit (from its name's suffix: `_bar` bar, `_rpm` rpm, `_nm` N m, …)
//!   and a comment saying what it is.
//! - Tables: the master channel `time_s` (the row's `t_end_ns` in seconds), or `row` where the
//!   table has no time. Integer and boolean columns are 64-bit integers and 0/1 with an
//!   invalidation bit for a null; floats are doubles, a null is NaN. Text columns (flags,
//!   labels) have no MDF4 channel here and are named in the group's comment.
//! - Traces: per cylinder the master `crank_angle_deg` (sync type angle), continuous over the
//!   traced cycles (720 deg a cycle from cycle 0, 0 deg at the cylinder's firing TDC), and the
//!   channels `cycle`, `p_cylK_bar` and `v_cylK_cm3`.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use mf4_rs::blocks::common::DataType;
use mf4_rs::blocks::text_block::TextBlock;
use mf4_rs::writer::MdfWriter;
use thiserror::Error;

use crate::result::ProcessedTrace;

#[derive(Debug, Error)]
pub enum Mdf4Error {
    #[error("{path}: {message}")]
    Write { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// What a file's header comment says: one line of text and named properties (the
/// recording's metadata); and the name of a table's channel group ("cycles").
#[derive(Debug, Clone, Default)]
pub struct Mdf4Header {
    pub text: String,
    pub properties: Vec<(String, String)>,
    pub group: String,
}

/// The type of a table channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mdf4Type {
    /// Signed 64-bit, with an invalidation bit.
    Int,
    /// IEEE double; a missing value is NaN.
    Float,
    /// 0 or 1 as an unsigned 64-bit integer, with an invalidation bit.
    Bool,
}

/// One cell of a table row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mdf4Value {
    Null,
    Int(i64),
    Float(f64),
    Bool(bool),
}

/// Offsets of the links in the header block that the crate leaves unset (ASAM MDF 4.1).
const HD_FH_FIRST: u64 = 32;
const HD_MD_COMMENT: u64 = 64;
/// `cn_flags` bit 1: the channel's invalidation bit is valid.
const CN_FLAG_INVALIDATION: u32 = 0x02;
/// `cn_type` 2 is a master channel; its `cn_sync_type` 1 is time, 2 angle, 4 index.
const CN_MASTER: u8 = 2;
const SYNC_TIME: u8 = 1;
const SYNC_ANGLE: u8 = 2;
const SYNC_INDEX: u8 = 4;

/// The unit of a column or channel, from the suffix of its name.
pub fn unit_of(name: &str) -> &'static str {
    // A point's statistics of a quantity carry its unit; its count is a count.
    if name.ends_with("_n") {
        return "";
    }
    let base = ["_mean", "_std", "_ci95"]
        .iter()
        .find_map(|s| name.strip_suffix(s))
        .unwrap_or(name);
    const UNITS: &[(&str, &str)] = &[
        ("_bar_per_deg", "bar/deg"),
        ("_bar", "bar"),
        ("_rpm", "rpm"),
        ("_nm", "N m"),
        ("_kw", "kW"),
        ("_c", "°C"),
        ("_k", "K"),
        ("_deg", "deg"),
        ("_ns", "ns"),
        ("_s", "s"),
        ("_cm3", "cm³"),
        ("_pct", "%"),
        ("_j", "J"),
    ];
    UNITS
        .iter()
        .find(|(suffix, _)| base.ends_with(suffix))
        .map_or("", |(_, unit)| unit)
}

/// A sentence for a column: what the known fields mean, and how a flattened name is built.
pub fn comment_of(name: &str) -> String {
    const KNOWN: &[(&str, &str)] = &[
        ("time_s", "record time of the row (its t_end_ns in seconds)"),
        ("row", "row number, from 0"),
        (
            "crank_angle_deg",
            "crank angle of the cylinder, continuous over the traced cycles",
        ),
        ("cycle", "engine cycle number, from 0"),
        ("t_end_ns", "record time of the cycle's end"),
        (
            "valid",
            "1 when every input of the cycle was present and in range",
        ),
        ("speed_rpm", "mean crankshaft speed over the cycle"),
        (
            "imep_net_bar",
            "net indicated mean effective pressure, mean over the cylinders",
        ),
        ("imep_gross_bar", "gross indicated mean effective pressure"),
        ("pmep_bar", "pumping mean effective pressure"),
        (
            "bmep_bar",
            "brake mean effective pressure from the flange torque",
        ),
        ("fmep_bar", "friction mean effective pressure, IMEPn - BMEP"),
        ("fmep_u_bar", "standard uncertainty of the cycle's FMEP"),
        (
            "torque_nm",
            "cycle-mean flange torque delivered by the engine",
        ),
        ("friction_torque_nm", "friction torque"),
        ("friction_power_kw", "friction power"),
        ("pmax_bar", "peak cylinder pressure"),
        ("intake_pressure_bar", "intake manifold pressure (absolute)"),
        ("oil_pressure_bar", "oil supply pressure (gauge)"),
        ("point", "operating point number in the run"),
        ("cycles", "cycles averaged"),
        ("invalid_cycles", "invalid cycles, left out of the means"),
    ];
    if let Some((_, c)) = KNOWN.iter().find(|(n, _)| *n == name) {
        return (*c).to_string();
    }
    for (suffix, what) in [
        ("_mean", "mean over the point's valid cycles of"),
        (
            "_std",
            "standard deviation over the point's valid cycles of",
        ),
        (
            "_ci95",
            "95 % confidence half-width (Student's t) of the mean of",
        ),
        ("_n", "valid cycles with a value of"),
    ] {
        if let Some(base) = name.strip_suffix(suffix) {
            return format!("{what} {base}");
        }
    }
    if let Some(rest) = name.strip_prefix("cyl") {
        if let Some((k, field)) = rest.split_once('_') {
            return format!("cylinder {k}: {field}");
        }
    }
    if let Some(k) = name
        .strip_prefix("p_cyl")
        .and_then(|r| r.strip_suffix("_bar"))
    {
        return format!("cylinder {k}: filtered, TDC-aligned, pegged pressure (absolute)");
    }
    if let Some(k) = name
        .strip_prefix("v_cyl")
        .and_then(|r| r.strip_suffix("_cm3"))
    {
        return format!("cylinder {k}: volume at the sample's crank angle");
    }
    if let Some(rest) = name.strip_prefix("temp_") {
        return format!(
            "cycle-mean temperature of channel {}",
            rest.trim_end_matches("_c")
        );
    }
    if let Some(rest) = name.strip_prefix("stats_") {
        return format!("rolling statistics over friction.window_cycles: {rest}");
    }
    name.replace('_', " ")
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The crate's writer with the file's path, for errors.
struct Writer {
    w: MdfWriter,
    path: PathBuf,
    /// Blocks written by this module, numbered (the crate counts its own by their prefixes).
    blocks: usize,
}

impl Writer {
    fn err(&self, e: impl std::fmt::Display) -> Mdf4Error {
        Mdf4Error::Write {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    /// Creates the file with its identification, header, header comment and history.
    fn create(path: &Path, header: &Mdf4Header) -> Result<Writer, Mdf4Error> {
        let err = |e: mf4_rs::error::MdfError| Mdf4Error::Write {
            path: path.to_owned(),
            message: e.to_string(),
        };
        let w = MdfWriter::new(&path.to_string_lossy()).map_err(err)?;
        let mut w = Writer {
            w,
            path: path.to_owned(),
            blocks: 0,
        };
        w.w.init_mdf_file().map_err(|e| w.err(e))?;
        let mut xml = format!(
            "<HDcomment xmlns=\"http://www.asam.net/mdf/v4\"><TX>{}</TX><common_properties>",
            xml_escape(&header.text)
        );
        for (k, v) in &header.properties {
            xml.push_str(&format!(
                "<e name=\"{}\">{}</e>",
                xml_escape(k),
                xml_escape(v)
            ));
        }
        xml.push_str("</common_properties></HDcomment>");
        let md = w.metadata(&xml)?;
        w.w.update_block_link("hd_block", HD_MD_COMMENT, &md)
            .map_err(|e| w.err(e))?;
        let history = w.metadata(&format!(
            "<FHcomment xmlns=\"http://www.asam.net/mdf/v4\"><TX>written by frictiond export</TX>\
             <tool_id>frictiond</tool_id><tool_vendor>frictiond</tool_vendor>\
             <tool_version>{}</tool_version></FHcomment>",
            env!("CARGO_PKG_VERSION")
        ))?;
        let history_at = w.w.get_block_position(&history).unwrap_or(0);
        // The file history block: its links (next, comment), the time (the header's) and the
        // time zone fields left at 0 (UTC).
        let mut fh = b"##FH\0\0\0\0".to_vec();
        fh.extend_from_slice(&56u64.to_le_bytes());
        fh.extend_from_slice(&2u64.to_le_bytes());
        fh.extend_from_slice(&0u64.to_le_bytes());
        fh.extend_from_slice(&history_at.to_le_bytes());
        fh.extend_from_slice(&0u64.to_le_bytes());
        fh.extend_from_slice(&[0u8; 8]);
        let id = w.next_id("fh");
        w.w.write_block_with_id(&fh, &id).map_err(|e| w.err(e))?;
        w.w.update_block_link("hd_block", HD_FH_FIRST, &id)
            .map_err(|e| w.err(e))?;
        Ok(w)
    }

    fn next_id(&mut self, kind: &str) -> String {
        self.blocks += 1;
        format!("frictiond_{kind}_{}", self.blocks)
    }

    /// A text block; returns its file position.
    fn text(&mut self, text: &str) -> Result<u64, Mdf4Error> {
        let bytes = TextBlock::new(text).to_bytes().map_err(|e| self.err(e))?;
        let id = self.next_id("tx");
        self.w
            .write_block_with_id(&bytes, &id)
            .map_err(|e| self.err(e))
    }

    /// An XML metadata block (`##MD`), which the crate does not write; returns its id.
    fn metadata(&mut self, xml: &str) -> Result<String, Mdf4Error> {
        let mut data = xml.as_bytes().to_vec();
        data.push(0);
        while (24 + data.len()) % 8 != 0 {
            data.push(0);
        }
        let mut b = Vec::with_capacity(24 + data.len());
        b.extend_from_slice(b"##MD");
        b.extend_from_slice(&0u32.to_le_bytes());
        b.extend_from_slice(&((24 + data.len()) as u64).to_le_bytes());
        b.extend_from_slice(&0u64.to_le_bytes());
        b.extend_from_slice(&data);
        let id = self.next_id("md");
        self.w
            .write_block_with_id(&b, &id)
            .map_err(|e| self.err(e))?;
        Ok(id)
    }

    /// A channel group of its own data group, named and commented.
    fn group(
        &mut self,
        name: &str,
        comment: &str,
        invalidation_bytes: u32,
    ) -> Result<String, Mdf4Error> {
        let cg = self
            .w
            .add_channel_group(None, |cg| cg.invalidation_bytes_nr = invalidation_bytes)
            .map_err(|e| self.err(e))?;
        self.w
            .set_channel_group_name(&cg, name)
            .map_err(|e| self.err(e))?;
        self.w
            .set_channel_group_comment(&cg, comment)
            .map_err(|e| self.err(e))?;
        Ok(cg)
    }

    /// A 64-bit channel after `prev` with its unit and comment; `master` makes it the group's
    /// master with that sync type, `invalidation` gives it that invalidation bit.
    fn channel(
        &mut self,
        cg: &str,
        prev: Option<&str>,
        name: &str,
        data_type: DataType,
        master: Option<u8>,
        invalidation: Option<u32>,
    ) -> Result<String, Mdf4Error> {
        let unit = self.text(unit_of(name))?;
        let comment = self.text(&comment_of(name))?;
        self.w
            .add_channel(cg, prev, |ch| {
                ch.name = Some(name.to_string());
                ch.data_type = data_type;
                ch.bit_count = 64;
                ch.unit_addr = unit;
                ch.comment_addr = comment;
                if let Some(sync) = master {
                    ch.channel_type = CN_MASTER;
                    ch.sync_type = sync;
                }
                if let Some(bit) = invalidation {
                    ch.flags |= CN_FLAG_INVALIDATION;
                    ch.pos_invalidation_bit = bit;
                }
            })
            .map_err(|e| self.err(e))
    }

    fn finalize(self) -> Result<(), Mdf4Error> {
        let path = self.path.clone();
        self.w.finalize().map_err(|e| Mdf4Error::Write {
            path,
            message: e.to_string(),
        })
    }
}

/// A table as one channel group, streamed row by row.
pub struct Mdf4Table {
    w: Writer,
    cg: String,
    types: Vec<Mdf4Type>,
    /// The column that gives the master `time_s`, if any.
    time_column: Option<usize>,
    invalidation_bytes: usize,
    record: Vec<u8>,
    rows: u64,
}

impl Mdf4Table {
    /// Creates `path` (replacing it) with one channel per column; `skipped` names the
    /// columns the file leaves out (text), for the group's comment.
    pub fn create(
        path: &Path,
        group: &str,
        columns: &[(String, Mdf4Type)],
        skipped: &[String],
        header: &Mdf4Header,
    ) -> Result<Mdf4Table, Mdf4Error> {
        let mut w = Writer::create(path, header)?;
        let with_bits = columns
            .iter()
            .filter(|(_, t)| *t != Mdf4Type::Float)
            .count();
        let invalidation_bytes = with_bits.div_ceil(8);
        let mut comment = format!("{group}, one row each");
        if !skipped.is_empty() {
            comment.push_str(&format!(
                "; text columns not in this file: {}",
                skipped.join(", ")
            ));
        }
        let cg = w.group(group, &comment, invalidation_bytes as u32)?;
        let time_column = columns.iter().position(|(n, _)| n == "t_end_ns");
        let (master, sync) = match time_column {
            Some(_) => ("time_s", SYNC_TIME),
            None => ("row", SYNC_INDEX),
        };
        let mut prev = w.channel(&cg, None, master, DataType::FloatLE, Some(sync), None)?;
        let mut bit = 0;
        for (name, ty) in columns {
            let (data_type, invalidation) = match ty {
                Mdf4Type::Float => (DataType::FloatLE, None),
                Mdf4Type::Int => (DataType::SignedIntegerLE, Some(bit)),
                Mdf4Type::Bool => (DataType::UnsignedIntegerLE, Some(bit)),
            };
            if invalidation.is_some() {
                bit += 1;
            }
            prev = w.channel(&cg, Some(&prev), name, data_type, None, invalidation)?;
        }
        w.w.start_data_block_for_cg(&cg, 0).map_err(|e| w.err(e))?;
        Ok(Mdf4Table {
            w,
            cg,
            types: columns.iter().map(|(_, t)| *t).collect(),
            time_column,
            invalidation_bytes,
            record: Vec::new(),
            rows: 0,
        })
    }

    /// Writes one row, one value per column in column order (checked by the caller).
    pub fn row(&mut self, values: &[Mdf4Value]) -> Result<(), Mdf4Error> {
        let r = &mut self.record;
        r.clear();
        let master = match self.time_column.map(|c| values[c]) {
            Some(Mdf4Value::Int(ns)) => ns as f64 * 1e-9,
            Some(Mdf4Value::Float(ns)) => ns * 1e-9,
            Some(_) => f64::NAN,
            None => self.rows as f64,
        };
        r.extend_from_slice(&master.to_le_bytes());
        let mut invalid = vec![0u8; self.invalidation_bytes];
        let mut bit = 0;
        for (ty, v) in self.types.iter().zip(values) {
            match ty {
                Mdf4Type::Float => {
                    let x = match v {
                        Mdf4Value::Float(x) => *x,
                        Mdf4Value::Int(i) => *i as f64,
                        _ => f64::NAN,
                    };
                    r.extend_from_slice(&x.to_le_bytes());
                }
                Mdf4Type::Int | Mdf4Type::Bool => {
                    let x: i64 = match v {
                        Mdf4Value::Int(i) => *i,
                        Mdf4Value::Bool(b) => i64::from(*b),
                        _ => {
                            invalid[bit / 8] |= 1 << (bit % 8);
                            0
                        }
                    };
                    r.extend_from_slice(&x.to_le_bytes());
                    bit += 1;
                }
            }
        }
        r.extend_from_slice(&invalid);
        self.w
            .w
            .write_raw_record(&self.cg, &self.record)
            .map_err(|e| self.w.err(e))?;
        self.rows += 1;
        Ok(())
    }

    /// Closes the data block and the file; returns the row count.
    pub fn finish(mut self) -> Result<u64, Mdf4Error> {
        self.w
            .w
            .finish_data_block(&self.cg)
            .map_err(|e| self.w.err(e))?;
        self.w.finalize()?;
        Ok(self.rows)
    }
}

/// One cylinder's spooled trace samples: (angle, cycle, pressure, volume) records.
struct Spool {
    cylinder: u32,
    path: PathBuf,
    file: BufWriter<File>,
    samples: u64,
}

/// Processed traces, one channel group per cylinder over crank angle.
pub struct Mdf4Traces {
    path: PathBuf,
    header: Mdf4Header,
    spools: Vec<Spool>,
    /// The first traced cycle: the continuous crank angle counts from it.
    first_cycle: Option<u64>,
    traces: u64,
}

impl Mdf4Traces {
    pub fn create(path: &Path, header: &Mdf4Header) -> Mdf4Traces {
        Mdf4Traces {
            path: path.to_owned(),
            header: header.clone(),
            spools: Vec::new(),
            first_cycle: None,
            traces: 0,
        }
    }

    /// Takes one trace (in cycle order per cylinder).
    pub fn push(&mut self, t: &ProcessedTrace) -> Result<(), Mdf4Error> {
        let first = *self.first_cycle.get_or_insert(t.cycle);
        let i = match self.spools.iter().position(|s| s.cylinder == t.cylinder) {
            Some(i) => i,
            None => {
                let path = PathBuf::from(format!("{}.cyl{}.part", self.path.display(), t.cylinder));
                let file = File::create(&path).map_err(|source| Mdf4Error::Io {
                    path: path.clone(),
                    source,
                })?;
                self.spools.push(Spool {
                    cylinder: t.cylinder,
                    path,
                    file: BufWriter::new(file),
                    samples: 0,
                });
                self.spools.sort_by_key(|s| s.cylinder);
                self.spools
                    .iter()
                    .position(|s| s.cylinder == t.cylinder)
                    .unwrap_or(0)
            }
        };
        let s = &mut self.spools[i];
        let offset = 720.0 * t.cycle.saturating_sub(first) as f64;
        let mut buf = Vec::with_capacity(t.pressure_bar.len() * 32);
        for (j, p) in t.pressure_bar.iter().enumerate() {
            let angle = offset + t.angle_start_deg + j as f64 * t.angle_step_deg;
            let v = t.volume_cm3.get(j).map_or(f64::NAN, |v| f64::from(*v));
            buf.extend_from_slice(&angle.to_le_bytes());
            buf.extend_from_slice(&(t.cycle as i64).to_le_bytes());
            buf.extend_from_slice(&f64::from(*p).to_le_bytes());
            buf.extend_from_slice(&v.to_le_bytes());
        }
        s.file.write_all(&buf).map_err(|source| Mdf4Error::Io {
            path: s.path.clone(),
            source,
        })?;
        s.samples += t.pressure_bar.len() as u64;
        self.traces += 1;
        Ok(())
    }

    /// Writes the file from the spools and removes them; returns the traces written.
    pub fn finish(self) -> Result<u64, Mdf4Error> {
        let mut w = Writer::create(&self.path, &self.header)?;
        let mut groups = Vec::new();
        for s in &self.spools {
            let k = s.cylinder;
            let cg = w.group(
                &format!("cylinder {k}"),
                &format!(
                    "cylinder {k}: filtered, TDC-aligned and pegged pressure of the traced cycles over continuous crank angle (720 deg a cycle from the first traced cycle, 0 deg at the cylinder's firing TDC)"
                ),
                0,
            )?;
            let m = w.channel(
                &cg,
                None,
                "crank_angle_deg",
                DataType::FloatLE,
                Some(SYNC_ANGLE),
                None,
            )?;
            let c = w.channel(
                &cg,
                Some(&m),
                "cycle",
                DataType::SignedIntegerLE,
                None,
                None,
            )?;
            let p = w.channel(
                &cg,
                Some(&c),
                &format!("p_cyl{k}_bar"),
                DataType::FloatLE,
                None,
                None,
            )?;
            w.channel(
                &cg,
                Some(&p),
                &format!("v_cyl{k}_cm3"),
                DataType::FloatLE,
                None,
                None,
            )?;
            groups.push(cg);
        }
        for (s, cg) in self.spools.into_iter().zip(&groups) {
            let io = |source| Mdf4Error::Io {
                path: s.path.clone(),
                source,
            };
            // Flushed and closed before it is read back.
            s.file.into_inner().map_err(|e| io(e.into_error()))?;
            let mut r = BufReader::new(File::open(&s.path).map_err(io)?);
            w.w.start_data_block_for_cg(cg, 0).map_err(|e| w.err(e))?;
            let mut rec = [0u8; 32];
            for _ in 0..s.samples {
                r.read_exact(&mut rec).map_err(io)?;
                w.w.write_raw_record(cg, &rec).map_err(|e| w.err(e))?;
            }
            w.w.finish_data_block(cg).map_err(|e| w.err(e))?;
            std::fs::remove_file(&s.path).map_err(io)?;
        }
        w.finalize()?;
        Ok(self.traces)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_and_comments_follow_the_names() {
        assert_eq!(unit_of("fmep_bar"), "bar");
        assert_eq!(unit_of("fmep_bar_ci95"), "bar");
        assert_eq!(unit_of("fmep_bar_n"), "");
        assert_eq!(unit_of("tdc_sensitivity_bar_per_deg"), "bar/deg");
        assert_eq!(unit_of("temp_oil_supply_c_mean"), "°C");
        assert_eq!(unit_of("friction_torque_nm"), "N m");
        assert_eq!(unit_of("cycle"), "");
        assert_eq!(comment_of("cyl2_pmax_bar"), "cylinder 2: pmax_bar");
        assert!(comment_of("fmep_bar_mean").starts_with("mean over"));
        assert_eq!(
            comment_of("temp_oil_supply_c"),
            "cycle-mean temperature of channel oil_supply"
        );
    }
}
