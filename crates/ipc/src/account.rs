//! The env account: what the daemon did with one publisher's updates, as the one text line
//! a `status` request whose text is [`ENV_ACCOUNT_QUERY`] and the publisher's id gets back.
//! The daemon writes it ([`EnvAccount::to_line`]), a client reads it ([`EnvAccount::parse`]).

use crate::RejectReason;

/// What a status request's text starts with to ask for an env publisher's account (the
/// publisher's iceoryx2 id follows, 32 hex digits).
pub const ENV_ACCOUNT_QUERY: &str = "env-account ";

/// What the daemon did with one publisher's updates (its env thread's account), whatever
/// other clients send: the telemetry's counters are the whole daemon's. Each update is
/// judged when the daemon reads it, by the rules its control loop applies at the next
/// tick; one read during a model swap is `unknown`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EnvAccount {
    /// Updates the daemon read.
    pub received: u64,
    /// Of them valid (applied, or superseded by a newer one within a tick).
    pub valid: u64,
    /// Of them rejected.
    pub rejected: u64,
    /// Of them read during a model swap (which model judged them is not known).
    pub unknown: u64,
    /// Updates lost unread (gaps in the publisher's numbers).
    pub dropped: u64,
    /// Jumps in the publisher's numbers too large to be losses.
    pub jumps: u64,
    /// The number of the last update read.
    pub last_seq: u64,
    /// Why the last rejected update was rejected.
    pub last_reject: Option<RejectReason>,
    /// What became of the last update read: "none" (nothing read yet), "valid",
    /// "rejected" or "unknown" (read during a model swap).
    pub last: &'static str,
    /// The model's state dimension when the last update was judged (0: no model).
    pub model_dim: usize,
    /// Updates the daemon had handed to its control loop when it handed the last of
    /// these: the loop has taken it (applied or rejected it) once the telemetry's
    /// `env_received` is this.
    pub forwarded: u64,
}

impl EnvAccount {
    /// The one line the daemon answers with: `env-account` and `key=value` pairs separated by
    /// spaces ([`EnvAccount::parse`] reads it).
    pub fn to_line(&self) -> String {
        format!(
            "env-account received={} valid={} rejected={} unknown={} dropped={} jumps={} last_seq={} last={} last_reject={} model_dim={} forwarded={}",
            self.received,
            self.valid,
            self.rejected,
            self.unknown,
            self.dropped,
            self.jumps,
            self.last_seq,
            self.last,
            self.last_reject.map_or(0, |r| r as u32),
            self.model_dim,
            self.forwarded
        )
    }

    /// Parses the daemon's account line (`env-account key=value …`).
    pub fn parse(line: &str) -> Result<Self, String> {
        let rest = line.strip_prefix("env-account ").ok_or_else(|| format!("not an env account: {line:?}"))?;
        let mut a = EnvAccount::default();
        for pair in rest.split(' ') {
            let (k, v) = pair.split_once('=').ok_or_else(|| format!("env account: {pair:?}"))?;
            let n = || v.parse::<u64>().map_err(|e| format!("env account {k}: {e}"));
            match k {
                "received" => a.received = n()?,
                "valid" => a.valid = n()?,
                "rejected" => a.rejected = n()?,
                "unknown" => a.unknown = n()?,
                "dropped" => a.dropped = n()?,
                "jumps" => a.jumps = n()?,
                "last_seq" => a.last_seq = n()?,
                "last_reject" => {
                    a.last_reject = RejectReason::from_code(n()? as u32).filter(|r| *r != RejectReason::None)
                }
                "model_dim" => a.model_dim = n()? as usize,
                "forwarded" => a.forwarded = n()?,
                "last" => {
                    a.last = ["none", "valid", "rejected", "unknown"].into_iter().find(|l| *l == v).unwrap_or("unknown")
                }
                _ => {} // what a newer daemon adds
            }
        }
        Ok(a)
    }

    /// Why this publisher's last rejected update was rejected, with what it was checked
    /// against (see `reblend_client::rejection`); `sent_dim`: the values of the last update sent.
    pub fn rejection(&self, sent_dim: usize) -> String {
        let detail = match self.last_reject {
            Some(RejectReason::Dim) if self.model_dim > 0 => {
                format!(" (the model's state has {} values; the last update sent had {sent_dim})", self.model_dim)
            }
            Some(RejectReason::Dim) => format!(" (the last update sent had {sent_dim} values)"),
            Some(RejectReason::OutOfBounds) => " (the model file's q_bounds)".to_string(),
            _ => String::new(),
        };
        format!("{}{detail}", self.last_reject.map_or("unknown reason", RejectReason::describe))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The line the daemon writes reads back as what it wrote.
    #[test]
    fn an_env_account_line_parses() {
        let line = "env-account received=3 valid=2 rejected=1 unknown=0 dropped=2 jumps=1 last_seq=9000000 last=valid last_reject=4 model_dim=2 forwarded=15";
        let a = EnvAccount::parse(line).unwrap();
        let want = EnvAccount {
            received: 3,
            valid: 2,
            rejected: 1,
            unknown: 0,
            dropped: 2,
            jumps: 1,
            last_seq: 9_000_000,
            last_reject: Some(RejectReason::OutOfBounds),
            last: "valid",
            model_dim: 2,
            forwarded: 15,
        };
        assert_eq!(a, want);
        assert_eq!(a.to_line(), line);
        assert_eq!(a.rejection(3), "outside the model's state bounds (the model file's q_bounds)");
        assert!(EnvAccount::parse("status").is_err(), "a daemon without accounts answers a plain status");
    }
}
