//! Where a live run's pipeline step goes: the MCAP logger, the observer, the CAN results
//! sender, and the notices kept for the summary.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Instant;

use super::record_to::RecordTo;
use super::{LatencyHistogram, Observer, ResultsOut};
use crate::config::Config;
use crate::core::Notice;
use crate::cpus::CpuSet;
use crate::pipeline::Outputs;
use crate::recording::writer::RecordingError;
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};
use crate::sequencer::Sequenced;
use crate::sinks::mcap_logger::Logger;

/// The notices a summary keeps; later ones are only logged.
const MAX_NOTICES: usize = 100;

/// What a live run's steps write to and keep: the logger, the CAN results sender, the
/// latency histogram, the notices for the summary and the number of cycles.
#[derive(Default)]
pub(crate) struct LiveState {
    pub logger: Option<Logger>,
    pub results_out: Option<ResultsOut>,
    pub latency: LatencyHistogram,
    pub notices: Vec<Notice>,
    pub cycles: u64,
}

impl LiveState {
    /// The state of a run that starts recording into `record`, if given, with its logger on
    /// `logger_cpus` where given.
    pub fn start(
        record: Option<&RecordTo>,
        config: &Config,
        logger_cpus: Option<CpuSet>,
    ) -> Result<LiveState, RecordingError> {
        Ok(LiveState {
            logger: record
                .map(|to| to.start_logger(config, logger_cpus))
                .transpose()?,
            ..LiveState::default()
        })
    }

    /// The outputs of one step. `arrived` is when the record being pushed arrived: the
    /// results it completes are timed from it. `None` (the simulated run, the cycles finished
    /// at the end) leaves them out of the latency.
    pub fn outputs<'a, O>(
        &'a mut self,
        observer: &'a mut O,
        arrived: Option<Instant>,
    ) -> LiveOutputs<'a, O> {
        LiveOutputs {
            state: self,
            observer,
            arrived,
        }
    }
}

/// The outputs of one live step.
pub(crate) struct LiveOutputs<'a, O> {
    state: &'a mut LiveState,
    observer: &'a mut O,
    arrived: Option<Instant>,
}

impl<O: Observer> Outputs for LiveOutputs<'_, O> {
    type Error = Infallible;

    fn raw(&mut self, record: &Sequenced) -> Result<(), Infallible> {
        self.observer.record(record);
        if let Some(l) = &self.state.logger {
            l.raw(record.clone());
        }
        Ok(())
    }

    fn result(&mut self, r: CycleResult) -> Result<(), Infallible> {
        let completed = match self.arrived {
            Some(t) => {
                self.state.latency.add(t.elapsed());
                t
            }
            None => Instant::now(),
        };
        self.state.cycles += 1;
        if let Some(l) = &self.state.logger {
            l.result(&r);
        }
        self.observer.result(&r, completed);
        // The sender takes the latest result from a watch channel: the core only swaps a
        // pointer, a slow or failing bus never holds it up.
        if let Some((tx, _)) = &self.state.results_out {
            tx.send_replace(Some(Arc::new(r)));
        }
        Ok(())
    }

    fn trace(&mut self, t: ProcessedTrace) -> Result<(), Infallible> {
        self.observer.trace(&t);
        if let Some(l) = &self.state.logger {
            l.trace(t);
        }
        Ok(())
    }

    fn point(&mut self, p: OperatingPoint) -> Result<(), Infallible> {
        self.observer.point(&p);
        if let Some(l) = &self.state.logger {
            l.point(&p);
        }
        Ok(())
    }

    fn notice(&mut self, n: Notice) {
        tracing::warn!("{n}");
        if self.state.notices.len() < MAX_NOTICES {
            self.state.notices.push(n);
        }
    }
}
