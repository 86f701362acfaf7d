//! The configurations the demo and the latency harness start reblendd and lwr-sim with,
//! built as the typed raw configs (the same types the daemon and the simulator parse), so
//! no TOML is written by hand; and lwr-sim's summary, read back.

use std::path::Path;

use reblend_config::{LinkKind, daemon};
use reblend_sim::config as sim;

/// Two free UDP ports on 127.0.0.1: the remote's (reblendd) and the robot's (lwr-sim).
pub fn free_ports() -> std::io::Result<FriPorts> {
    let a = std::net::UdpSocket::bind("127.0.0.1:0")?;
    let b = std::net::UdpSocket::bind("127.0.0.1:0")?;
    Ok(FriPorts { remote: a.local_addr()?.port(), robot: b.local_addr()?.port() })
}

/// The FRI-UDP ports of one remote–robot pair.
#[derive(Debug, Clone, Copy)]
pub struct FriPorts {
    /// reblendd's `robot.fri_address` port (lwr-sim's `fri.remote`).
    pub remote: u16,
    /// lwr-sim's `fri.bind` port (reblendd's `robot.krc_address`).
    pub robot: u16,
}

/// reblendd paced by a robot on `link` (FRI-UDP on `ports`), SCHED_FIFO at
/// `fifo` (0: SCHED_OTHER, no memory lock), its robot link spinning `spin_us`.
pub fn daemon_on_robot(
    link: LinkKind,
    ports: FriPorts,
    fifo: i64,
    spin_us: u64,
    keep_awake: bool,
) -> daemon::RawConfig {
    let mut c = daemon::RawConfig::default();
    c.loop_.pacing = Some("robot".into());
    c.robot.link = Some(link.name().into());
    c.robot.fri_address = Some(format!("127.0.0.1:{}", ports.remote));
    c.robot.krc_address = Some(format!("127.0.0.1:{}", ports.robot));
    // Free high ports on loopback, for a run of the lab's own: a root reblendd refuses an
    // unprivileged FRI port unless told (any local user could bind one first).
    c.robot.allow_unprivileged_port = Some(true);
    c.robot.spin = Some(format!("{spin_us}us"));
    c.realtime = realtime(fifo, keep_awake);
    c
}

/// reblendd on its own timer (the loopback robot), with the same real-time settings.
pub fn daemon_on_timer(fifo: i64, keep_awake: bool) -> daemon::RawConfig {
    daemon::RawConfig { realtime: realtime(fifo, keep_awake), ..Default::default() }
}

fn realtime(fifo: i64, keep_awake: bool) -> daemon::RawRealtime {
    daemon::RawRealtime {
        fifo_priority: Some(fifo),
        lock_memory: Some(fifo > 0),
        keep_awake: Some(keep_awake),
        ..Default::default()
    }
}

/// lwr-sim on `link` (FRI-UDP on `ports`) with its own strict communication policy
/// (config/lwr-sim.toml: command mode after 100 PERFECT cycles, monitor mode below OK or
/// after 3 missing answers in a row), SCHED_FIFO at `fifo`.
pub fn strict_sim(link: LinkKind, ports: FriPorts, fifo: i64, stats_dir: &Path) -> sim::Raw {
    let mut c = sim::Raw::default();
    c.fri.link = Some(link.name().into());
    c.fri.remote = Some(format!("127.0.0.1:{}", ports.remote));
    c.fri.bind = Some(format!("127.0.0.1:{}", ports.robot));
    c.realtime.fifo_priority = Some(fifo);
    c.stats.dir = Some(stats_dir.display().to_string());
    c
}

/// lwr-sim on `link` (FRI-UDP on `ports`), with a tolerant communication policy (a shared
/// machine's hiccup is counted, not the end of the run; the strict defaults are in
/// config/lwr-sim.toml), SCHED_FIFO at `fifo`, spinning `spin_us` for the answer.
pub fn tolerant_sim(link: LinkKind, ports: FriPorts, fifo: i64, spin_us: u64, stats_dir: &Path) -> sim::Raw {
    let mut c = strict_sim(link, ports, fifo, stats_dir);
    c.fri.min_quality = Some("unacceptable".into());
    c.fri.start_quality = Some("ok".into());
    c.fri.misses_to_mon = Some(50);
    c.realtime.spin = Some(format!("{spin_us}us"));
    c
}

/// lwr-sim's summary line (its standard output at exit: `key value` pairs), by key.
pub fn sim_summary(text: &str) -> std::collections::BTreeMap<String, String> {
    let words: Vec<&str> = text.split_whitespace().collect();
    words.chunks_exact(2).map(|kv| (kv[0].to_string(), kv[1].to_string())).collect()
}

/// Writes `text` to `path`, naming the file on failure.
pub fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
}
