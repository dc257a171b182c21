//! The turbocharger bearing-friction bench at the edge: its recordings (MCAP) and its pictures.
//!
//! A bench recording is an MCAP file like an engine recording, with the same codec: every
//! sample is a `/raw/scalar` message whose `channel` indexes [`crate::core::turbo::CHANNELS`], and the
//! metadata record [`METADATA`] holds the bench config's TOML text in place of the engine
//! config (the bench has no crank angle, so `replay` refuses such a file and `frictiond turbo`
//! reads it). The analysis itself is the pure [`crate::core::turbo::analyze`].

use std::path::{Path, PathBuf};

use super::plot::{render, Lines, Picture, Series};
use super::CampaignError;
use crate::core::turbo::TurboPoint;
use crate::record::{Record, ScalarSample};
use crate::recording::{Item, Metadata, Reader, Recorder, RecorderOptions};

/// The metadata record that makes a recording a turbo bench recording; key `toml`.
pub use crate::recording::codec::TURBO_METADATA as METADATA;

/// Writes `samples` (time order) as the recording `path`, with the bench config's text.
/// Returns the files written: `path` alone unless the recording rotated.
pub fn write_recording(
    path: &Path,
    config_toml: &str,
    samples: &[ScalarSample],
) -> Result<Vec<PathBuf>, CampaignError> {
    let mut metadata = Metadata::default();
    metadata.insert(
        "frictiond",
        [("software_version", env!("CARGO_PKG_VERSION"))],
    );
    metadata.insert(METADATA, [("toml", config_toml)]);
    let mut rec = Recorder::create_at(path, &RecorderOptions::default(), &metadata)?;
    for (seq, s) in samples.iter().enumerate() {
        rec.write_raw(seq as u64, &Record::Scalar(*s))?;
    }
    Ok(rec.finish_as(path)?.1)
}

/// The samples of bench recordings, file after file, and the config text recorded in the
/// first. A file without [`METADATA`] (an engine recording) or with a damaged record is an
/// error that names it.
pub fn read_recordings(paths: &[PathBuf]) -> Result<(Vec<ScalarSample>, String), CampaignError> {
    let mut samples = Vec::new();
    let mut config = None;
    for path in paths {
        let mut bench = false;
        for item in Reader::open(path) {
            match item? {
                Item::Metadata { name, entries } if name == METADATA => {
                    bench = true;
                    if config.is_none() {
                        config = entries.get("toml").cloned();
                    }
                }
                Item::Metadata { name, .. } if name == "config" => {
                    return Err(CampaignError::Input(format!(
                        "{}: an engine recording, not a turbocharger bench recording",
                        path.display()
                    )))
                }
                Item::Raw {
                    record: Record::Scalar(s),
                    ..
                } => samples.push(s),
                _ => {}
            }
        }
        if !bench {
            return Err(CampaignError::Input(format!(
                "{}: no `{METADATA}` metadata record: not a turbocharger bench recording",
                path.display()
            )));
        }
    }
    Ok((samples, config.unwrap_or_default()))
}

/// The bench's pictures: friction power P_f and drag torque M_f over rotor speed, one line per
/// oil temperature (rounded to 1 C), error bars of the 95 % intervals.
pub fn pictures(points: &[TurboPoint]) -> Result<Vec<Picture>, CampaignError> {
    let mut temps: Vec<i64> = points
        .iter()
        .map(|p| p.oil_temperature_c.mean.round() as i64)
        .collect();
    temps.sort_unstable();
    temps.dedup();
    let series = |value: fn(&TurboPoint) -> (f64, f64)| -> Vec<Series> {
        temps
            .iter()
            .map(|t| {
                let mut pts: Vec<(f64, f64, f64)> = points
                    .iter()
                    .filter(|p| p.oil_temperature_c.mean.round() as i64 == *t)
                    .map(|p| {
                        let (v, ci) = value(p);
                        (p.speed_rpm.mean, v, ci)
                    })
                    .collect();
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                Series {
                    label: format!("oil inlet {t} °C"),
                    points: pts,
                    markers: true,
                }
            })
            .collect()
    };
    let power = Lines {
        title: "Turbocharger bearing friction power P_f = 2 π n M_f (error bars: 95 %)".into(),
        x_desc: "rotor speed (rpm)".into(),
        y_desc: "friction power P_f (W)".into(),
        series: series(|p| (p.friction_power_w.mean, p.friction_power_w.ci95)),
    };
    let torque = Lines {
        title: "Turbocharger bearing drag torque M_f (error bars: 95 %)".into(),
        x_desc: "rotor speed (rpm)".into(),
        y_desc: "drag torque M_f (N mm)".into(),
        series: series(|p| (p.drag_torque_nmm.mean, p.drag_torque_nmm.ci95)),
    };
    Ok(vec![
        render("turbo-friction-power", &power, (960, 640))?,
        render("turbo-drag-torque", &torque, (960, 640))?,
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recording_reads_back_its_samples_and_config() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bench.mcap");
        let samples: Vec<ScalarSample> = (0..1000)
            .map(|i| ScalarSample {
                t_ns: i * 10_000_000,
                channel: (i % 5) as u16,
                value: i as f64 * 0.5,
            })
            .collect();
        let files = write_recording(&path, "[turbo]\n", &samples).unwrap();
        assert_eq!(files, vec![path.clone()]);
        let (back, config) = read_recordings(std::slice::from_ref(&path)).unwrap();
        assert_eq!(back, samples);
        assert_eq!(config, "[turbo]\n");
    }

    #[test]
    fn a_recording_without_the_bench_metadata_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("other.mcap");
        let rec =
            Recorder::create_at(&path, &RecorderOptions::default(), &Metadata::default()).unwrap();
        rec.finish_as(&path).unwrap();
        let e = read_recordings(std::slice::from_ref(&path)).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("other.mcap") && text.contains(METADATA),
            "{text}"
        );
    }
}
