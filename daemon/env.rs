//! The env ingest thread: owns the env subscriber and forwards every update to the RT
//! thread over a lock-free ring.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use reblend::ipc::{self, EnvUpdate, Open, ServiceNames};
use reblend::sys::RtSetup;

use crate::service::Shared;

/// Owns the env subscriber and forwards every update to the RT thread. iceoryx2 0.10's
/// `receive()` allocates when a publisher connects (67 allocations for its first sample)
/// or leaves, so it must not run on the RT thread. Sleeps until a client's env-ready event
/// or `poll` (the fallback for clients that do not notify); never drops an update: when the
/// ring is full it waits for the RT thread to drain it. Sleeping instead of polling every
/// 100 µs matters to the RT thread's tail: a thread waking 10,000 times a second beside
/// it more than doubled cyclictest's p99 on this VM (BENCHMARKS.md).
pub fn ingest_thread(
    instance: &str,
    names: &ServiceNames,
    shared: Arc<Shared>,
    mut tx: rtrb::Producer<EnvUpdate>,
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
    shared.ingest_ready.store(true, Ordering::SeqCst);
    while !shared.shutdown.load(Ordering::Relaxed) {
        loop {
            match sub.receive() {
                Ok(Some(sample)) => {
                    let mut u = *sample.payload();
                    while let Err(rtrb::PushError::Full(back)) = tx.push(u) {
                        if shared.shutdown.load(Ordering::Relaxed) {
                            return Ok(());
                        }
                        u = back;
                        std::thread::sleep(poll.min(Duration::from_micros(100)));
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    eprintln!("reblendd: env receive failed: {e:?}");
                    break;
                }
            }
        }
        // Until a client's wake-up event (clients that publish notify), at most `poll`.
        wake.wait(poll);
    }
    Ok(())
}
