//! `bearing-inputs`: per operating point, the boundary conditions of a journal-bearing
//! simulation.

use std::path::{Path, PathBuf};

use crate::commands::campaign::campaign_failure;
use crate::failure::Failure;

pub fn bearing_inputs(recordings: &[PathBuf], sets: &[String], out: &Path) -> Result<(), Failure> {
    use frictiond::campaign::bearing_inputs as b;
    let inputs = b::bearing_inputs(recordings, sets).map_err(campaign_failure)?;
    let files = b::write_inputs(out, &inputs).map_err(campaign_failure)?;
    for i in &inputs {
        let c = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
        eprintln!(
            "point {} ({}, {}): {} rpm, {} valid cycles, supply {} C, main bearings {} C, big ends {} C, pmax {} bar",
            i.point.point,
            i.recording.display(),
            i.stage,
            c(i.point.speed_rpm.map(|m| m.mean)),
            i.curves.cycles,
            c(i.supply_c),
            c(i.main_bearing_c),
            c(i.big_end_c),
            c(i.curves.pmax_bar()),
        );
    }
    eprintln!(
        "bearing-inputs: {} point(s); wrote {} file(s) into {}",
        inputs.len(),
        files.len(),
        out.display()
    );
    Ok(())
}
