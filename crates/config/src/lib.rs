//! Typed configurations, parsed then validated (ripgrep's rule): `RawConfig` (serde,
//! every key optional, unknown keys refused) → `Config` (typed durations, checked limits).
//! A bad file fails at start naming the file, the key and the reason.
//!
//! - [`daemon`]: reblendd's (`config/reblendd.toml`); the latency harness builds its
//!   daemons' files from the same `RawConfig`;
//! - lwr-sim's (`config/lwr-sim.toml`) lives with the simulator (`reblend-sim`), which uses [`LinkKind`] and the parsers here;
//! - what both share: the value parsers [`parse_duration`], [`cpu_setting`], and the
//!   command-mode handshake's table ([`handshake`]).
//!
//! The fuzz targets and the proptests call these same functions.
#![deny(missing_docs)]

pub mod daemon;
pub mod handshake;

use std::time::Duration;

/// A robot link: the transport of FRI frames between reblendd and the robot (lwr-sim or a KRC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkKind {
    /// iceoryx2 blackboard entries (the services of `--instance`; reblendd's RT thread
    /// reads and writes them itself).
    Iceoryx2Board,
    /// UDP datagrams, as a real KRC sends them.
    FriUdp,
}

impl LinkKind {
    /// Every robot link, in the order error messages list them: the one list of names that
    /// lwr-sim's `fri.link`, reblendd's `robot.link` and the CLI's `--link` accept.
    pub const ALL: [LinkKind; 2] = [LinkKind::Iceoryx2Board, LinkKind::FriUdp];

    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            LinkKind::Iceoryx2Board => "iceoryx2-board",
            LinkKind::FriUdp => "fri-udp",
        }
    }

    /// The link named `v`, if any.
    pub fn parse(v: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == v)
    }

    /// Why a name that once was a link is no longer one (for the error that refuses it).
    pub fn removed(v: &str) -> Option<&'static str> {
        (v == "iceoryx2").then_some(
            "the publish-subscribe robot link was removed: use \"iceoryx2-board\" (shared memory) or \"fri-udp\"",
        )
    }

    /// The names quoted and joined for a message: `"a", "b" or "c"`, after `first` ones.
    pub fn expected(first: &[&str]) -> String {
        let names: Vec<String> =
            first.iter().copied().chain(Self::ALL.map(Self::name)).map(|n| format!("{n:?}")).collect();
        match names.split_last() {
            Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
            _ => names.concat(),
        }
    }
}

/// Parses a link name for `key`.
pub fn link_kind(key: &str, v: &str) -> Result<LinkKind, String> {
    if let Some(why) = LinkKind::removed(v) {
        return Err(format!("{key} = {v:?}: {why}"));
    }
    LinkKind::parse(v).ok_or_else(|| format!("{key} = {v:?}: expected {}", LinkKind::expected(&[])))
}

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
