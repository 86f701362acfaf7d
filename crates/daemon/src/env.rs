//! The env ingest thread: owns the env subscriber and forwards every update to the RT
//! thread over a lock-free ring.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use std::sync::Mutex;

use reblend_ipc::{self as ipc, EnvAccount, EnvUpdate, Open, RejectReason, ServiceNames};
use reblend_maths::model::StateBounds;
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
    let mut jumps_logged = 0u32;
    // Updates handed to the RT thread since start: its `env_received` once it took them.
    let mut total = 0u64;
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
                    let publisher = sample.origin().value();
                    let gap = gaps.note(publisher, u.seq, now);
                    match gap {
                        Gap::Dropped(lost) => {
                            shared.env_dropped.fetch_add(lost, Ordering::Relaxed);
                        }
                        Gap::Jump(n) if jumps_logged < 16 => {
                            jumps_logged += 1;
                            eprintln!(
                                "reblendd: an env publisher jumped its update numbers by {n} (more than its buffer could have lost): counted as a jump, not as dropped"
                            );
                        }
                        _ => {}
                    }
                    let (verdict, model_dim) = {
                        let rules = RULES.lock().unwrap_or_else(|e| e.into_inner());
                        let dim = if let Rules::Model { dim, .. } = &*rules { *dim } else { 0 };
                        (rules.judge(&u), dim)
                    };
                    while let Err(rtrb::PushError::Full(back)) = tx.push(u) {
                        if shared.shutdown.load(Ordering::Relaxed) {
                            return Ok(());
                        }
                        u = back;
                        std::thread::sleep(poll.min(Duration::from_micros(100)));
                    }
                    // In the loop's ring: the client's account says so only now.
                    total += 1;
                    note_account(publisher, u.seq, Noted { verdict, gap, model_dim, forwarded: total });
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

/// The most updates a second one publisher is believed to send (the CLI's `--rate`
/// allows up to 100 kHz): with [`qos::ENV_BUFFER`](ipc::qos::ENV_BUFFER), what bounds the
/// updates its subscriber buffer can have overwritten since its last update was read.
const MAX_PUBLISH_HZ: u64 = 100_000;

/// Finds updates lost before this thread read them. A publisher's subscriber buffer
/// overwrites its oldest update when full (iceoryx2's safe overflow: the newest state
/// matters more than an old one, and a publisher must never block on the daemon), so a
/// starved ingest thread loses updates silently; every client numbers its updates 0, 1, 2,
/// …, and a gap in a publisher's numbers is counted as dropped. A number that goes
/// backwards starts a new count (a client that restarted its numbering). A gap larger than
/// the buffer could have overwritten — its size plus what the publisher could have sent at
/// [`MAX_PUBLISH_HZ`] since its last update was read here (this thread's clock, which a
/// client cannot forge) — is not a loss but a jump in the client's numbers: it is counted
/// apart, as that publisher's jump, and not as dropped (a client jumping its numbers
/// made 787 M "dropped unread" in 4 s, and every other client's `reblend state` then
/// failed). Limits: updates lost before a publisher's first received one, or after its
/// last, are not seen; a client that skips numbers on purpose, by less than the bound, is
/// counted as having lost them.
struct SeqGaps<K = u128> {
    next: std::collections::HashMap<K, Next>,
}

/// A publisher's expected next number and when its last update was read \[ns\].
#[derive(Debug, Clone, Copy)]
struct Next {
    seq: u64,
    at_ns: u64,
}

/// What a gap in one publisher's numbers was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Gap {
    /// None: the number expected, the first from this publisher, or one going backwards.
    None,
    /// This many updates lost unread.
    Dropped(u64),
    /// A jump larger than the buffer could have overwritten: not counted as dropped.
    Jump(u64),
}

impl<K> Default for SeqGaps<K> {
    fn default() -> Self {
        Self { next: std::collections::HashMap::new() }
    }
}

impl<K: std::hash::Hash + Eq + Copy> SeqGaps<K> {
    /// Publishers remembered at most (departed ones are forgotten beyond it).
    const MAX: usize = 256;

    /// Notes `publisher`'s update `seq`, read at `now_ns`.
    fn note(&mut self, publisher: K, seq: u64, now_ns: u64) -> Gap {
        if self.next.len() >= Self::MAX && !self.next.contains_key(&publisher) {
            // Forget one departed (or idle) publisher, not all of them.
            let evict = self.next.keys().next().copied();
            if let Some(k) = evict {
                self.next.remove(&k);
            }
        }
        let expected = self.next.insert(publisher, Next { seq: seq.wrapping_add(1), at_ns: now_ns });
        match expected {
            Some(e) if seq > e.seq => {
                let gap = seq - e.seq;
                let since_ns = now_ns.saturating_sub(e.at_ns);
                let could = ipc::qos::ENV_BUFFER as u64 + since_ns.saturating_mul(MAX_PUBLISH_HZ) / 1_000_000_000;
                if gap <= could { Gap::Dropped(gap) } else { Gap::Jump(gap) }
            }
            _ => Gap::None,
        }
    }
}

/// What happens to an update, judged by the env thread with the rules the RT thread
/// applies (`reblend_rt::Controller`'s env phase), for that client's own account.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Verdict {
    /// Nothing received yet.
    #[default]
    None,
    /// Valid: applied, or superseded by a newer valid update in the same tick.
    Valid,
    /// Rejected, for this reason.
    Rejected(RejectReason),
    /// Received while the model was being swapped: which model judged it is not known.
    Unknown,
}

/// The model whose rules judge updates, as the command thread last swapped it in.
#[derive(Debug, Clone, Default)]
pub enum Rules {
    /// Not known yet (before the model given at start is in), or during a model swap.
    #[default]
    Unknown,
    /// No model: every update is rejected.
    NoModel,
    /// A model with this state dimension and these bounds.
    Model {
        /// The model's state dimension.
        dim: usize,
        /// Its accepted states.
        bounds: StateBounds,
    },
}

impl Rules {
    /// The verdict on `u`: the RT thread's own checks ([`reblend_rt::env_rejection`]). The
    /// RT thread stays the one that applies or rejects; this is only what the client is told
    /// about its own update.
    pub fn judge(&self, u: &EnvUpdate) -> Verdict {
        let reason = match self {
            Rules::Unknown if u.schema == ipc::SCHEMA => return Verdict::Unknown,
            Rules::Unknown | Rules::NoModel => reblend_rt::env_rejection(u, None),
            Rules::Model { dim, bounds } => reblend_rt::env_rejection(u, Some((*dim, bounds))),
        };
        reason.map_or(Verdict::Valid, Verdict::Rejected)
    }
}

static RULES: Mutex<Rules> = Mutex::new(Rules::Unknown);

/// Sets the rules updates are judged by (the command thread, around each model swap: the
/// daemon runs one instance per process, so this is process-wide).
pub fn set_rules(rules: Rules) {
    swap_rules(rules);
}

/// [`set_rules`], returning the rules it replaced.
pub fn swap_rules(rules: Rules) -> Rules {
    std::mem::replace(&mut *RULES.lock().unwrap_or_else(|e| e.into_inner()), rules)
}

/// What the daemon did with one publisher's updates: that client's own result, whatever
/// other clients send (the telemetry's counters are the whole daemon's). `reblend state`
/// and the clients' `state` read it (its text line, [`EnvAccount::to_line`]).
pub type Account = EnvAccount;

/// Counts one update of the publisher into its account.
fn note(a: &mut Account, seq: u64, n: Noted) {
    let Noted { verdict, gap, model_dim, forwarded } = n;
    a.received += 1;
    a.last_seq = seq;
    a.model_dim = model_dim;
    a.forwarded = forwarded;
    a.last = match verdict {
        Verdict::None => "none",
        Verdict::Valid => "valid",
        Verdict::Rejected(_) => "rejected",
        Verdict::Unknown => "unknown",
    };
    match verdict {
        Verdict::Valid => a.valid += 1,
        Verdict::Rejected(r) => {
            a.rejected += 1;
            a.last_reject = Some(r);
        }
        Verdict::Unknown | Verdict::None => a.unknown += 1,
    }
    match gap {
        Gap::Dropped(n) => a.dropped += n,
        Gap::Jump(_) => a.jumps += 1,
        Gap::None => {}
    }
}

/// Every publisher's account, by its iceoryx2 id (at most `SeqGaps::MAX`, the oldest
/// forgotten first).
static ACCOUNTS: Mutex<Vec<(u128, Account)>> = Mutex::new(Vec::new());

/// What the env thread found about one update.
#[derive(Debug, Clone, Copy)]
struct Noted {
    verdict: Verdict,
    gap: Gap,
    model_dim: usize,
    /// Updates handed to the RT thread since start, this one included.
    forwarded: u64,
}

fn note_account(publisher: u128, seq: u64, n: Noted) {
    let mut all = ACCOUNTS.lock().unwrap_or_else(|e| e.into_inner());
    let i = match all.iter().position(|(p, _)| *p == publisher) {
        Some(i) => i,
        None => {
            if all.len() >= SeqGaps::<u128>::MAX {
                all.remove(0);
            }
            all.push((publisher, Account::default()));
            all.len() - 1
        }
    };
    note(&mut all[i].1, seq, n);
}

/// The account of the publisher whose iceoryx2 id is `publisher` (all zero if it sent
/// nothing yet).
pub fn account(publisher: u128) -> Account {
    let all = ACCOUNTS.lock().unwrap_or_else(|e| e.into_inner());
    all.iter().find(|(p, _)| *p == publisher).map_or_else(Account::default, |(_, a)| *a)
}

#[cfg(test)]
mod tests {
    use super::{Account, Gap, Noted, Rules, SeqGaps, Verdict, note};
    use reblend_ipc::{EnvUpdate, RejectReason};
    use reblend_maths::model::StateBounds;

    const MS: u64 = 1_000_000;

    #[test]
    fn gaps_in_each_publishers_numbers_are_counted_once() {
        let mut g = SeqGaps::<u32>::default();
        let counts: Vec<Gap> = [(1, 0), (1, 1), (2, 0), (1, 5), (2, 1), (1, 6), (2, 4)]
            .into_iter()
            .map(|(p, seq)| g.note(p, seq, MS))
            .collect();
        use Gap::{Dropped, None};
        assert_eq!(counts, [None, None, None, Dropped(3), None, None, Dropped(2)]);
        // Backwards: a restarted numbering, nothing lost.
        assert_eq!(g.note(1, 0, MS), None);
    }

    /// A forged jump made 787 M "dropped" in 4 s: a gap beyond what the buffer could have
    /// overwritten since the publisher's last update was read is a jump, not a loss; one
    /// within it (a starved ingest thread) is still a loss.
    #[test]
    fn a_jump_beyond_what_the_buffer_could_have_lost_is_not_counted_as_dropped() {
        let mut g = SeqGaps::<u32>::default();
        assert_eq!(g.note(1, 0, MS), Gap::None);
        assert_eq!(g.note(1, 1 + 1024, MS), Gap::Dropped(1024), "the whole buffer overwritten");
        assert_eq!(g.note(1, 999_999, MS), Gap::Jump(999_999 - 1026));
        assert_eq!(g.note(1, 1_000_000, MS), Gap::None);
        // 200 ms stalled: up to 1024 + 20,000 updates at 100 kHz may have been lost.
        assert_eq!(g.note(1, 1_000_001 + 20_000, 201 * MS), Gap::Dropped(20_000));
        assert_eq!(g.note(1, u64::MAX / 2, 202 * MS), Gap::Jump(u64::MAX / 2 - 1_020_002));
    }

    fn rules() -> Rules {
        Rules::Model { dim: 2, bounds: StateBounds { lo: vec![0.0, 0.0], hi: vec![1.0, 1.0] } }
    }

    #[test]
    fn each_update_is_judged_by_the_rt_threads_rules_in_their_order() {
        let r = rules();
        let judge = |q: &[f64]| r.judge(&EnvUpdate::new(0, 0, q));
        assert_eq!(judge(&[0.5, 0.5]), Verdict::Valid);
        assert_eq!(judge(&[5.0, 5.0]), Verdict::Rejected(RejectReason::OutOfBounds));
        assert_eq!(judge(&[0.5, 0.5, 0.5]), Verdict::Rejected(RejectReason::Dim));
        assert_eq!(judge(&[f64::NAN, 0.5]), Verdict::Rejected(RejectReason::NonFinite));
        let mut u = EnvUpdate::new(0, 0, &[0.5, 0.5]);
        u.schema += 1;
        assert_eq!(r.judge(&u), Verdict::Rejected(RejectReason::Schema));
        assert_eq!(Rules::NoModel.judge(&EnvUpdate::new(0, 0, &[0.5])), Verdict::Rejected(RejectReason::NoModel));
        assert_eq!(Rules::Unknown.judge(&EnvUpdate::new(0, 0, &[0.5])), Verdict::Unknown);
    }

    #[test]
    fn an_account_line_names_every_count() {
        let mut a = Account::default();
        let n = |verdict, gap, forwarded| Noted { verdict, gap, model_dim: 2, forwarded };
        note(&mut a, 0, n(Verdict::Valid, Gap::None, 10));
        note(&mut a, 3, n(Verdict::Rejected(RejectReason::OutOfBounds), Gap::Dropped(2), 12));
        note(&mut a, 9_000_000, n(Verdict::Valid, Gap::Jump(8_999_996), 15));
        assert_eq!(
            a.to_line(),
            "env-account received=3 valid=2 rejected=1 unknown=0 dropped=2 jumps=1 last_seq=9000000 last=valid last_reject=4 model_dim=2 forwarded=15"
        );
    }
}
