//! A fleet dataset: the cycles and points of many rigs' recordings as Hive-partitioned Parquet,
//!
//! ```text
//! ROOT/cycles/rig=cell-3/campaign=oil-ageing/stage=full/cell-3-0001.parquet
//! ROOT/points/rig=cell-3/campaign=oil-ageing/stage=full/cell-3-0001.parquet
//! ```
//!
//! so that DuckDB (`read_parquet('ROOT/cycles/**/*.parquet', hive_partitioning = true,
//! union_by_name = true)`), Spark or DataFusion read every rig's campaigns as one table, the
//! partition names as columns. A dataset only grows: each export adds one file per table,
//! named after its recording, and refuses a name that is already there. A file appears under
//! its name only once it is complete (it is written as a hidden `.part` file first), so a
//! reader never sees half of one.

use std::path::{Path, PathBuf};

use thiserror::Error;

use super::table::{Column, TableError, TableFormat, TableWriter, Value};

/// The stage of a rig whose `[points] stage` is unset: the complete engine.
pub const DEFAULT_STAGE: &str = "full";

/// Where one recording's tables go in the dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Partition {
    pub rig: String,
    pub campaign: String,
    pub stage: String,
}

/// The tables of the dataset, each a folder of the root.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    Cycles,
    Points,
}

impl Table {
    fn folder(self) -> &'static str {
        match self {
            Table::Cycles => "cycles",
            Table::Points => "points",
        }
    }
}

#[derive(Debug, Error)]
pub enum DatasetError {
    #[error("{what} {value:?} cannot name a partition of the dataset: {why}")]
    BadName {
        what: &'static str,
        value: String,
        why: &'static str,
    },
    #[error("{path} exists: this recording is in the dataset already (a dataset only grows; remove the file to export it again)")]
    Exists { path: PathBuf },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Table(#[from] TableError),
}

/// Checks that `name` can be a partition value and a file name on every system the dataset
/// may be read on: 1 to 64 letters, digits, `.`, `_` or `-`, not starting with a dot.
pub fn check_name(name: &str) -> Result<(), &'static str> {
    if name.is_empty() || name.len() > 64 {
        return Err("give 1 to 64 characters");
    }
    if name.starts_with('.') {
        return Err("it must not start with a dot");
    }
    if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
    {
        return Err("use only letters, digits, '.', '_' and '-' (it names a folder)");
    }
    Ok(())
}

/// The folder of `table` for `partition` under `root`.
pub fn folder(root: &Path, table: Table, partition: &Partition) -> PathBuf {
    root.join(table.folder())
        .join(format!("rig={}", partition.rig))
        .join(format!("campaign={}", partition.campaign))
        .join(format!("stage={}", partition.stage))
}

/// The file of `table` that the recording `name` of `partition` has under `root`.
pub fn file(root: &Path, table: Table, partition: &Partition, name: &str) -> PathBuf {
    folder(root, table, partition).join(format!("{name}.parquet"))
}

/// The name a recording's files get in a dataset: its file stem.
pub fn recording_name(path: &Path) -> &str {
    path.file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("recording")
}

/// One recording's place in a dataset: the root, the rig's partition and the file name.
#[derive(Debug, Clone)]
pub struct Entry {
    pub root: PathBuf,
    pub partition: Partition,
    pub name: String,
}

impl Entry {
    /// The entry of the recording `name` (its file stem) in `partition`; refused when either
    /// table has it already, so that an export never adds one table alone.
    pub fn open(root: &Path, partition: Partition, name: &str) -> Result<Entry, DatasetError> {
        for table in [Table::Cycles, Table::Points] {
            let path = file(root, table, &partition, name);
            if path.exists() {
                return Err(DatasetError::Exists { path });
            }
        }
        Ok(Entry {
            root: root.to_path_buf(),
            partition,
            name: name.to_string(),
        })
    }

    /// Starts the entry's file of `table`.
    pub fn create(&self, table: Table, columns: Vec<Column>) -> Result<DatasetFile, DatasetError> {
        DatasetFile::create(&self.root, table, &self.partition, &self.name, columns)
    }
}

/// One table file of the dataset being written.
pub struct DatasetFile {
    writer: Option<TableWriter>,
    part: PathBuf,
    path: PathBuf,
}

impl DatasetFile {
    /// Starts `NAME.parquet` of `table` in `partition`; refuses a bad partition name and a
    /// file that is there already.
    pub fn create(
        root: &Path,
        table: Table,
        partition: &Partition,
        name: &str,
        columns: Vec<Column>,
    ) -> Result<DatasetFile, DatasetError> {
        for (what, value) in [
            ("rig name", &partition.rig),
            ("campaign", &partition.campaign),
            ("stage", &partition.stage),
            ("recording name", &name.to_string()),
        ] {
            check_name(value).map_err(|why| DatasetError::BadName {
                what,
                value: value.clone(),
                why,
            })?;
        }
        let dir = folder(root, table, partition);
        std::fs::create_dir_all(&dir).map_err(|source| DatasetError::Io {
            path: dir.clone(),
            source,
        })?;
        let path = file(root, table, partition, name);
        if path.exists() {
            return Err(DatasetError::Exists { path });
        }
        let part = dir.join(format!(".{name}.parquet.part"));
        let writer = TableWriter::create_as(&part, TableFormat::Parquet, columns)?;
        Ok(DatasetFile {
            writer: Some(writer),
            part,
            path,
        })
    }

    pub fn write_row(&mut self, row: &[Value]) -> Result<(), DatasetError> {
        let writer = self.writer.as_mut().expect("open until finished");
        Ok(writer.write_row(row)?)
    }

    /// Completes the file and puts it under its name (never over another file). Returns the
    /// rows written and the path.
    pub fn finish(mut self) -> Result<(u64, PathBuf), DatasetError> {
        let writer = self.writer.take().expect("open until finished");
        let rows = writer.finish()?;
        // A hard link does not replace a file that appeared meanwhile, as a rename would.
        match std::fs::hard_link(&self.part, &self.path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                return Err(DatasetError::Exists {
                    path: self.path.clone(),
                });
            }
            Err(source) => {
                return Err(DatasetError::Io {
                    path: self.path.clone(),
                    source,
                })
            }
        }
        let _ = std::fs::remove_file(&self.part);
        Ok((rows, self.path.clone()))
    }
}

impl Drop for DatasetFile {
    /// An unfinished file leaves nothing behind.
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.part);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sinks::table::ColumnType;

    fn partition() -> Partition {
        Partition {
            rig: "cell-3".into(),
            campaign: "oil_ageing.2026".into(),
            stage: DEFAULT_STAGE.into(),
        }
    }

    #[test]
    fn names_are_plain_folder_names() {
        for good in ["cell-3", "A.b_c", "x"] {
            assert_eq!(check_name(good), Ok(()), "{good}");
        }
        for bad in [
            "",
            ".hidden",
            "a/b",
            "a=b",
            "cell 3",
            "zelle-ä",
            &"x".repeat(65),
        ] {
            assert!(check_name(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn a_file_appears_complete_and_is_never_replaced() {
        let root = tempfile::tempdir().unwrap();
        let columns = || vec![Column::new("cycle", ColumnType::Int)];
        let mut f = DatasetFile::create(
            root.path(),
            Table::Cycles,
            &partition(),
            "r-0001",
            columns(),
        )
        .unwrap();
        f.write_row(&[Value::Int(1)]).unwrap();
        let dir = folder(root.path(), Table::Cycles, &partition());
        assert!(dir.ends_with("cycles/rig=cell-3/campaign=oil_ageing.2026/stage=full"));
        assert!(
            !dir.join("r-0001.parquet").exists(),
            "not before it is complete"
        );
        let (rows, path) = f.finish().unwrap();
        assert_eq!((rows, path.clone()), (1, dir.join("r-0001.parquet")));
        assert_eq!(
            std::fs::read_dir(&dir).unwrap().count(),
            1,
            "no part file left"
        );
        let again = DatasetFile::create(
            root.path(),
            Table::Cycles,
            &partition(),
            "r-0001",
            columns(),
        );
        assert!(matches!(again, Err(DatasetError::Exists { .. })));
        // Dropped unfinished: nothing is left.
        let f = DatasetFile::create(
            root.path(),
            Table::Points,
            &partition(),
            "r-0002",
            columns(),
        )
        .unwrap();
        drop(f);
        let points = folder(root.path(), Table::Points, &partition());
        assert_eq!(std::fs::read_dir(points).unwrap().count(), 0);
    }
}
