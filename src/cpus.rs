//! Which CPUs a live run's threads run on: a leaf below the logger, which pins itself, and the
//! daemon, which plans the placement.
//!
//! The MCAP logger compresses tens of MB/s in bursts. Where the scheduler lets it share a CPU
//! with the core thread, each burst evicts the core's cycle data from that CPU's cache and
//! moves the core to the other CPU, so a cycle's evaluation took twice its time on an idle
//! machine (the live bench: p50 395 us against a floor of 177 us, p99 1.2 ms). With the logger
//! on a CPU of its own and every other thread of the run on the rest, the evaluation keeps its
//! cache (p50 197 us, p99 395 us in the same bench).

use std::io;

/// A set of CPUs, as `sched_setaffinity` takes it.
#[derive(Clone, Copy)]
pub struct CpuSet(libc::cpu_set_t);

impl std::fmt::Debug for CpuSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_set().entries(self.cpus()).finish()
    }
}

impl PartialEq for CpuSet {
    fn eq(&self, other: &CpuSet) -> bool {
        self.cpus().eq(other.cpus())
    }
}

impl CpuSet {
    /// The set of the given CPUs.
    pub fn of(cpus: impl IntoIterator<Item = usize>) -> CpuSet {
        // SAFETY: cpu_set_t is a plain bit array; all zeros is the empty set.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        for cpu in cpus {
            if cpu < libc::CPU_SETSIZE as usize {
                // SAFETY: `cpu` is within the set's bits.
                unsafe { libc::CPU_SET(cpu, &mut set) };
            }
        }
        CpuSet(set)
    }

    /// The CPUs the calling thread may run on.
    pub fn of_this_thread() -> io::Result<CpuSet> {
        let mut set = CpuSet::of([]);
        // SAFETY: the pointer and size describe `set.0`; 0 is the calling thread.
        let rc = unsafe {
            libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set.0)
        };
        if rc != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(set)
    }

    /// Lets the calling thread run only on this set; threads it spawns afterwards inherit it.
    pub fn pin_this_thread(&self) -> io::Result<()> {
        // SAFETY: the pointer and size describe `self.0`; 0 is the calling thread.
        let rc =
            unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.0) };
        if rc != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(())
    }

    /// The CPUs of the set, lowest first.
    pub fn cpus(&self) -> impl Iterator<Item = usize> + '_ {
        // SAFETY: every `c` is within the set's bits.
        (0..libc::CPU_SETSIZE as usize).filter(|&c| unsafe { libc::CPU_ISSET(c, &self.0) })
    }
}

/// Where a live run's threads run: the logger on one CPU of its own, every other thread of the
/// run (the core, the shared-memory and CAN threads) on the rest. With one CPU allowed there
/// is nothing to place.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    pub logger: CpuSet,
    pub others: CpuSet,
}

impl Placement {
    /// The placement within `allowed` (the CPUs the process was given, by systemd's
    /// `CPUAffinity=` or `taskset`): the logger on the lowest of them, the run on the others.
    pub fn within(allowed: &CpuSet) -> Option<Placement> {
        let mut cpus = allowed.cpus();
        let logger = cpus.next()?;
        let others = CpuSet::of(cpus);
        others.cpus().next()?;
        Some(Placement {
            logger: CpuSet::of([logger]),
            others,
        })
    }
}

/// Puts the calling thread back on the CPUs it had when dropped.
#[derive(Debug)]
pub struct Restore(CpuSet);

impl Restore {
    /// Pins the calling thread to `set`, remembering the CPUs it had.
    pub fn pin(set: &CpuSet) -> io::Result<Restore> {
        let before = CpuSet::of_this_thread()?;
        set.pin_this_thread()?;
        Ok(Restore(before))
    }
}

impl Drop for Restore {
    fn drop(&mut self) {
        // A thread that cannot widen its own set back has nothing better to do than keep it.
        let _ = self.0.pin_this_thread();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_logger_takes_the_lowest_cpu_and_the_run_the_rest() {
        let p = Placement::within(&CpuSet::of([0, 1])).unwrap();
        assert_eq!(p.logger, CpuSet::of([0]));
        assert_eq!(p.others, CpuSet::of([1]));
        let p = Placement::within(&CpuSet::of([2, 5, 7])).unwrap();
        assert_eq!(p.logger, CpuSet::of([2]));
        assert_eq!(p.others, CpuSet::of([5, 7]));
    }

    #[test]
    fn one_cpu_places_nothing() {
        assert_eq!(Placement::within(&CpuSet::of([3])), None);
        assert_eq!(Placement::within(&CpuSet::of([])), None);
    }

    #[test]
    fn a_pin_is_undone_when_dropped() {
        let before = CpuSet::of_this_thread().unwrap();
        let first = CpuSet::of([before.cpus().next().unwrap()]);
        std::thread::scope(|s| {
            s.spawn(|| {
                let restore = Restore::pin(&first).unwrap();
                assert_eq!(CpuSet::of_this_thread().unwrap(), first);
                drop(restore);
                assert_eq!(CpuSet::of_this_thread().unwrap(), before);
            });
        });
    }
}
