//! `[bearings]`: which channels `bearing-inputs` hands a journal-bearing simulation, and how
//! it forms the bearings' equivalent temperatures from them.

use crate::core::spec::{Channel, ChannelKind};

use super::raw::RawBearings;
use super::Problems;

/// The checked `[bearings]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct BearingSpec {
    /// The oil supply's temperature channel; `None` when the config names none.
    pub supply_temperature: Option<String>,
    /// The main-bearing shells' temperature channels.
    pub shell_temperatures: Vec<String>,
    /// Weight `w` of the shells in the main bearings' equivalent temperature
    /// `T_main = (1 - w) T_supply + w mean(T_shell)`.
    pub shell_weight: f64,
    /// The big-end bearings' temperature above the main bearings' equivalent one (K).
    pub big_end_offset_k: f64,
}

impl BearingSpec {
    /// The main bearings' equivalent temperature (C) from the supply and the shells' mean;
    /// without shell readings, the supply's.
    pub fn main_bearing_c(&self, supply_c: f64, shells_c: &[f64]) -> f64 {
        if shells_c.is_empty() {
            return supply_c;
        }
        let shell = shells_c.iter().sum::<f64>() / shells_c.len() as f64;
        (1.0 - self.shell_weight) * supply_c + self.shell_weight * shell
    }
}

/// Checks `[bearings]` against the channels: every name a temperature channel, the weight
/// within 0 to 1.
pub(super) fn compile_bearings(
    raw: &RawBearings,
    channels: &[Channel],
    p: &mut Problems,
) -> BearingSpec {
    let check = |key: String, name: &str, p: &mut Problems| match channels
        .iter()
        .find(|c| c.name == name)
    {
        Some(c) if c.kind == ChannelKind::Temperature => {}
        Some(_) => p.push(key, format!("= {name:?}: not a temperature channel")),
        None => p.push(
            key,
            format!("= {name:?}: no channel of that name in [[channels]]"),
        ),
    };
    if let Some(name) = &raw.supply_temperature {
        check("bearings.supply_temperature".into(), name, p);
    }
    for (i, name) in raw.shell_temperatures.iter().enumerate() {
        check(format!("bearings.shell_temperatures[{i}]"), name, p);
    }
    if !(0.0..=1.0).contains(&raw.shell_weight) {
        p.push(
            "bearings.shell_weight",
            format!("= {}: must lie within 0 to 1", raw.shell_weight),
        );
    }
    if !(raw.big_end_offset_k.is_finite() && raw.big_end_offset_k.abs() <= 100.0) {
        p.push(
            "bearings.big_end_offset_k",
            format!("= {}: must lie within -100 to 100 K", raw.big_end_offset_k),
        );
    }
    BearingSpec {
        supply_temperature: raw.supply_temperature.clone(),
        shell_temperatures: raw.shell_temperatures.clone(),
        shell_weight: raw.shell_weight,
        big_end_offset_k: raw.big_end_offset_k,
    }
}
