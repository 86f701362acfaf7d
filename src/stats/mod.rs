//! Latency statistics for every process: the one histogram shape, a named set of them
//! (each raw and, where asked, corrected for coordinated omission), and the `.hgrm` writer.
//! Used by reblendd's statistics thread, lwr-sim and the latency harness; never on the RT
//! thread (recording happens on a statistics thread fed by a ring).

pub mod hgrm;

use std::path::{Path, PathBuf};

use hdrhistogram::Histogram;

/// Highest value a latency histogram holds \[ns\]: 10 s (larger values saturate).
pub const MAX_NS: u64 = 10_000_000_000;

/// A latency histogram \[ns\]: 1 ns to [`MAX_NS`], 3 significant digits, never resized.
pub fn histogram() -> Histogram<u64> {
    // The bounds are constants that hdrhistogram accepts (1 ≤ low, 2·low ≤ high, sigfig ≤ 5).
    Histogram::new_with_bounds(1, MAX_NS, 3).expect("constant histogram bounds are valid")
}

/// One measured quantity of a [`HistogramSet`].
struct Entry {
    name: &'static str,
    raw: Histogram<u64>,
    /// Corrected for coordinated omission at the set's interval (HdrHistogram's
    /// `recordValueWithExpectedInterval`): a sample longer than the interval also stands
    /// for the samples its delay kept from being taken.
    corrected: Option<Histogram<u64>>,
}

/// Named latency histograms \[ns\], written as `NAME.hgrm` (and `NAME_corrected.hgrm`)
/// with values in µs.
pub struct HistogramSet {
    entries: Vec<Entry>,
    interval_ns: u64,
}

impl HistogramSet {
    /// One entry per `(name, corrected)`; corrected ones use the expected `interval_ns`
    /// (the loop's period).
    pub fn new(interval_ns: u64, entries: &[(&'static str, bool)]) -> Self {
        let entries = entries
            .iter()
            .map(|&(name, corrected)| Entry { name, raw: histogram(), corrected: corrected.then(histogram) })
            .collect();
        Self { entries, interval_ns: interval_ns.max(1) }
    }

    /// Records `ns` (at least 1; beyond [`MAX_NS`] saturates) into entry `index`.
    pub fn record(&mut self, index: usize, ns: u64) {
        let Some(e) = self.entries.get_mut(index) else { return };
        let v = ns.clamp(1, MAX_NS);
        e.raw.saturating_record(v);
        if let Some(c) = &mut e.corrected {
            let _ = c.record_correct(v, self.interval_ns);
        }
    }

    /// The raw histogram of entry `name`.
    pub fn get(&self, name: &str) -> Option<&Histogram<u64>> {
        self.entries.iter().find(|e| e.name == name).map(|e| &e.raw)
    }

    /// Empties every histogram: a new measurement window.
    pub fn reset(&mut self) {
        for e in &mut self.entries {
            e.raw.reset();
            if let Some(c) = &mut e.corrected {
                c.reset();
            }
        }
    }

    /// Every histogram by file stem: `NAME` and `NAME_corrected`.
    pub fn named(&self) -> Vec<(String, &Histogram<u64>)> {
        let mut out = Vec::new();
        for e in &self.entries {
            out.push((e.name.to_string(), &e.raw));
            if let Some(c) = &e.corrected {
                out.push((format!("{}_corrected", e.name), c));
            }
        }
        out
    }

    /// Writes every histogram into `dir` (created if missing) as `.hgrm` in µs, each file
    /// atomically (temporary file + rename). Returns the paths written.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
        let mut written = Vec::new();
        for (name, h) in self.named() {
            let path = dir.join(format!("{name}.hgrm"));
            let tmp = dir.join(format!(".{name}.hgrm.tmp"));
            std::fs::write(&tmp, hgrm::percentile_distribution(h, 1000.0, 5))
                .and_then(|()| std::fs::rename(&tmp, &path))
                .map_err(|e| format!("writing {}: {e}", path.display()))?;
            written.push(path);
        }
        Ok(written)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_records_corrects_resets_and_writes_each_file() {
        let mut s = HistogramSet::new(1_000_000, &[("wake", true), ("jitter", false)]);
        s.record(0, 3_500_000); // 3.5 periods: the corrected twin also stands for 2.5 and 1.5
        s.record(1, 0); // clamped to 1 ns, not dropped
        s.record(7, 5); // no such entry: ignored
        let names: Vec<String> = s.named().into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, ["wake", "wake_corrected", "jitter"]);
        let n: Vec<u64> = s.named().iter().map(|(_, h)| h.len()).collect();
        assert_eq!(n, [1, 3, 1]);
        let dir = std::env::temp_dir().join(format!("reblend-stats-{}", std::process::id()));
        let files = s.write(&dir).unwrap();
        assert_eq!(files.len(), 3);
        assert!(std::fs::read_to_string(&files[0]).unwrap().contains("#[Max"));
        s.reset();
        assert!(s.named().iter().all(|(_, h)| h.is_empty()));
        let _ = std::fs::remove_dir_all(dir);
    }
}
