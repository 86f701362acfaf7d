//! `realtime.keep_awake`: one SCHED_IDLE spinner per CPU.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use reblend_sys as sys;

use crate::service::Shared;

/// `realtime.keep_awake`: one SCHED_IDLE thread pinned to each CPU, spinning until
/// shutdown, so that no vCPU halts between ticks (on a VM, waking a halted vCPU is what
/// a wake-up costs). SCHED_IDLE runs only when no other thread wants the CPU.
pub fn keep_awake(shared: Arc<Shared>) -> Vec<std::thread::JoinHandle<()>> {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut threads = Vec::new();
    for cpu in 0..cpus {
        let shared = shared.clone();
        let t = std::thread::Builder::new().name(format!("reblendd-awake-{cpu}")).spawn(move || {
            let ok = sys::pin_to_cpu(cpu) && sys::set_sched_idle();
            if !ok {
                eprintln!("reblendd: realtime.keep_awake: CPU {cpu}: {}", std::io::Error::last_os_error());
                return;
            }
            while !shared.shutdown.load(Ordering::Relaxed) {
                std::hint::spin_loop();
            }
        });
        match t {
            Ok(t) => threads.push(t),
            Err(e) => eprintln!("reblendd: realtime.keep_awake: spawning for CPU {cpu}: {e}"),
        }
    }
    eprintln!("reblendd: realtime keep_awake: {} SCHED_IDLE busy thread(s), one per CPU", threads.len());
    threads
}
