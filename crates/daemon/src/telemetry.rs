//! The telemetry thread: publishes the RT thread's snapshots to every monitor (iceoryx2
//! 0.10 allocates an `Arc` per loaned sample, so the RT thread must not publish).

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use reblend_ipc::{self as ipc, Open, ServiceNames, Telemetry};
use reblend_sys::EventFd;

use crate::service::Shared;

/// The telemetry thread's longest sleep without a snapshot: how soon it sees the RT thread
/// gone at shutdown.
const IDLE: Duration = Duration::from_millis(50);

/// Publishes the RT thread's telemetry snapshots to every monitor, as soon as the RT
/// thread signals `ready` after pushing one: it wakes `telemetry.rate_hz` times a second,
/// not on a timer of its own (a thread waking beside the RT thread costs its tail,
/// BENCHMARKS.md).
pub fn telemetry_thread(
    instance: &str,
    names: &ServiceNames,
    shared: Arc<Shared>,
    mut rx: rtrb::Consumer<Telemetry>,
    ready: Arc<EventFd>,
) -> Result<(), String> {
    let node = ipc::node(&format!("reblendd-{instance}-tel"))?;
    let service = ipc::telemetry_service(&node, names, Open::OrCreate)?;
    let publisher = service
        .publisher_builder()
        .max_loaned_samples(2)
        .create()
        .map_err(|e| format!("telemetry publisher: {e:?}"))?;
    loop {
        while let Ok(t) = rx.pop() {
            if let Ok(sample) = publisher.loan_uninit() {
                let _ = sample.write_payload(t).send();
            }
        }
        if shared.shutdown.load(Ordering::SeqCst) && rx.is_abandoned() {
            return Ok(());
        }
        // A snapshot pushed after the drain above left `ready` signalled: no wait then.
        ready.wait(IDLE.as_nanos() as u64);
    }
}
