//! Where a live run's pipeline step goes: the MCAP logger, the observer, the CAN results
//! sender, and the notices kept for the summary.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Instant;

use super::{LatencyHistogram, Observer, ResultsOut};
use crate::core::Notice;
use crate::pipeline::Outputs;
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};
use crate::sequencer::Sequenced;
use crate::sinks::mcap_logger::Logger;

/// The notices a summary keeps; later ones are only logged.
const MAX_NOTICES: usize = 100;

/// The outputs of one live step. `completed` is when the record being pushed arrived; the
/// results it completes are timed from it.
pub(crate) struct LiveOutputs<'a, O> {
    pub logger: Option<&'a Logger>,
    pub observer: &'a mut O,
    pub results_out: Option<&'a ResultsOut>,
    pub latency: Option<&'a mut LatencyHistogram>,
    pub notices: &'a mut Vec<Notice>,
    pub cycles: &'a mut u64,
    pub completed: Instant,
}

impl<O: Observer> Outputs for LiveOutputs<'_, O> {
    type Error = Infallible;

    fn raw(&mut self, record: &Sequenced) -> Result<(), Infallible> {
        self.observer.record(record);
        if let Some(l) = self.logger {
            l.raw(record.clone());
        }
        Ok(())
    }

    fn result(&mut self, r: CycleResult) -> Result<(), Infallible> {
        if let Some(h) = self.latency.as_deref_mut() {
            h.add(self.completed.elapsed());
        }
        *self.cycles += 1;
        if let Some(l) = self.logger {
            l.result(&r);
        }
        self.observer.result(&r, self.completed);
        // The sender takes the latest result from a watch channel: the core only swaps a
        // pointer, a slow or failing bus never holds it up.
        if let Some((tx, _)) = self.results_out {
            tx.send_replace(Some(Arc::new(r)));
        }
        Ok(())
    }

    fn trace(&mut self, t: ProcessedTrace) -> Result<(), Infallible> {
        self.observer.trace(&t);
        if let Some(l) = self.logger {
            l.trace(t);
        }
        Ok(())
    }

    fn point(&mut self, p: OperatingPoint) -> Result<(), Infallible> {
        self.observer.point(&p);
        if let Some(l) = self.logger {
            l.point(&p);
        }
        Ok(())
    }

    fn notice(&mut self, n: Notice) {
        tracing::warn!("{n}");
        if self.notices.len() < MAX_NOTICES {
            self.notices.push(n);
        }
    }
}

/// The value of a step that cannot fail.
pub(crate) fn infallible<T>(r: Result<T, Infallible>) -> T {
    match r {
        Ok(v) => v,
        Err(never) => match never {},
    }
}
