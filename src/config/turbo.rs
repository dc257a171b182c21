//! The config of a turbocharger bearing-friction bench: a file of its own with `[turbo]` (the
//! analysis, [`TurboSpec`]) and `[turbo_sim]` (the simulated bench, [`TurboSimParams`]). It
//! has no `[engine]`: the bench measures no crank angle, so none of the engine tables apply,
//! and the engine config stays as it is.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::core::turbo::{self, TurboSpec};
use crate::sim::turbo::{self as sim_turbo, TurboSimParams};

/// A turbo bench config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TurboConfig {
    pub turbo: TurboSpec,
    #[serde(default)]
    pub turbo_sim: TurboSimParams,
}

/// Whether a config text is a turbo bench config (it has a `[turbo]` table and no `[engine]`).
pub fn is_turbo_config(text: &str) -> bool {
    match text.parse::<toml::Table>() {
        Ok(t) => t.contains_key("turbo") && !t.contains_key("engine"),
        Err(_) => false,
    }
}

impl TurboConfig {
    /// Parses and checks a turbo bench config; the error lists every problem with its key.
    pub fn from_toml_str(text: &str, name: &str) -> Result<TurboConfig, String> {
        let c: TurboConfig = toml::from_str(text).map_err(|e| format!("{name}: {e}"))?;
        let mut problems: Vec<String> = turbo::validate(&c.turbo)
            .into_iter()
            .map(|(k, m)| format!("{name}: turbo.{k} {m}"))
            .collect();
        problems.extend(
            sim_turbo::validate(&c.turbo_sim)
                .into_iter()
                .map(|(k, m)| format!("{name}: turbo_sim.{k} {m}")),
        );
        if problems.is_empty() {
            Ok(c)
        } else {
            Err(problems.join("\n"))
        }
    }

    /// Reads, parses and checks a turbo bench config file.
    pub fn load(path: &Path) -> Result<TurboConfig, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
        Self::from_toml_str(&text, &path.display().to_string())
    }
}
