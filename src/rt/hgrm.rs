//! HdrHistogram's percentile-distribution text format (`.hgrm`), as the Java
//! `AbstractHistogram.outputPercentileDistribution(out, 5, scaling)` writes it, so the
//! files open in HdrHistogram's plotter. The Rust crate has no such output.

use std::fmt::Write as _;

use hdrhistogram::Histogram;

/// The `.hgrm` text of `h`, values divided by `scaling` (e.g. 1000 for ns → µs), with
/// `ticks_per_half` percentile ticks per half distance (Java's default: 5).
pub fn percentile_distribution(h: &Histogram<u64>, scaling: f64, ticks_per_half: u32) -> String {
    let digits = h.sigfig() as usize;
    let mut s = String::new();
    let _ = write!(s, "{:>12} {:>14} {:>10} {:>14}\n\n", "Value", "Percentile", "TotalCount", "1/(1-Percentile)");
    let mut total = 0u64;
    if !h.is_empty() {
        for v in h.iter_quantiles(ticks_per_half.max(1)) {
            total += v.count_since_last_iteration();
            let value = v.value_iterated_to() as f64 / scaling;
            let p = v.quantile_iterated_to();
            if p != 1.0 {
                let _ = writeln!(s, "{value:>12.digits$} {p:>2.12} {total:>10} {:>14.2}", 1.0 / (1.0 - p));
            } else {
                let _ = writeln!(s, "{value:>12.digits$} {p:>2.12} {total:>10}");
            }
        }
    }
    let (mean, sd) = if !h.is_empty() { (h.mean() / scaling, h.stdev() / scaling) } else { (0.0, 0.0) };
    let max = if !h.is_empty() { h.max() as f64 / scaling } else { 0.0 };
    let _ = writeln!(s, "#[Mean    = {mean:>12.digits$}, StdDeviation   = {sd:>12.digits$}]");
    let _ = writeln!(s, "#[Max     = {max:>12.digits$}, Total count    = {:>12}]", h.len());
    let sub_buckets = (2.0 * 10f64.powi(h.sigfig() as i32)).log2().ceil().exp2() as u64;
    let _ = writeln!(s, "#[Buckets = {:>12}, SubBuckets     = {sub_buckets:>12}]", h.buckets());
    s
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
