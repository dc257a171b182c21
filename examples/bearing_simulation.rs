//! A stand-in for a journal-bearing simulation (an EHD or mobility-method code), for the
//! round trip of the bearing hand-off: it reads what `frictiond bearing-inputs` wrote and
//! answers with the bearing tables that `frictiond breakdown` reads.
//!
//! ```text
//! frictiond bearing-inputs full/*.mcap no_pistons/*.mcap --out inputs
//! cargo run --release --example bearing_simulation -- inputs/points.csv bearings
//! frictiond breakdown --bearings-full bearings/bearings-full.csv \
//!     --bearings-stage0 bearings/bearings-no_pistons.csv --full … --stage0 … --out breakdown
//! ```
//!
//! Its "simulation" is the simulated rig's own crankshaft-bearing friction model, taken at
//! each point's speed, mean peak cylinder pressure (none in a stage without pistons) and
//! main-bearing equivalent temperature,
//! with a stated expanded uncertainty of 5 %. A real code would read each point's pressure
//! curves (`pressure_file`) and the big-end temperature as well, and solve the bearings.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{bail, Context};
use frictiond::campaign::bearing_inputs::read_points;
use frictiond::sim::{SimParams, Stage};

/// The expanded (k = 2) uncertainty this "simulation" states, relative to its value.
const RELATIVE_U: f64 = 0.05;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [points, out] = args.as_slice() else {
        bail!("usage: bearing_simulation POINTS.csv OUTDIR");
    };
    let (points, out) = (PathBuf::from(points), PathBuf::from(out));
    let rows = read_points(&points)?;
    let model = SimParams::default();
    let mut tables: BTreeMap<String, String> = BTreeMap::new();
    for r in &rows {
        // A stage without pistons puts no gas force on the crank train, whatever the sensors
        // read (the crankcase pressure).
        let pistons = [Stage::Full, Stage::NoPistons, Stage::NoValvetrain]
            .into_iter()
            .find(|s| s.name() == r.stage)
            .is_none_or(|s| s.pistons());
        let load_bar = if pistons { r.pmax_bar } else { 0.0 };
        let fmep = model.bearing_fmep_bar(r.speed_rpm, load_bar, r.main_bearing_temperature_c);
        let table = tables.entry(r.stage.clone()).or_insert_with(|| {
            String::from(
                "# bearing friction per operating point (bearing_simulation): FMEP in bar, U expanded (k = 2)\n\
                 speed_rpm,pmax_bar,oil_temperature_c,main_bearing_temperature_c,fmep_bearing_bar,fmep_bearing_u_bar\n",
            )
        });
        writeln!(
            table,
            "{:.2},{:.3},{:.3},{:.3},{:.5},{:.5}",
            r.speed_rpm,
            r.pmax_bar,
            r.oil_supply_temperature_c,
            r.main_bearing_temperature_c,
            fmep,
            RELATIVE_U * fmep
        )?;
    }
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    for (stage, text) in &tables {
        let path = out.join(format!("bearings-{stage}.csv"));
        std::fs::write(&path, text).with_context(|| format!("{}: cannot write", path.display()))?;
        eprintln!("{}: {} point(s)", path.display(), text.lines().count() - 2);
    }
    Ok(())
}
