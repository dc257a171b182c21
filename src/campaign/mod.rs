//! Friction campaigns: operating points from recordings, the friction map, the strip-down
//! breakdown, pictures and the HTML report.
//!
//! ```text
//!  recordings ─► points_from_recordings ─► map::build_map ─► map.csv, heat maps, lines
//!  map.csv (full, stage 0, …) + bearing CSVs ─► breakdown::breakdown ─► breakdown.csv, bars
//!  recordings ─► scan (metadata, traces) + points + map ─► report::html
//!  turbo bench recordings ─► turbo::read_recordings ─► core::turbo::analyze ─► table, pictures
//! ```
//!
//! Everything here is a pure function on data (points, rows, pictures as bytes) except the
//! thin edge in this file and in the `read_*`/`write_*` helpers of the submodules, which read
//! recordings and CSV files and write the outputs.

pub mod bearing_inputs;
pub mod breakdown;
pub mod map;
pub mod plot;
pub mod report;
pub mod turbo;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::recording::reader::{Item, Reader};
use crate::replay::{self, ReplayError, ReplayOptions};
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};

#[derive(Debug, Error)]
pub enum CampaignError {
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error(transparent)]
    Read(#[from] crate::recording::ReadError),
    #[error(transparent)]
    Record(#[from] crate::recording::RecordingError),
    #[error(transparent)]
    Export(#[from] crate::sinks::table::TableError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Table {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("picture {name}: {message}")]
    Plot { name: String, message: String },
    #[error("{0}")]
    Input(String),
}

impl CampaignError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> CampaignError {
        CampaignError::Io {
            path: path.to_owned(),
            source,
        }
    }
}

/// What one run (a recording, or consecutive files of one recording) holds besides its raw
/// records: everything the report shows that does not need the core.
#[derive(Debug, Clone, Default)]
pub struct RunScan {
    /// The files of the run, in order.
    pub files: Vec<PathBuf>,
    /// Metadata records of the first file (`frictiond`, `config`, `engine_geometry`, …).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Processed traces logged on `/results/trace`.
    pub traces: Vec<ProcessedTrace>,
}

/// Reads the metadata and the logged traces of `files` (one run).
pub fn scan(files: &[PathBuf]) -> Result<RunScan, CampaignError> {
    let mut out = RunScan {
        files: files.to_vec(),
        ..RunScan::default()
    };
    let mut first_file_metadata = true;
    for item in Reader::new(files) {
        match item {
            Ok(Item::Metadata { name, entries }) => {
                if first_file_metadata || !out.metadata.contains_key(&name) {
                    out.metadata.insert(name, entries);
                }
            }
            Ok(Item::Trace(t)) => {
                first_file_metadata = false;
                out.traces.push(*t);
            }
            Ok(_) => first_file_metadata = false,
            // A damaged file: what came before is kept, as `replay` does.
            Err(crate::recording::reader::ReadError::Truncated { .. }) => {}
            Err(_) => {}
        }
    }
    Ok(out)
}

/// The runs of a list of recordings: consecutive files whose recorded config is the same
/// text are one run (a rotated recording); a file with another config starts a new run.
pub fn group_runs(paths: &[PathBuf]) -> Result<Vec<Vec<PathBuf>>, CampaignError> {
    let mut runs: Vec<(String, Vec<PathBuf>)> = Vec::new();
    for p in paths {
        let text = replay::recorded_config_text(p)?;
        match runs.last_mut() {
            Some((t, files)) if *t == text => files.push(p.clone()),
            _ => runs.push((text, vec![p.clone()])),
        }
    }
    Ok(runs.into_iter().map(|(_, f)| f).collect())
}

/// One run replayed: its per-cycle results and its operating points.
#[derive(Debug, Clone, Default)]
pub struct RunPoints {
    pub results: Vec<CycleResult>,
    pub points: Vec<OperatingPoint>,
}

/// Replays one run through the core with its recorded config: its per-cycle results and the
/// operating points the core finds in them (steady holds and the recorded operator marks, in
/// sequence order, as the live daemon found them).
pub fn replay_run(files: &[PathBuf]) -> Result<RunPoints, CampaignError> {
    let config = replay::replay_config(files, None, &[])?;
    let mut results = Vec::new();
    let summary = replay::replay(
        files,
        &config,
        &ReplayOptions::default(),
        |r| results.push(r.clone()),
        |_| {},
    )?;
    Ok(RunPoints {
        results,
        points: summary.points,
    })
}

/// The operating points of recordings: each run ([`group_runs`]) replayed through the core
/// ([`replay_run`]), in the order given.
pub fn points_from_recordings(paths: &[PathBuf]) -> Result<Vec<OperatingPoint>, CampaignError> {
    if paths.is_empty() {
        return Err(CampaignError::Input("no recording given".into()));
    }
    let mut points = Vec::new();
    for run in group_runs(paths)? {
        points.extend(replay_run(&run)?.points);
    }
    Ok(points)
}

/// Writes `bytes` to `path`, naming the file in the error.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), CampaignError> {
    std::fs::write(path, bytes).map_err(|e| CampaignError::io(path, e))
}

/// What `frictiond map` wrote.
#[derive(Debug, Clone, Default)]
pub struct MapOutput {
    pub map: map::FrictionMap,
    pub files: Vec<PathBuf>,
}

/// `frictiond map`: points from the recordings, binned, written as `map.csv` and pictures
/// (SVG and PNG) into `out`.
pub fn run_map(
    paths: &[PathBuf],
    spec: &map::MapSpec,
    out: &Path,
) -> Result<MapOutput, CampaignError> {
    let points = points_from_recordings(paths)?;
    map_to_dir(&points, spec, out)
}

/// The map of `points` written into `out` (created if needed).
pub fn map_to_dir(
    points: &[OperatingPoint],
    spec: &map::MapSpec,
    out: &Path,
) -> Result<MapOutput, CampaignError> {
    std::fs::create_dir_all(out).map_err(|e| CampaignError::io(out, e))?;
    let m = map::build_map(points, spec);
    let mut files = map::write_tables(&m.rows, out)?;
    for p in plot::map_pictures(&m.rows)? {
        files.extend(plot::write_picture(&p, out)?);
    }
    Ok(MapOutput { map: m, files })
}

/// The map tables of a breakdown: full, stage 0 and the further stages by name.
#[derive(Debug, Clone, Default)]
pub struct BreakdownInput {
    pub full: Vec<map::MapRow>,
    pub stage0: Vec<map::MapRow>,
    pub stages: Vec<(String, Vec<map::MapRow>)>,
    pub bearings_full: Vec<breakdown::BearingRow>,
    pub bearings_stage0: Vec<breakdown::BearingRow>,
}

/// Paths of the breakdown's inputs.
#[derive(Debug, Clone)]
pub struct BreakdownPaths {
    pub full: PathBuf,
    pub stage0: PathBuf,
    pub stages: Vec<(String, PathBuf)>,
    pub bearings_full: PathBuf,
    pub bearings_stage0: PathBuf,
}

impl BreakdownPaths {
    pub fn read(&self) -> Result<BreakdownInput, CampaignError> {
        Ok(BreakdownInput {
            full: map::read_csv(&self.full)?,
            stage0: map::read_csv(&self.stage0)?,
            stages: self
                .stages
                .iter()
                .map(|(n, p)| map::read_csv(p).map(|r| (n.clone(), r)))
                .collect::<Result<_, _>>()?,
            bearings_full: breakdown::read_bearings(&self.bearings_full)?,
            bearings_stage0: breakdown::read_bearings(&self.bearings_stage0)?,
        })
    }
}

/// What `frictiond breakdown` wrote.
#[derive(Debug, Clone, Default)]
pub struct BreakdownOutput {
    pub breakdown: breakdown::Breakdown,
    pub pictures: Vec<plot::Picture>,
    pub files: Vec<PathBuf>,
}

/// The breakdown computed and, with `out`, written as `breakdown.csv` and pictures.
pub fn run_breakdown(
    input: &BreakdownInput,
    out: Option<&Path>,
) -> Result<BreakdownOutput, CampaignError> {
    let b = breakdown::breakdown(
        &input.full,
        &input.stage0,
        &input.stages,
        &input.bearings_full,
        &input.bearings_stage0,
        &breakdown::MatchSpec::default(),
    );
    let pictures = plot::breakdown_pictures(&b)?;
    let mut files = Vec::new();
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).map_err(|e| CampaignError::io(dir, e))?;
        let csv = dir.join("breakdown.csv");
        write_file(&csv, breakdown::to_csv(&b).as_bytes())?;
        files.push(csv);
        for p in &pictures {
            files.extend(plot::write_picture(p, dir)?);
        }
    }
    Ok(BreakdownOutput {
        breakdown: b,
        pictures,
        files,
    })
}

/// `frictiond report`: the HTML report of the recordings (and the breakdown when its inputs
/// are given), and every picture in it (for `--pictures DIR`).
pub fn run_report(
    paths: &[PathBuf],
    spec: &map::MapSpec,
    breakdown_input: Option<&BreakdownInput>,
) -> Result<(String, Vec<plot::Picture>), CampaignError> {
    if paths.is_empty() {
        return Err(CampaignError::Input("no recording given".into()));
    }
    let mut scans = Vec::new();
    let mut runs = Vec::new();
    for files in group_runs(paths)? {
        let s = scan(&files)?;
        let r = replay_run(&files)?;
        scans.push(s);
        runs.push(r);
    }
    let points: Vec<OperatingPoint> = runs.iter().flat_map(|r| r.points.clone()).collect();
    let m = map::build_map(&points, spec);
    let map_pictures = plot::map_pictures(&m.rows)?;
    let b = breakdown_input
        .map(|i| run_breakdown(i, None))
        .transpose()?;
    let input = report::ReportInput {
        runs: scans
            .iter()
            .zip(&runs)
            .map(|(scan, points)| report::RunReport { scan, points })
            .collect(),
        map: &m.rows,
        map_skipped: &m.skipped,
        map_pictures: &map_pictures,
        breakdown: b.as_ref().map(|b| (&b.breakdown, b.pictures.as_slice())),
    };
    let (html, mut pictures) = report::html(&input)?;
    pictures.extend(map_pictures.iter().cloned());
    if let Some(b) = &b {
        pictures.extend(b.pictures.iter().cloned());
    }
    Ok((html, pictures))
}
