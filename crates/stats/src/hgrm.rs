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
/// lands one value later at some levels), and every number is formatted as Java's
/// `Formatter` does ([`java_fixed`]: the double's shortest decimal digits rounded half up,
/// not its exact binary value, which differs in the 12th decimal of levels such as
/// 0.9999755859375). Byte-identical to HdrHistogram 2.1.11's output on OpenJDK 17 for the
/// two histograms of `tests/data/HgrmGolden.java` (`golden.hgrm`, `golden_tail.hgrm`, whose
/// rows reach 0.999999046326); other inputs are not checked.
pub fn percentile_distribution(h: &Histogram<u64>, scaling: f64, ticks_per_half: u32) -> String {
    let digits = h.sigfig() as usize;
    let mut s = String::new();
    let _ = write!(s, "{:>12} {:>14} {:>10} {:>14}\n\n", "Value", "Percentile", "TotalCount", "1/(1-Percentile)");
    let total = h.len();
    let ticks_per_half = u64::from(ticks_per_half.max(1));
    let row = |s: &mut String, value: u64, level: f64, count: u64| {
        // Java: value / scaling, level / 100, 1 / (1 − level / 100), each as a double.
        let v = java_fixed(value as f64 / scaling, digits);
        let p = level / 100.0;
        let pf = java_fixed(p, 12);
        if level != 100.0 {
            let _ = writeln!(s, "{v:>12} {pf:>2} {count:>10} {:>14}", java_fixed(1.0 / (1.0 - p), 2));
        } else {
            let _ = writeln!(s, "{v:>12} {pf:>2} {count:>10}");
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
    let (mean, sd, max) = (java_fixed(mean, digits), java_fixed(sd, digits), java_fixed(max, digits));
    let _ = writeln!(s, "#[Mean    = {mean:>12}, StdDeviation   = {sd:>12}]");
    let _ = writeln!(s, "#[Max     = {max:>12}, Total count    = {:>12}]", h.len());
    let sub_buckets = (2.0 * 10f64.powi(h.sigfig() as i32)).log2().ceil().exp2() as u64;
    let _ = writeln!(s, "#[Buckets = {:>12}, SubBuckets     = {sub_buckets:>12}]", h.buckets());
    s
}

/// `x` with `prec` decimals as Java's `String.format("%.{prec}f", x)` writes it: Java
/// rounds the double's shortest round-trip decimal digits (`Double.toString`'s) half up,
/// where Rust's `{:.prec$}` rounds the exact binary value half to even; they differ when
/// the shortest digits end in 5 just past `prec` (0.9999755859375 → Java 0.999975585938,
/// Rust 0.999975585937). NaN and infinities as Java: `NaN`, `Infinity`, `-Infinity`.
pub fn java_fixed(x: f64, prec: usize) -> String {
    if x.is_nan() {
        return "NaN".into();
    }
    if x.is_infinite() {
        return if x > 0.0 { "Infinity" } else { "-Infinity" }.into();
    }
    // Rust's `{:e}` gives the shortest digits that round-trip: "d.ddde±x".
    let e = format!("{:e}", x.abs());
    let (mantissa, exp) = e.split_once('e').expect("{:e} has an exponent");
    let exp: i64 = exp.parse().expect("{:e}'s exponent is an integer");
    let digits: Vec<u8> = mantissa.bytes().filter(u8::is_ascii_digit).map(|b| b - b'0').collect();
    // The value is 0.d1d2d3… × 10^(exp + 1): `point` digits before the decimal point.
    let point = exp + 1;
    // Digits of the fixed form with `prec` decimals, before rounding: integer part (at least
    // one digit) then decimals, and the first dropped digit.
    let int_len = point.max(1) as usize;
    let total = int_len + prec;
    let digit_at = |i: usize| -> u8 {
        // i-th digit of the fixed form (0-based, integer digits first).
        let pos = i as i64 - (int_len as i64 - point); // index into `digits`
        if pos >= 0 && (pos as usize) < digits.len() { digits[pos as usize] } else { 0 }
    };
    let mut out: Vec<u8> = (0..total).map(digit_at).collect();
    if digit_at(total) >= 5 {
        // Half up: carry from the last kept digit.
        let mut i = out.len();
        loop {
            if i == 0 {
                out.insert(0, 1);
                break;
            }
            i -= 1;
            if out[i] == 9 {
                out[i] = 0;
            } else {
                out[i] += 1;
                break;
            }
        }
    }
    let int_digits = out.len() - prec;
    let mut s = String::with_capacity(out.len() + 2);
    if x.is_sign_negative() {
        s.push('-'); // as Java: -0.001 → "-0.00", -0.0 → "-0.00"
    }
    for (i, d) in out.iter().enumerate() {
        if i == int_digits {
            s.push('.');
        }
        s.push(char::from(b'0' + d));
    }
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

    /// The same for a 1/(1−q) tail of a million values: its rows reach levels with 13 and
    /// more decimals (0.9999755859375), where Java rounds the shortest digits half up and
    /// Rust's own `{:.12}` the exact binary value (0.999975585937, the old output).
    #[test]
    fn byte_identical_to_hdrhistogram_java_deep_in_the_tail() {
        let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).unwrap();
        let n = 1_000_000u64;
        for i in 1..=n {
            h.record((1000 * n / (n + 1 - i) + (i * 7919) % 1000).min(10_000_000_000)).unwrap();
        }
        let golden = include_str!("../../../tests/data/golden_tail.hgrm");
        assert!(golden.contains(" 0.999975585938 "), "the golden data reaches a rounded 13th decimal");
        let ours = percentile_distribution(&h, 1000.0, 5);
        for (i, (a, b)) in ours.lines().zip(golden.lines()).enumerate() {
            assert_eq!(a, b, "line {}", i + 1);
        }
        assert_eq!(ours, golden);
    }

    #[test]
    fn java_fixed_rounds_the_shortest_digits_half_up() {
        for (x, prec, java) in [
            (0.9999755859375, 12, "0.999975585938"),
            (0.0, 12, "0.000000000000"),
            (1.0, 12, "1.000000000000"),
            (0.125, 2, "0.13"),
            (2.675, 2, "2.68"), // exactly 2.67499999…: Rust's {:.2} gives 2.67
            (9.995, 2, "10.00"),
            (1462.857142857143, 2, "1462.86"),
            (1000341.503, 3, "1000341.503"),
            (123456789.0, 0, "123456789"),
            (1e-20, 3, "0.000"),
            (-0.001, 2, "-0.00"),
            (-1.5, 0, "-2"),
            (f64::NAN, 2, "NaN"),
            (f64::INFINITY, 2, "Infinity"),
        ] {
            assert_eq!(java_fixed(x, prec), java, "{x} with {prec} decimals");
        }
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
