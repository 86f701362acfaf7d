//! Two network namespaces of the test's own, joined by a veth pair: two "hosts" whose
//! DDS traffic (multicast discovery included) never touches the machine's interfaces.
//! Addresses from 198.18.0.0/15 (RFC 2544's benchmarking range), only inside them.

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};

/// Why the namespace tests cannot run here, or `None` when they can: they need root (for
/// `ip netns`) and iproute2.
pub fn unavailable() -> Option<String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root: `ip netns add` needs CAP_SYS_ADMIN".into());
    }
    match Command::new("ip").arg("-V").stdout(Stdio::null()).stderr(Stdio::null()).status() {
        Ok(s) if s.success() => None,
        _ => Some("no `ip` (iproute2) on PATH".into()),
    }
}

/// The pair; both namespaces (and so the veth pair) are deleted on drop.
pub struct NetPair {
    /// The bridge's host: reblendd, lwr-sim, reblend-ros2.
    pub a: String,
    /// The foreign host: the Cyclone DDS peer.
    pub b: String,
    /// The veth ends (in `a`, in `b`).
    pub if_a: String,
    pub if_b: String,
    created: Vec<String>,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let o = Command::new("ip").args(args).output().map_err(|e| format!("ip {args:?}: {e}"))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&o.stderr)))
    }
}

impl NetPair {
    /// Creates `rbA-<pid>-<n>` and `rbB-<pid>-<n>`, the veth pair between them, loopback up
    /// in each, multicast on, and 224.0.0.0/4 routed over the veth.
    pub fn create() -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let tag = format!("{pid}-{n}");
        // Interface names: at most 15 bytes.
        let short = format!("{:x}", (pid << 4 | n) & 0xff_ffff);
        let mut p = NetPair {
            a: format!("rbA-{tag}"),
            b: format!("rbB-{tag}"),
            if_a: format!("rva{short}"),
            if_b: format!("rvb{short}"),
            created: Vec::new(),
        };
        let subnet = (pid % 250) as u8;
        p.setup(subnet).unwrap_or_else(|e| panic!("setting up the network namespaces: {e}"));
        p
    }

    fn setup(&mut self, subnet: u8) -> Result<(), String> {
        for ns in [self.a.clone(), self.b.clone()] {
            ip(&["netns", "add", &ns])?;
            self.created.push(ns);
        }
        ip(&[
            "link", "add", &self.if_a, "netns", &self.a, "type", "veth", "peer", "name", &self.if_b, "netns", &self.b,
        ])?;
        for (ns, dev, host) in [(&self.a, &self.if_a, 1), (&self.b, &self.if_b, 2)] {
            let addr = format!("198.18.{subnet}.{host}/30");
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
            ip(&["-n", ns, "addr", "add", &addr, "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "multicast", "on", "up"])?;
            ip(&["-n", ns, "route", "add", "224.0.0.0/4", "dev", dev])?;
        }
        Ok(())
    }

    /// `ip netns exec <ns>`: the prefix that runs a program inside `ns`.
    pub fn exec(ns: &str) -> [&str; 4] {
        ["ip", "netns", "exec", ns]
    }
}

impl Drop for NetPair {
    fn drop(&mut self) {
        for ns in &self.created {
            if let Err(e) = ip(&["netns", "del", ns]) {
                eprintln!("could not delete network namespace {ns}: {e}");
            }
        }
    }
}
