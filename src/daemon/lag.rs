//! Counting a slow client's losses when they happen, not when it next reads.
//!
//! Frames (and raw sweeps) reach clients through a broadcast ring of `capacity` slots.
//! A client that does not read learns of its losses only at its next read (tokio's
//! `Lagged(n)`), so a client that stopped reading showed no loss at all (8 counted while
//! 152 or more were lost). Each subscriber is therefore registered with its ring's
//! [`Ring`]: the sender, after each send, works out from how many messages the subscriber
//! has taken how many it has lost by now, and counts the new ones in the status's
//! `client_drops` at once. The subscriber's own `Lagged(n)` later counts only what the
//! sender did not.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};

/// A ring's senders' count and its subscribers. The lock is the sender's (the depth thread's
/// or the acquisition's) and a new subscription's, never a client's per-frame read: a
/// subscriber's position is atomics ([`LagState`]).
#[derive(Debug)]
pub struct Ring {
    capacity: u64,
    inner: Mutex<RingState>,
}

#[derive(Debug, Default)]
struct RingState {
    sent: u64,
    subscribers: Vec<Weak<LagState>>,
}

/// What a subscriber's task holds: its position, shared with the sender without a lock
/// (so a depth thread under `SCHED_FIFO` never waits on a client task).
#[derive(Debug, Default)]
pub struct LagState {
    start: u64,
    /// Messages received.
    received: AtomicU64,
    /// Messages it was told (Lagged) it lost.
    lagged: AtomicU64,
    /// Losses counted in the status so far (by the sender or at a Lagged): only ever
    /// raised, by `fetch_max`, so each loss is counted once whichever side sees it first.
    counted: AtomicU64,
}

impl LagState {
    /// Losses by the time `sent` messages went into a ring of `capacity`: those it was told
    /// of, and those beyond the ring it has not yet been told of.
    fn lost(&self, sent: u64, capacity: u64) -> u64 {
        let lagged = self.lagged.load(Ordering::Acquire);
        let received = self.received.load(Ordering::Acquire);
        let behind = sent.saturating_sub(self.start + received + lagged);
        lagged + behind.saturating_sub(capacity)
    }

    /// Raise the count to `lost`, adding to `drops` what was not counted yet.
    fn count(&self, lost: u64, drops: &AtomicU64) {
        let before = self.counted.fetch_max(lost, Ordering::AcqRel);
        if lost > before {
            drops.fetch_add(lost - before, Ordering::Relaxed);
        }
    }
}

impl Ring {
    pub fn new(capacity: usize) -> Ring {
        Ring {
            capacity: capacity as u64,
            inner: Mutex::new(RingState::default()),
        }
    }

    fn state(&self) -> std::sync::MutexGuard<'_, RingState> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Send through `send` and count, in `drops`, the losses it causes.
    pub fn send(&self, drops: &AtomicU64, send: impl FnOnce()) {
        let mut s = self.state();
        send();
        s.sent += 1;
        let sent = s.sent;
        s.subscribers.retain(|w| match w.upgrade() {
            Some(lag) => {
                lag.count(lag.lost(sent, self.capacity), drops);
                true
            }
            None => false,
        });
    }

    /// Subscribe through `subscribe` and register the subscriber; it stays registered while
    /// the returned handle lives.
    pub fn subscribe<R>(&self, subscribe: impl FnOnce() -> R) -> (R, Arc<LagState>) {
        let mut s = self.state();
        let r = subscribe();
        let lag = Arc::new(LagState {
            start: s.sent,
            ..LagState::default()
        });
        s.subscribers.push(Arc::downgrade(&lag));
        (r, lag)
    }
}

/// The subscriber received a message.
pub fn received(lag: &LagState) {
    lag.received.fetch_add(1, Ordering::AcqRel);
}

/// The subscriber was told it lost `n`: count in `drops` those the sender did not.
pub fn lagged(lag: &LagState, n: u64, drops: &AtomicU64) {
    let lagged = lag.lagged.fetch_add(n, Ordering::AcqRel) + n;
    lag.count(lagged, drops);
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::sync::broadcast;

    /// Against tokio's own ring: losses are counted as they happen, and the Lagged the
    /// subscriber reads later adds nothing; in all, exactly what it lost.
    #[test]
    fn losses_are_counted_when_they_happen_and_once() {
        let (tx, _) = broadcast::channel::<u64>(4);
        let ring = Ring::new(4);
        let drops = AtomicU64::new(0);
        let (mut rx, lag) = ring.subscribe(|| tx.subscribe());
        for k in 0..4 {
            ring.send(&drops, || {
                let _ = tx.send(k);
            });
        }
        assert_eq!(drops.load(Ordering::Relaxed), 0, "the ring holds four");
        for k in 4..10 {
            ring.send(&drops, || {
                let _ = tx.send(k);
            });
        }
        // Six more without a read: six lost, counted before the subscriber reads.
        assert_eq!(drops.load(Ordering::Relaxed), 6);
        match rx.try_recv() {
            Err(broadcast::error::TryRecvError::Lagged(n)) => lagged(&lag, n, &drops),
            other => panic!("{other:?}"),
        }
        assert_eq!(drops.load(Ordering::Relaxed), 6, "not counted twice");
        while rx.try_recv().is_ok() {
            received(&lag);
        }
        // Read up: the next sends lose nothing.
        for k in 10..13 {
            ring.send(&drops, || {
                let _ = tx.send(k);
            });
            received(&lag);
            assert_eq!(rx.try_recv().unwrap(), k);
        }
        assert_eq!(drops.load(Ordering::Relaxed), 6);
        // A subscriber gone is forgotten.
        drop(lag);
        ring.send(&drops, || {
            let _ = tx.send(13);
        });
        assert!(ring.state().subscribers.is_empty());
    }
}
