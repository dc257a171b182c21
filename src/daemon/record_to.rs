//! Where and how a run records: the folder, the recorder's settings, the attachments; and the
//! logger it starts. The daemon and the in-process simulated run both record this way.

use std::path::PathBuf;

use crate::config::Config;
use crate::cpus::CpuSet;
use crate::recording::writer::{Recorder, RecorderOptions, RecordingError};
use crate::sinks::mcap_logger::Logger;

/// The media type of a DBC file attached to a recording.
pub const DBC_MEDIA_TYPE: &str = "application/x-dbc";

/// Where and how a live run records.
#[derive(Debug, Clone)]
pub struct RecordTo {
    pub dir: PathBuf,
    pub prefix: String,
    pub options: RecorderOptions,
    /// Items the logger queue holds before it overflows.
    pub queue_capacity: usize,
    /// Files attached to the recording (name, media type, content): the config file. The
    /// config's DBC files ([`Config::dbc`]) are attached as well, under their
    /// `can.dbc_files` names.
    pub attachments: Vec<(String, String, Vec<u8>)>,
}

impl RecordTo {
    /// Creates the recording (metadata, the attachments and the config's DBC files) and
    /// starts its logger thread, on `cpus` where given.
    pub fn start_logger(
        &self,
        config: &Config,
        cpus: Option<CpuSet>,
    ) -> Result<Logger, RecordingError> {
        let mut recorder = Recorder::create(
            &self.dir,
            &self.prefix,
            &self.options,
            &config.recording_metadata(),
        )?;
        for (name, media_type, data) in &self.attachments {
            recorder.attach(name, media_type, data)?;
        }
        // The DBC files travel with the recording, so that a replay decodes its CAN frames
        // with the same texts.
        for d in &config.dbc {
            if !self.attachments.iter().any(|a| a.0 == d.name) {
                recorder.attach(&d.name, DBC_MEDIA_TYPE, d.text.as_bytes())?;
            }
        }
        Ok(Logger::spawn(recorder, self.queue_capacity, cpus))
    }
}
