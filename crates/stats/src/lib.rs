//! Latency statistics for every process: the one histogram shape, a named set of them
//! (each raw and, where asked, corrected for coordinated omission), and the `.hgrm` writer.
//! Used by reblendd's statistics thread, lwr-sim and the latency harness; never on the RT
//! thread (recording happens on a statistics thread fed by a ring).
#![deny(missing_docs)]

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
/// with values in µs, each with its lossless `.counts` twin in ns.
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

    /// Writes every histogram into `dir` (created if missing) as `.hgrm` in µs, and beside
    /// each its lossless [`counts_text`] (`.counts`), each file atomically (temporary file
    /// + rename). Returns the `.hgrm` paths written.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
        self.named().into_iter().map(|(name, h)| write_histogram(dir, &name, h)).collect()
    }
}

/// Writes `h` into `dir` as `NAME.hgrm` (µs) and `NAME.counts` (ns, lossless), each
/// atomically (temporary file + rename). Returns the `.hgrm` path.
pub fn write_histogram(dir: &Path, name: &str, h: &Histogram<u64>) -> Result<PathBuf, String> {
    let put = |ext: &str, text: String| -> Result<PathBuf, String> {
        let path = dir.join(format!("{name}.{ext}"));
        let tmp = dir.join(format!(".{name}.{ext}.tmp"));
        std::fs::write(&tmp, text)
            .and_then(|()| std::fs::rename(&tmp, &path))
            .map_err(|e| format!("writing {}: {e}", path.display()))?;
        Ok(path)
    };
    put("counts", counts_text(h))?;
    put("hgrm", hgrm::percentile_distribution(h, 1000.0, 5))
}

const COUNTS_HEADER: &str = "# reblend histogram counts: value_ns count";

/// Every recorded bucket of `h` as a `value_ns count` line (the bucket's highest value):
/// unlike the `.hgrm` percentiles, lossless, so that windows measured apart can be added
/// into one histogram ([`add_counts`]).
pub fn counts_text(h: &Histogram<u64>) -> String {
    let mut s = format!("{COUNTS_HEADER} (one line per recorded bucket, {} samples)\n", h.len());
    for v in h.iter_recorded() {
        s.push_str(&format!("{} {}\n", v.value_iterated_to(), v.count_at_value()));
    }
    s
}

/// Adds the buckets of a [`counts_text`] into `into` (a [`histogram`]). Refuses a text
/// without the header, a line that is not two whole numbers, or a value outside the
/// histogram's range (1 ns to the top of [`MAX_NS`]'s bucket), naming the line.
pub fn add_counts(into: &mut Histogram<u64>, text: &str) -> Result<(), String> {
    let mut lines = text.lines().enumerate();
    if !lines.next().is_some_and(|(_, l)| l.starts_with(COUNTS_HEADER)) {
        return Err(format!("not a histogram counts file (its first line is not {COUNTS_HEADER:?})"));
    }
    for (i, line) in lines {
        let bad = || format!("line {}: expected `value_ns count`, got {line:?}", i + 1);
        let mut f = line.split_whitespace();
        let (Some(v), Some(n), None) = (f.next(), f.next(), f.next()) else { return Err(bad()) };
        let (v, n) = (v.parse::<u64>().map_err(|_| bad())?, n.parse::<u64>().map_err(|_| bad())?);
        let top = into.highest_equivalent(MAX_NS);
        if !(1..=top).contains(&v) {
            return Err(format!("line {}: value {v} ns is outside 1..={top}", i + 1));
        }
        into.saturating_record_n(v, n);
    }
    Ok(())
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
        let mut back = histogram();
        add_counts(&mut back, &std::fs::read_to_string(dir.join("wake_corrected.counts")).unwrap()).unwrap();
        let named = s.named();
        assert_eq!(&back, named.iter().find(|(n, _)| n == "wake_corrected").unwrap().1);
        s.reset();
        assert!(s.named().iter().all(|(_, h)| h.is_empty()));
        let _ = std::fs::remove_dir_all(dir);
    }

    /// Two windows' counts added give the histogram of both windows' samples, bucket for
    /// bucket; bad files are refused by line.
    #[test]
    fn counts_of_two_windows_add_up_to_the_histogram_of_both() {
        let (mut a, mut b, mut both) = (histogram(), histogram(), histogram());
        for (i, v) in [1u64, 999, 1_000, 12_345, 123_456_789, MAX_NS].iter().enumerate() {
            a.saturating_record_n(*v, i as u64 + 1);
            both.saturating_record_n(*v, i as u64 + 1);
        }
        for v in [7u64, 12_340, 12_350, 5_000_000] {
            b.saturating_record(v);
            both.saturating_record(v);
        }
        let mut sum = histogram();
        add_counts(&mut sum, &counts_text(&a)).unwrap();
        add_counts(&mut sum, &counts_text(&b)).unwrap();
        assert_eq!(sum, both);
        assert_eq!(sum.value_at_quantile(0.99), both.value_at_quantile(0.99));
        let empty = counts_text(&histogram());
        add_counts(&mut sum, &empty).unwrap();
        assert_eq!(sum.len(), both.len());
        let head = empty.lines().next().unwrap();
        for (text, says) in [
            ("1 2\n".to_string(), "not a histogram counts file"),
            (format!("{head}\n5 x\n"), "line 2: expected `value_ns count`"),
            (format!("{head}\n5 1 2\n"), "line 2: expected"),
            (format!("{head}\n0 1\n"), "line 2: value 0 ns is outside"),
            (format!("{head}\n20000000000 1\n"), "line 2: value 20000000000 ns is outside"),
        ] {
            let e = add_counts(&mut histogram(), &text).unwrap_err();
            assert!(e.contains(says), "{text:?}: {e}");
        }
    }
}
