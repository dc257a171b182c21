//! The single merge point of the live sources.
//!
//! **Architecture invariant:** every raw record of a live run passes one [`Sequencer`], which
//! gives it its place in one sequence. The logger writes the records in that order and the
//! core consumes exactly that order, so a replay of the log reproduces the live results bit
//! for bit.

use crate::record::Record;

/// A record with its place in the sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequenced {
    pub seq: u64,
    pub record: Record,
}

/// Assigns consecutive sequence numbers, starting at 0.
#[derive(Debug, Default)]
pub struct Sequencer {
    next: u64,
}

impl Sequencer {
    pub fn new() -> Self {
        Sequencer::default()
    }

    /// Continues a sequence (a new recording file of the same run, a resumed replay).
    pub fn starting_at(seq: u64) -> Self {
        Sequencer { next: seq }
    }

    /// Gives `record` the next place.
    pub fn assign(&mut self, record: Record) -> Sequenced {
        let seq = self.next;
        self.next += 1;
        Sequenced { seq, record }
    }

    /// The place the next record will get.
    pub fn next_seq(&self) -> u64 {
        self.next
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::{OperatorEvent, Record};

    #[test]
    fn consecutive_places() {
        let mut s = Sequencer::starting_at(7);
        let ev = |k: &str| {
            Record::Event(OperatorEvent {
                t_ns: 0,
                kind: k.into(),
                text: String::new(),
            })
        };
        assert_eq!(s.assign(ev("a")).seq, 7);
        let b = s.assign(ev("b"));
        assert_eq!(b.seq, 8);
        assert_eq!(b.record, ev("b"));
        assert_eq!(s.next_seq(), 9);
    }
}
