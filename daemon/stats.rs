//! The statistics thread: drains the RT thread's per-tick samples into the loop's
//! histograms and writes them as `.hgrm` files on request and at shutdown.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use reblend::config::daemon::Config;
use reblend::rt::TickSample;
use reblend::stats::HistogramSet;

use crate::service::Shared;

/// A `write-stats` request to the statistics thread.
pub struct StatsRequest {
    /// Empty the histograms after writing them.
    pub reset: bool,
    pub reply: std::sync::mpsc::Sender<Result<String, String>>,
}

/// The loop's histograms \[ns\] (each raw and corrected for coordinated omission at the
/// period), by index.
const WAKE: usize = 0;
const COMPUTE: usize = 1;
const ENV_AGE: usize = 2;
const ENV_INGEST: usize = 3;

fn histograms(period_ns: u64) -> HistogramSet {
    HistogramSet::new(
        period_ns,
        &[("wake_latency", true), ("compute", true), ("env_to_setpoint", true), ("env_to_ingest", true)],
    )
}

/// The statistics thread batches: it wakes every 5 ms and drains what the RT thread pushed
/// (a wake per tick would cost the RT thread's tail, ARCHITECTURE.md).
pub fn stats_thread(
    cfg: Config,
    shared: Arc<Shared>,
    mut rx: rtrb::Consumer<TickSample>,
    mut ingest_rx: rtrb::Consumer<u64>,
    write_rx: std::sync::mpsc::Receiver<StatsRequest>,
) -> Result<(), String> {
    let mut h = histograms(cfg.period_ns());
    let mut missed = 0u64;
    let mut drain = |h: &mut HistogramSet, missed: &mut u64, rx: &mut rtrb::Consumer<TickSample>| {
        while let Ok(ns) = ingest_rx.pop() {
            h.record(ENV_INGEST, ns);
        }
        while let Ok(s) = rx.pop() {
            h.record(WAKE, s.wake_latency_ns.max(0) as u64);
            h.record(COMPUTE, s.compute_ns);
            if s.env_age_ns > 0 {
                h.record(ENV_AGE, s.env_age_ns);
            }
            *missed += s.missed;
        }
    };
    let write = |h: &HistogramSet, missed: u64, dir: &std::path::Path| -> Result<String, String> {
        let files = h.write(dir)?;
        let ticks = h.get("wake_latency").map_or(0, |w| w.len());
        let names: Vec<String> = files.iter().map(|p| p.display().to_string()).collect();
        Ok(format!("wrote {} ({ticks} ticks, {missed} missed periods; values in µs)", names.join(", ")))
    };
    let dir = cfg.stats_dir.clone();
    loop {
        drain(&mut h, &mut missed, &mut rx);
        while let Ok(StatsRequest { reset, reply }) = write_rx.try_recv() {
            let r = match &dir {
                Some(d) => write(&h, missed, d),
                None => Err("statistics are disabled (stats.dir = \"\" or --stats-dir \"\")".into()),
            };
            let r = match r {
                Ok(m) if reset => {
                    h.reset();
                    missed = 0;
                    Ok(format!("histograms reset (a new window) after this: {m}"))
                }
                other => other,
            };
            if let Err(e) = &r {
                eprintln!("reblendd: {e}");
            }
            let _ = reply.send(r);
        }
        if shared.shutdown.load(Ordering::SeqCst) && rx.is_abandoned() {
            drain(&mut h, &mut missed, &mut rx);
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    match &dir {
        Some(d) => write(&h, missed, d).map(|m| {
            eprintln!("reblendd: {m}");
        }),
        None => Ok(()),
    }
}
