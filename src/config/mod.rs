//! Typed configurations, parsed then validated (ripgrep's rule): `RawConfig` (serde,
//! every key optional, unknown keys refused) → `Config` (typed durations, checked limits).
//! A bad file fails at start naming the file, the key and the reason.
//!
//! - [`daemon`]: reblendd's (`config/reblendd.toml`); the latency harness builds its
//!   daemons' files from the same `RawConfig`;
//! - [`sim`]: lwr-sim's (`config/lwr-sim.toml`);
//! - the value parsers both use: [`parse_duration`], [`cpu_setting`].
//!
//! The fuzz targets and the proptests call these same functions.

pub mod daemon;
pub mod sim;

use std::time::Duration;

/// Parses `"1s"`, `"500ms"`, `"250us"`, `"2.5s"`.
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    let split = s.find(|c: char| c.is_ascii_alphabetic()).ok_or_else(|| format!("{s:?} has no unit (s, ms, us)"))?;
    let (num, unit) = s.split_at(split);
    let v: f64 = num.trim().parse().map_err(|_| format!("{s:?}: `{num}` is not a number"))?;
    let scale = match unit {
        "s" => 1.0,
        "ms" => 1e-3,
        "us" | "µs" => 1e-6,
        _ => return Err(format!("{s:?}: unknown unit `{unit}` (s, ms, us)")),
    };
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("{s:?} must be a non-negative finite duration"));
    }
    // Found by the config proptest: "99999999999999999999ms" is finite but beyond Duration.
    Duration::try_from_secs_f64(v * scale).map_err(|_| format!("{s:?} is too long a duration"))
}

/// The `realtime.cpu` setting of reblendd and lwr-sim: -1 for any CPU, else a CPU number.
pub fn cpu_setting(raw: i64) -> Result<Option<usize>, String> {
    match raw {
        -1 => Ok(None),
        c if c >= 0 && (c as usize) < 1024 => Ok(Some(c as usize)),
        c => Err(format!("realtime.cpu = {c}: must be -1 (any) or a CPU number")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn durations_beyond_range_are_an_error_not_a_panic() {
        assert!(parse_duration("99999999999999999999s").unwrap_err().contains("too long"));
        assert!(parse_duration("1e400s").is_err());
        assert_eq!(parse_duration("2.5ms"), Ok(Duration::from_micros(2500)));
    }
}
