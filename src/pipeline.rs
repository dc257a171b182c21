//! One pipeline step, shared by every driver: a raw record gets its place in the sequence, goes
//! to the log, then into the core; what the core completes (results, processed traces,
//! operating points, notices) goes out in that order.
//!
//! **Architecture invariant:** "raw first" holds here and only here. The daemon, the simulated
//! in-process run and replay all push records through [`Pipeline`], so the log always holds a
//! record before anything the core derived from it, and the core consumes exactly the logged
//! order. The step does no I/O of its own: where things go is the driver's [`Outputs`].

use crate::core::{Core, Counters, Notice};
use crate::record::Record;
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};
use crate::sequencer::{Sequenced, Sequencer};

/// Where one driver's step hands what it produces. An error stops the step at once and is
/// returned by [`Pipeline::push`] or [`Pipeline::finish`].
pub trait Outputs {
    type Error;
    /// A raw record with its place, before the core sees it.
    fn raw(&mut self, record: &Sequenced) -> Result<(), Self::Error>;
    /// A cycle's result has left the core.
    fn result(&mut self, result: CycleResult) -> Result<(), Self::Error>;
    /// A processed trace (`record.trace_every_cycles`) has left the core.
    fn trace(&mut self, trace: ProcessedTrace) -> Result<(), Self::Error>;
    /// An operating point (a steady hold or an operator's mark, averaged) has left the core.
    fn point(&mut self, point: OperatingPoint) -> Result<(), Self::Error>;
    /// Something the driver should log once (an unknown CAN id, a CAN error state).
    fn notice(&mut self, notice: Notice);
}

/// The sequencer and the core of one run.
pub struct Pipeline {
    sequencer: Sequencer,
    core: Core,
    results: Vec<CycleResult>,
}

impl Pipeline {
    pub fn new(core: Core) -> Pipeline {
        Pipeline {
            sequencer: Sequencer::new(),
            core,
            results: Vec::new(),
        }
    }

    /// Gives `record` the next place and runs it through the step; returns its place.
    pub fn push<O: Outputs>(&mut self, record: Record, out: &mut O) -> Result<u64, O::Error> {
        let s = self.sequencer.assign(record);
        self.push_sequenced(&s, out)?;
        Ok(s.seq)
    }

    /// Runs a record that already has its place (a replayed one keeps its recorded place).
    pub fn push_sequenced<O: Outputs>(
        &mut self,
        record: &Sequenced,
        out: &mut O,
    ) -> Result<(), O::Error> {
        out.raw(record)?;
        self.core.push(&record.record, &mut self.results);
        self.drain(out)
    }

    /// Finishes the cycles that are complete at the end of the stream and hands them out.
    pub fn finish<O: Outputs>(&mut self, out: &mut O) -> Result<(), O::Error> {
        self.core.finish(&mut self.results);
        self.drain(out)
    }

    fn drain<O: Outputs>(&mut self, out: &mut O) -> Result<(), O::Error> {
        for r in self.results.drain(..) {
            out.result(r)?;
        }
        for t in self.core.drain_traces() {
            out.trace(t)?;
        }
        for p in self.core.drain_points() {
            out.point(p)?;
        }
        for n in self.core.drain_notices() {
            out.notice(n);
        }
        Ok(())
    }

    /// The core's counters so far.
    pub fn counters(&self) -> Counters {
        self.core.counters()
    }

    /// The place the next record will get: how many records the run has had.
    pub fn next_seq(&self) -> u64 {
        self.sequencer.next_seq()
    }
}
