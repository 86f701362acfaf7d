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
    let write = |h: &HistogramSet, missed: u64, dir: &std::path::Path| -> Result<Summary, String> {
        let files = h.write(dir)?.len();
        let ticks = h.get("wake_latency").map_or(0, |w| w.len());
        Ok(Summary { ticks, missed, files })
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
            let r = r.map(|sum| {
                if reset {
                    h.reset();
                    missed = 0;
                }
                sum.message(dir.as_deref().unwrap_or(std::path::Path::new("")), reset)
            });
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
        // A start that failed (the RT loop never ran, or --model did not load) keeps the
        // statistics of the last run that did: its files are not replaced by a few ticks.
        Some(d) if !shared.came_up.load(Ordering::SeqCst) => {
            eprintln!("reblendd: statistics not written (the daemon did not come up); {} is as it was", d.display());
            Ok(())
        }
        Some(d) => write(&h, missed, d).map(|sum| {
            eprintln!("reblendd: {}", sum.message(d, false));
        }),
        None => Ok(()),
    }
}

/// What a write of the statistics wrote.
struct Summary {
    ticks: u64,
    missed: u64,
    files: usize,
}

impl Summary {
    /// The reply to `write-stats`: the summary first, then the directory, named once and
    /// shortened from its front (`…` then its last bytes) so that the whole message fits
    /// the reply's [`reblend_ipc::TEXT`] bytes whatever the path.
    fn message(&self, dir: &std::path::Path, reset: bool) -> String {
        let Summary { ticks, missed, files } = self;
        // .hgrm in µs, each with its lossless .counts twin (ARCHITECTURE.md).
        let head = format!(
            "{ticks} ticks, {missed} missed periods; {files} .hgrm {}in ",
            if reset { "(then histograms reset: a new window) " } else { "" }
        );
        let dir = dir.display().to_string();
        let room = reblend_ipc::TEXT.saturating_sub(head.len());
        if dir.len() <= room {
            return head + &dir;
        }
        let mut cut = dir.len() - room.saturating_sub('…'.len_utf8());
        while !dir.is_char_boundary(cut) {
            cut += 1;
        }
        format!("{head}…{}", &dir[cut..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reply holds the tick and missed-period summary and fits the reply's 256 bytes
    /// for a short path, a 200-character one, a multi-byte one and a 4096-byte one.
    #[test]
    fn the_write_stats_reply_keeps_its_summary_and_fits_the_reply() {
        let sum = Summary { ticks: 18_446_744_073_709_551_615, missed: 18_446_744_073_709_551_614, files: 8 };
        let long = format!("/{}", "d".repeat(199));
        let wide = format!("/var/lib/{}", "é".repeat(150));
        let huge = format!("/{}", "x/".repeat(2047));
        for dir in ["stats", long.as_str(), wide.as_str(), huge.as_str()] {
            for reset in [false, true] {
                let m = sum.message(std::path::Path::new(dir), reset);
                assert!(m.len() <= reblend_ipc::TEXT, "{} bytes: {m}", m.len());
                assert!(
                    m.starts_with("18446744073709551615 ticks, 18446744073709551614 missed periods"),
                    "the summary comes first: {m}"
                );
                assert!(m.contains("; 8 .hgrm "), "{m}");
                assert_eq!(m.contains("histograms reset"), reset, "{m}");
                // The message is whole after the reply's cut: nothing is lost.
                assert_eq!(reblend_ipc::Text::new(&m).get().unwrap(), m);
                // The directory's end is kept.
                let tail: String = dir.chars().rev().take(40).collect::<Vec<_>>().into_iter().rev().collect();
                assert!(m.ends_with(&tail), "{m}");
            }
        }
        // Realistic counts (115 days at 1 kHz): a 200-character path fits whole.
        let real = Summary { ticks: 9_999_999_999, missed: 99_999, files: 8 };
        let m = real.message(std::path::Path::new(&long), false);
        assert!(
            m.ends_with(&format!(" in {long}")) && m.len() <= reblend_ipc::TEXT,
            "a 200-character path fits whole: {m}"
        );
    }
}
