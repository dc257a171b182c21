//! `validate`: checks a config (or a turbo bench config) and prints what it describes.

use anyhow::anyhow;
use frictiond::config::turbo::TurboConfig;
use frictiond::config::Config;

use crate::args::ConfigArgs;
use crate::failure::{usage, Failure};

pub fn validate(cfg: &ConfigArgs) -> Result<(), Failure> {
    let text = std::fs::read_to_string(&cfg.config).unwrap_or_default();
    if frictiond::config::turbo::is_turbo_config(&text) {
        if !cfg.sets.is_empty() {
            return Err(usage(anyhow!(
                "{}: --set does not apply to a turbo bench config",
                cfg.config.display()
            )));
        }
        let t = TurboConfig::from_toml_str(&text, &cfg.config.display().to_string())
            .map_err(|e| usage(anyhow!(e)))?;
        println!(
            "{}: valid turbo bench config ({} speed steps, {:.0} s)",
            cfg.config.display(),
            t.turbo_sim.steps.len(),
            t.turbo_sim.duration_s()
        );
        return Ok(());
    }
    let config = Config::load(&cfg.config, &cfg.sets).map_err(usage)?;
    let e = &config.core.engine;
    println!(
        "{}: valid ({} cylinders, {:.1} cm3 each, {:.3} l total, {} channels, {} edges/rev)",
        cfg.config.display(),
        e.cylinders,
        e.geometry.displacement_m3() * 1e6,
        e.displacement_total_m3() * 1e3,
        config.core.channels.len(),
        config.core.encoder.edges_per_rev
    );
    if let Some(map) = &config.core.signal_map {
        println!(
            "  can: {} signal(s) mapped from {} DBC file(s)",
            map.mapped_signals(),
            config.dbc.len()
        );
    }
    Ok(())
}
