//! The shutdown signal of a live run, passed in as a parameter (as in mini-redis) so that
//! tests drive it the same way SIGTERM and SIGINT do.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use tokio::sync::watch;

/// A cloneable shutdown signal: threads poll [`Shutdown::is_triggered`], async tasks await
/// [`Shutdown::wait`].
#[derive(Clone, Debug)]
pub struct Shutdown {
    flag: Arc<AtomicBool>,
    tx: Arc<watch::Sender<bool>>,
}

impl Default for Shutdown {
    fn default() -> Self {
        Shutdown::new()
    }
}

impl Shutdown {
    pub fn new() -> Shutdown {
        Shutdown {
            flag: Arc::new(AtomicBool::new(false)),
            tx: Arc::new(watch::channel(false).0),
        }
    }

    /// Asks everything that holds a clone to stop. Safe to call from any thread, repeatedly.
    pub fn trigger(&self) {
        self.flag.store(true, Ordering::SeqCst);
        self.tx.send_replace(true);
    }

    pub fn is_triggered(&self) -> bool {
        self.flag.load(Ordering::SeqCst)
    }

    /// Resolves once the signal is triggered (at once if it already is).
    pub async fn wait(&self) {
        let mut rx = self.tx.subscribe();
        // `wait_for` checks the current value first; an error means the sender is gone,
        // which cannot happen while `self` holds it.
        let _ = rx.wait_for(|&stop| stop).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wakes_waiters_and_pollers() {
        let s = Shutdown::new();
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let waiter = {
            let s = s.clone();
            rt.spawn(async move { s.wait().await })
        };
        assert!(!s.is_triggered());
        s.clone().trigger();
        assert!(s.is_triggered());
        rt.block_on(waiter).unwrap();
        // A waiter that comes after the trigger returns at once.
        rt.block_on(s.wait());
    }
}
