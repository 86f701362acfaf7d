//! The statistics thread: drains the RT thread's per-tick samples into the loop's
//! histograms and writes them as `.hgrm` files on request and at shutdown.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::RecvTimeoutError;
use std::time::Duration;

use reblend_config::daemon::Config;
use reblend_rt::TickSample;
use reblend_stats::HistogramSet;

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

/// How often the statistics thread drains the rings without a request: 500 samples at
/// 10 kHz, in rings of 65536 ticks and 16384 env hops.
const DRAIN_EVERY: Duration = Duration::from_millis(50);

/// The statistics thread batches: it drains what the RT thread pushed every
/// [`DRAIN_EVERY`], and at once when a `write-stats` request comes (a wake per tick would
/// cost the RT thread's tail, ARCHITECTURE.md; so did its former 5 ms timer, 200 wake-ups
/// a second).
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
        Ok(format!(
            "wrote {} ({ticks} ticks, {missed} missed periods; values in µs; each with its lossless .counts)",
            names.join(", ")
        ))
    };
    let dir = cfg.stats_dir.clone();
    let mut woken_by = None;
    loop {
        drain(&mut h, &mut missed, &mut rx);
        while let Some(StatsRequest { reset, reply }) = woken_by.take().or_else(|| write_rx.try_recv().ok()) {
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
        // Until a request (drained first, so the files hold every tick before it) or the
        // next batch.
        woken_by = match write_rx.recv_timeout(DRAIN_EVERY) {
            Ok(request) => Some(request),
            Err(RecvTimeoutError::Timeout) => None,
            // No one can ask any more (the daemon is stopping): batches until the RT
            // thread is gone.
            Err(RecvTimeoutError::Disconnected) => {
                std::thread::sleep(Duration::from_millis(5));
                None
            }
        };
    }
    match &dir {
        Some(d) => write(&h, missed, d).map(|m| {
            eprintln!("reblendd: {m}");
        }),
        None => Ok(()),
    }
}
