//! The telemetry thread: publishes the RT thread's snapshots to every monitor (iceoryx2
//! 0.10 allocates an `Arc` per loaned sample, so the RT thread must not publish).

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use reblend::ipc::{self, Open, ServiceNames, Telemetry};

use crate::service::Shared;

/// Publishes the RT thread's telemetry snapshots to every monitor.
pub fn telemetry_thread(
    instance: &str,
    names: &ServiceNames,
    shared: Arc<Shared>,
    mut rx: rtrb::Consumer<Telemetry>,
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
        std::thread::sleep(Duration::from_millis(2));
    }
}
