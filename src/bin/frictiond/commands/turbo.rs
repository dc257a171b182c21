//! `turbo-sim` and `turbo`: the turbocharger bearing-friction bench.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};
use frictiond::config::turbo::TurboConfig;

use crate::failure::{runtime, usage, Failure};

/// `frictiond turbo-sim`: the simulated bench into a recording, and its truth.
pub fn turbo_sim(config: &Path, out: &Path, truth: Option<&Path>) -> Result<(), Failure> {
    let c = TurboConfig::load(config).map_err(|e| usage(anyhow!(e)))?;
    let samples = c.turbo_sim.samples();
    let text = toml::to_string(&c).map_err(runtime)?;
    let files =
        frictiond::campaign::turbo::write_recording(out, &text, &samples).map_err(runtime)?;
    if let Some(path) = truth {
        let mut text = String::new();
        for h in c.turbo_sim.holds() {
            text.push_str(&serde_json::to_string(&h).map_err(runtime)?);
            text.push('\n');
        }
        std::fs::write(path, text)
            .with_context(|| format!("{}: cannot write", path.display()))
            .map_err(runtime)?;
    }
    eprintln!(
        "frictiond turbo-sim: {} samples, {} steps, {:.0} s into {}",
        samples.len(),
        c.turbo_sim.steps.len(),
        c.turbo_sim.duration_s(),
        files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

/// `frictiond turbo`: recordings → points → the P_f table.
pub fn turbo(
    files: &[PathBuf],
    config: Option<&Path>,
    table: &str,
    points: Option<&Path>,
    pictures: Option<&Path>,
) -> Result<(), Failure> {
    let (samples, recorded) = frictiond::campaign::turbo::read_recordings(files).map_err(usage)?;
    let c = match config {
        Some(path) => TurboConfig::load(path),
        None => TurboConfig::from_toml_str(
            &recorded,
            &format!("{} (recorded config)", files[0].display()),
        ),
    }
    .map_err(|e| usage(anyhow!(e)))?;
    let a = frictiond::core::turbo::analyze(&samples, &c.turbo);
    let csv = frictiond::core::turbo::table_csv(&a.points);
    if table == "-" {
        print!("{csv}");
    } else {
        std::fs::write(table, &csv)
            .with_context(|| format!("{table}: cannot write"))
            .map_err(runtime)?;
    }
    if let Some(path) = points {
        let mut text = String::new();
        for p in &a.points {
            text.push_str(&serde_json::to_string(p).map_err(runtime)?);
            text.push('\n');
        }
        std::fs::write(path, text)
            .with_context(|| format!("{}: cannot write", path.display()))
            .map_err(runtime)?;
    }
    if let Some(dir) = pictures {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))
            .map_err(runtime)?;
        let made = frictiond::campaign::turbo::pictures(&a.points).map_err(runtime)?;
        for p in &made {
            frictiond::campaign::plot::write_picture(p, dir).map_err(runtime)?;
        }
        eprintln!(
            "frictiond turbo: {} pictures into {}",
            2 * made.len(),
            dir.display()
        );
    }
    eprintln!(
        "frictiond turbo: {} samples, {} windows, {} points",
        samples.len(),
        a.windows.len(),
        a.points.len()
    );
    Ok(())
}
