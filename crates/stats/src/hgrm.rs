//! HdrHistogram's percentile-distribution text format (`.hgrm`), as the Java
//! `AbstractHistogram.outputPercentileDistribution(out, 5, scaling)` writes it, so the
//! files open in HdrHistogram's plotter. The Rust crate has no such output.

use std::fmt::Write as _;

use hdrhistogram::Histogram;

/// The `.hgrm` text of `h`, values divided by `scaling` (e.g. 1000 for ns → µs), with
/// `ticks_per_half` percentile ticks per half distance (Java's default: 5).
///
/// The percentile steps follow Java's `PercentileIterator` exactly, in *percent* (the
/// Rust crate's quantile iterator sums steps in [0, 1], where 0.1 + 0.1 + 0.1 > 0.3, and
/// lands one value later at some levels): byte-identical to HdrHistogram 2.1.11's output,
/// checked against a file it wrote (`tests/data/`).
pub fn percentile_distribution(h: &Histogram<u64>, scaling: f64, ticks_per_half: u32) -> String {
    let digits = h.sigfig() as usize;
    let mut s = String::new();
    let _ = write!(s, "{:>12} {:>14} {:>10} {:>14}\n\n", "Value", "Percentile", "TotalCount", "1/(1-Percentile)");
    let total = h.len();
    let ticks_per_half = u64::from(ticks_per_half.max(1));
    let row = |s: &mut String, value: u64, level: f64, count: u64| {
        let v = value as f64 / scaling;
        let p = level / 100.0;
        if level != 100.0 {
            let _ = writeln!(s, "{v:>12.digits$} {p:>2.12} {count:>10} {:>14.2}", 1.0 / (1.0 - p));
        } else {
            let _ = writeln!(s, "{v:>12.digits$} {p:>2.12} {count:>10}");
        }
    };
    if total > 0 {
        let mut level = 0.0f64; // percent
        let mut cum = 0u64;
        let mut last = 0u64;
        for v in h.iter_recorded() {
            cum += v.count_at_value();
            last = v.value_iterated_to();
            while 100.0 * cum as f64 / total as f64 >= level {
                row(&mut s, last, level, cum);
                if cum == total {
                    break; // Java's iterator has no next once every count is consumed
                }
                // Java: ticks = perHalf · 2^(⌊log2(100 / (100 − level))⌋ + 1)
                let exp = ((100.0 / (100.0 - level)).ln() / 2f64.ln()) as i64 + 1;
                let ticks = ticks_per_half * 2f64.powi(exp as i32) as u64;
                level += 100.0 / ticks as f64;
            }
        }
        row(&mut s, last, 100.0, total);
    }
    let (mean, sd) = if !h.is_empty() { (h.mean() / scaling, h.stdev() / scaling) } else { (0.0, 0.0) };
    let max = if !h.is_empty() { h.max() as f64 / scaling } else { 0.0 };
    let _ = writeln!(s, "#[Mean    = {mean:>12.digits$}, StdDeviation   = {sd:>12.digits$}]");
    let _ = writeln!(s, "#[Max     = {max:>12.digits$}, Total count    = {:>12}]", h.len());
    let sub_buckets = (2.0 * 10f64.powi(h.sigfig() as i32)).log2().ceil().exp2() as u64;
    let _ = writeln!(s, "#[Buckets = {:>12}, SubBuckets     = {sub_buckets:>12}]", h.buckets());
    s
}

/// The value at percentile `p` (0..1) of parsed rows: the first row at or above `p`, the
/// last row's (the maximum) beyond them, NaN for no rows.
pub fn value_at(rows: &[(f64, f64, u64)], p: f64) -> f64 {
    rows.iter().find(|r| r.1 >= p).or(rows.last()).map_or(f64::NAN, |r| r.0)
}

/// Parsed rows `(value, percentile, total_count)` of an `.hgrm` text (for tests and tools).
pub fn parse(text: &str) -> Result<Vec<(f64, f64, u64)>, String> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 3 {
            return Err(format!("line {}: expected value, percentile, count", i + 1));
        }
        let bad = |what: &str| format!("line {}: bad {what}", i + 1);
        rows.push((
            f[0].parse().map_err(|_| bad("value"))?,
            f[1].parse().map_err(|_| bad("percentile"))?,
            f[2].parse().map_err(|_| bad("count"))?,
        ));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// HdrHistogram 2.1.11 (Java) wrote `tests/data/golden.hgrm` for these values with
    /// `outputPercentileDistribution(out, 5, 1000.0)` (`tests/data/HgrmGolden.java`).
    #[test]
    fn byte_identical_to_hdrhistogram_java() {
        let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).unwrap();
        for v in 1..=10_000u64 {
            h.record(v * 1000 + (v * 7919) % 1000).unwrap();
        }
        let golden = include_str!("../../../tests/data/golden.hgrm");
        let ours = percentile_distribution(&h, 1000.0, 5);
        for (i, (a, b)) in ours.lines().zip(golden.lines()).enumerate() {
            assert_eq!(a, b, "line {}", i + 1);
        }
        assert_eq!(ours, golden);
    }

    #[test]
    fn format_matches_the_java_layout() {
        let mut h = Histogram::<u64>::new_with_bounds(1, 3_600_000_000, 3).unwrap();
        for v in 1..=10_000u64 {
            h.record(v * 1000).unwrap(); // 1 µs … 10 ms in ns
        }
        let text = percentile_distribution(&h, 1000.0, 5);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "       Value     Percentile TotalCount 1/(1-Percentile)");
        assert_eq!(lines[1], "");
        // First row: the lowest value at percentile 0.
        assert!(lines[2].starts_with("       1.000 0.000000000000          1           1.00"), "{}", lines[2]);
        let rows = parse(&text).unwrap();
        let last = rows.last().unwrap();
        assert_eq!((last.1, last.2), (1.0, 10_000));
        assert!(rows.windows(2).all(|w| w[0].1 <= w[1].1 && w[0].2 <= w[1].2), "monotone");
        let median = rows.iter().find(|r| r.1 >= 0.5).unwrap();
        assert!((median.0 - 5000.0).abs() < 5.0, "median {}", median.0);
        assert!(text.contains("#[Max     =    10002.431, Total count    =        10000]"), "{text}");
        assert!(text.contains("#[Buckets =           22, SubBuckets     =         2048]"));
        // Java PercentileIterator, 5 ticks per half distance: 10 % steps up to the median, then 5 %.
        let ps: Vec<f64> = rows.iter().map(|r| r.1).take(8).collect();
        assert_eq!(ps, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.55, 0.6]);
    }
}
