//! `map`, `breakdown` and `report`: the friction campaign from recordings.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};

use crate::args::{BreakdownArgs, MapArgs, OptionalBreakdownArgs};
use crate::failure::{runtime, usage, Failure};

/// A campaign error with its exit code: bad input files are 2, the rest 1.
pub fn campaign_failure(e: frictiond::campaign::CampaignError) -> Failure {
    use frictiond::campaign::CampaignError as E;
    match e {
        E::Table { .. }
        | E::Input(_)
        | E::Replay(
            frictiond::replay::ReplayError::NoConfig { .. }
            | frictiond::replay::ReplayError::TurboRecording { .. },
        ) => usage(e),
        e => runtime(e),
    }
}

pub fn campaign_map(recordings: &[PathBuf], out: &Path, bins: &MapArgs) -> Result<(), Failure> {
    let o =
        frictiond::campaign::run_map(recordings, &bins.spec(), out).map_err(campaign_failure)?;
    for s in &o.map.skipped {
        eprintln!("note: left out: {s}");
    }
    eprintln!(
        "map: {} bin(s) from {} recording(s); wrote {} file(s) into {}",
        o.map.rows.len(),
        recordings.len(),
        o.files.len(),
        out.display()
    );
    Ok(())
}

pub fn stage_paths(stages: &[String]) -> Result<Vec<(String, PathBuf)>, Failure> {
    stages
        .iter()
        .map(|s| match s.split_once('=') {
            Some((n, p)) if !n.is_empty() && !p.is_empty() => Ok((n.to_string(), PathBuf::from(p))),
            _ => Err(usage(anyhow!("--stage {s}: expected NAME=MAP.csv"))),
        })
        .collect()
}

pub fn campaign_breakdown(a: &BreakdownArgs, out: &Path) -> Result<(), Failure> {
    let paths = frictiond::campaign::BreakdownPaths {
        full: a.full.clone(),
        stage0: a.stage0.clone(),
        stages: stage_paths(&a.stages)?,
        bearings_full: a.bearings_full.clone(),
        bearings_stage0: a.bearings_stage0.clone(),
    };
    let input = paths.read().map_err(campaign_failure)?;
    let o = frictiond::campaign::run_breakdown(&input, Some(out)).map_err(campaign_failure)?;
    for s in &o.breakdown.unmatched {
        eprintln!("note: not split: {s}");
    }
    eprintln!(
        "breakdown: {} point(s); wrote {} file(s) into {}",
        o.breakdown.rows.len(),
        o.files.len(),
        out.display()
    );
    Ok(())
}

pub fn campaign_report(
    recordings: &[PathBuf],
    out: &Path,
    pictures: Option<&Path>,
    bins: &MapArgs,
    b: &OptionalBreakdownArgs,
) -> Result<(), Failure> {
    let given = [
        b.full.is_some(),
        b.stage0.is_some(),
        b.bearings_full.is_some(),
        b.bearings_stage0.is_some(),
    ];
    let input = match (&b.full, &b.stage0, &b.bearings_full, &b.bearings_stage0) {
        (Some(full), Some(stage0), Some(bf), Some(b0)) => Some(
            frictiond::campaign::BreakdownPaths {
                full: full.clone(),
                stage0: stage0.clone(),
                stages: stage_paths(&b.stages)?,
                bearings_full: bf.clone(),
                bearings_stage0: b0.clone(),
            }
            .read()
            .map_err(campaign_failure)?,
        ),
        _ if given.iter().any(|g| *g) => {
            return Err(usage(anyhow!(
                "the breakdown needs all of --full, --stage0, --bearings-full and --bearings-stage0"
            )))
        }
        _ => None,
    };
    let (html, pics) = frictiond::campaign::run_report(recordings, &bins.spec(), input.as_ref())
        .map_err(campaign_failure)?;
    if let Some(dir) = pictures {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))
            .map_err(runtime)?;
        for p in &pics {
            frictiond::campaign::plot::write_picture(p, dir).map_err(runtime)?;
        }
    }
    std::fs::write(out, &html)
        .with_context(|| format!("{}: cannot write the report", out.display()))
        .map_err(runtime)?;
    eprintln!("report: {} ({} kB)", out.display(), html.len() / 1024);
    Ok(())
}
