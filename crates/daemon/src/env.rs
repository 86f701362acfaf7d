//! The env ingest thread: owns the env subscriber and forwards every update to the RT
//! thread over a lock-free ring.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use iceoryx2::identifiers::UniquePublisherId;
use reblend_ipc::{self as ipc, EnvUpdate, Open, ServiceNames};
use reblend_sys::RtSetup;

use crate::service::Shared;

/// Owns the env subscriber and forwards every update to the RT thread. iceoryx2 0.10's
/// `receive()` allocates when a publisher connects (67 allocations for its first sample)
/// or leaves, so it must not run on the RT thread. Sleeps until a client's env-ready event
/// or `poll` (the fallback for clients that do not notify); never drops an update: when the
/// ring is full it waits for the RT thread to drain it. Sleeping instead of polling every
/// 100 µs matters to the RT thread's tail: a thread waking 10,000 times a second beside
/// it more than doubled cyclictest's p99 on this VM (BENCHMARKS.md). Each update's hop
/// here (client stamp → receipt \[ns\]) goes to `hops`, for the statistics thread's
/// `env_to_ingest.hgrm` (a sample, not an update, is dropped when that ring is full).
/// After handing updates to the ring it notifies the env-taken event.
pub fn ingest_thread(
    instance: &str,
    names: &ServiceNames,
    shared: Arc<Shared>,
    mut tx: rtrb::Producer<EnvUpdate>,
    mut hops: rtrb::Producer<u64>,
    poll: Duration,
) -> Result<(), String> {
    let _ = RtSetup::apply(None, false, None); // timer slack 1 ns: short, regular polls
    let node = ipc::node(&format!("reblendd-{instance}-env"))?;
    let service = ipc::env_service(&node, names, Open::OrCreate)?;
    let sub = service
        .subscriber_builder()
        .buffer_size(ipc::qos::ENV_BUFFER)
        .create()
        .map_err(|e| format!("env subscriber: {e:?}"))?;
    let wake = ipc::WakeListener::open(&node, &names.env_ready)?;
    let (taken, error) = ipc::TakenNotifier::open(&node, &names.env_taken);
    if let Some(e) = error {
        eprintln!("reblendd: clients waiting for their env updates to be taken will time out: {e}");
    }
    shared.ingest_ready.store(true, Ordering::SeqCst);
    let mut gaps = SeqGaps::default();
    while !shared.shutdown.load(Ordering::Relaxed) {
        let mut forwarded = false;
        loop {
            match sub.receive() {
                Ok(Some(sample)) => {
                    let mut u = *sample.payload();
                    // The hop a client's update takes to this thread (its stamp → here), for
                    // `env_to_ingest.hgrm`; a stamp not of this host's clock is left out.
                    let now = reblend_sys::monotonic_ns();
                    if u.stamp_ns > 0 && u.stamp_ns <= now {
                        let _ = hops.push(now - u.stamp_ns);
                    }
                    let lost = gaps.note(sample.origin(), u.seq);
                    if lost > 0 {
                        shared.env_dropped.fetch_add(lost, Ordering::Relaxed);
                    }
                    while let Err(rtrb::PushError::Full(back)) = tx.push(u) {
                        if shared.shutdown.load(Ordering::Relaxed) {
                            return Ok(());
                        }
                        u = back;
                        std::thread::sleep(poll.min(Duration::from_micros(100)));
                    }
                    forwarded = true;
                }
                Ok(None) => break,
                Err(e) => {
                    eprintln!("reblendd: env receive failed: {e:?}");
                    break;
                }
            }
        }
        // In the loop's ring now: it applies them at its next tick (lwr-sim in lockstep
        // waits for this before its next measurement, so the tick that measurement starts
        // applies them, as one a millisecond later would in real time).
        if forwarded {
            taken.notify();
        }
        // Until a client's wake-up event (clients that publish notify), at most `poll`.
        wake.wait(poll);
    }
    Ok(())
}

/// Finds updates lost before this thread read them. A publisher's subscriber buffer
/// overwrites its oldest update when full (iceoryx2's safe overflow: the newest state
/// matters more than an old one, and a publisher must never block on the daemon), so a
/// starved ingest thread loses updates silently; every client numbers its updates 0, 1, 2,
/// …, and a gap in a publisher's numbers is counted as dropped. A number that goes
/// backwards starts a new count (a client that restarted its numbering); a gap of a million
/// or more is not believed (a client sending arbitrary numbers). Limits: updates lost before
/// a publisher's first received one, or after its last, are not seen; a client that skips
/// numbers on purpose is counted as having lost them.
struct SeqGaps<K = UniquePublisherId> {
    next: std::collections::HashMap<K, u64>,
}

impl<K> Default for SeqGaps<K> {
    fn default() -> Self {
        Self { next: std::collections::HashMap::new() }
    }
}

impl<K: std::hash::Hash + Eq + Copy> SeqGaps<K> {
    /// Publishers remembered at most (departed ones are forgotten beyond it).
    const MAX: usize = 256;

    fn note(&mut self, publisher: K, seq: u64) -> u64 {
        if self.next.len() >= Self::MAX && !self.next.contains_key(&publisher) {
            // Forget one departed (or idle) publisher, not all of them.
            let evict = self.next.keys().next().copied();
            if let Some(k) = evict {
                self.next.remove(&k);
            }
        }
        let expected = self.next.insert(publisher, seq.wrapping_add(1));
        match expected {
            Some(e) if seq > e && seq - e < 1_000_000 => seq - e,
            _ => 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::SeqGaps;

    #[test]
    fn gaps_in_each_publishers_numbers_are_counted_once() {
        let mut g = SeqGaps::<u32>::default();
        let counts: Vec<u64> = [(1, 0), (1, 1), (2, 0), (1, 5), (2, 1), (1, 6), (2, 4)]
            .into_iter()
            .map(|(p, seq)| g.note(p, seq))
            .collect();
        assert_eq!(counts, [0, 0, 0, 3, 0, 0, 2]);
        // Backwards: a restarted numbering, nothing lost. An absurd jump is not believed.
        assert_eq!(g.note(1, 0), 0);
        assert_eq!(g.note(1, 5_000_000), 0);
        assert_eq!(g.note(1, 5_000_001), 0);
    }
}
