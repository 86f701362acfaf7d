//! The validation of each section of reblendd's configuration, and the FRI port policy.

use super::*;

/// `realtime.cpu_dma_latency_us`: "auto" (held with SCHED_FIFO), -1 (none) or a bound in µs.
pub(super) fn cpu_latency(raw: &Option<RawLatency>) -> Result<CpuLatency, String> {
    Ok(match raw {
        None => CpuLatency::WithFifo,
        Some(RawLatency::Word(w)) if w == "auto" => CpuLatency::WithFifo,
        Some(RawLatency::Us(-1)) => CpuLatency::Off,
        Some(RawLatency::Us(us @ 0..=1_000_000)) => CpuLatency::Hold(*us as u32),
        Some(RawLatency::Us(us)) => {
            return Err(format!(
                "realtime.cpu_dma_latency_us = {us}: must be \"auto\", -1 (no request) or 0..1000000 µs"
            ));
        }
        Some(RawLatency::Word(w)) => {
            return Err(format!(
                "realtime.cpu_dma_latency_us = {w:?}: must be \"auto\", -1 (no request) or 0..1000000 µs"
            ));
        }
    })
}

/// `robot.link`, which must fit `loop.pacing`: the FRI links are the clock master.
pub(super) fn robot_link(name: Option<&str>, pacing: Pacing) -> Result<Link, String> {
    let link = match name.unwrap_or("loopback") {
        "loopback" => Link::Loopback,
        other => match LinkKind::parse(other) {
            Some(LinkKind::FriUdp) => Link::FriUdp,
            Some(LinkKind::Iceoryx2Board) => Link::Iceoryx2Board,
            None if LinkKind::removed(other).is_some() => {
                return Err(format!("robot.link = {other:?}: {}", LinkKind::removed(other).unwrap_or_default()));
            }
            None => {
                return Err(format!("robot.link = {other:?}: expected {}", LinkKind::expected(&["loopback"])));
            }
        },
    };
    match (link, pacing) {
        (Link::FriUdp | Link::Iceoryx2Board, Pacing::Timer) => {
            return Err(format!(
                "robot.link = {:?} needs loop.pacing = \"robot\": the robot is the clock master",
                name.unwrap_or_default()
            ));
        }
        (Link::Loopback, Pacing::Robot) => {
            return Err(
                "loop.pacing = \"robot\" needs a robot with a clock: robot.link = \"iceoryx2-board\" or \"fri-udp\""
                    .into(),
            );
        }
        _ => {}
    }
    Ok(link)
}

/// Why `ip` is no address of one robot: unspecified, broadcast or multicast (`None`: it is).
pub(super) fn not_one_host(ip: std::net::IpAddr) -> Option<&'static str> {
    let ip = ip.to_canonical();
    if ip.is_unspecified() {
        Some("unspecified")
    } else if ip.is_multicast() {
        Some("a multicast address")
    } else if matches!(ip, std::net::IpAddr::V4(v4) if v4.is_broadcast()) {
        Some("the broadcast address")
    } else {
        None
    }
}

/// `robot.fri_address` (reblendd's) and `robot.krc_address` (the robot's): distinct, the
/// robot's one real host (not unspecified, broadcast or multicast: the remote answers that
/// address only, and an answer to many hosts is no answer to the robot), reblendd's one it
/// can bind for the robot alone (unspecified is allowed: every local address).
pub(super) fn fri_addresses(robot: &RawRobot) -> Result<(std::net::SocketAddr, std::net::SocketAddr), String> {
    let fri_text = robot.fri_address.as_deref().unwrap_or("127.0.0.1:49938");
    let fri_address: std::net::SocketAddr = fri_text
        .parse()
        .map_err(|_| format!("robot.fri_address = {fri_text:?}: expected IP:PORT, e.g. \"127.0.0.1:49938\""))?;
    let krc_text = robot.krc_address.as_deref().unwrap_or("127.0.0.1:49939");
    let krc_address: std::net::SocketAddr = krc_text
        .parse()
        .map_err(|_| format!("robot.krc_address = {krc_text:?}: expected IP:PORT, e.g. \"127.0.0.1:49939\""))?;
    if krc_address.port() == 0 {
        return Err(format!(
            "robot.krc_address = {krc_text:?}: give the robot's own IP and port (the remote answers that address only)"
        ));
    }
    if let Some(why) = not_one_host(krc_address.ip()) {
        return Err(format!(
            "robot.krc_address = {krc_text:?} is {why}: give the robot's own IP and port (the remote answers that address only)"
        ));
    }
    let fri_ip = fri_address.ip().to_canonical();
    if fri_ip.is_multicast() || matches!(fri_ip, std::net::IpAddr::V4(v4) if v4.is_broadcast()) {
        return Err(format!(
            "robot.fri_address = {fri_text:?}: bind a local unicast address (or 0.0.0.0), not a broadcast or multicast one"
        ));
    }
    // The same socket address, also when reblendd binds every local address (0.0.0.0)
    // on the robot's port: it would answer itself.
    let same_port = krc_address.port() == fri_address.port();
    if same_port && (fri_ip == krc_address.ip().to_canonical() || fri_ip.is_unspecified()) {
        return Err(format!(
            "robot.krc_address = {krc_text:?} is robot.fri_address = {fri_text:?}: the robot and reblendd need an address each (reblendd would answer itself)"
        ));
    }
    Ok((fri_address, krc_address))
}

/// The smallest FRI port no unprivileged process may bind on this host
/// (`net.ipv4.ip_unprivileged_port_start`, 1024 unless changed; also IPv6's).
pub fn unprivileged_port_start() -> u16 {
    std::fs::read_to_string("/proc/sys/net/ipv4/ip_unprivileged_port_start")
        .ok()
        .and_then(|t| t.trim().parse::<u32>().ok())
        .map_or(1024, |p| p.min(65536) as u16)
}

/// Whether this process may bind privileged ports: `CAP_NET_BIND_SERVICE` in its effective
/// set (`/proc/self/status`), which root has unless a bounding set took it away.
pub fn may_bind_privileged_ports() -> bool {
    const CAP_NET_BIND_SERVICE: u32 = 10;
    std::fs::read_to_string("/proc/self/status").ok().is_some_and(|status| {
        status
            .lines()
            .find_map(|l| l.strip_prefix("CapEff:"))
            .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
            .is_some_and(|caps| caps & (1 << CAP_NET_BIND_SERVICE) != 0)
    })
}

/// The FRI port policy (`robot.allow_unprivileged_port`): a reblendd able to bind
/// privileged ports (`privileged`: root, or `CAP_NET_BIND_SERVICE`) refuses a
/// `robot.fri_address` whose port is at or above `unprivileged_start`, unless the key says
/// so explicitly. Any local user can bind such a port first and then gets the robot's
/// measurements and answers them, while root's daemon fails or, worse, races them. A
/// daemon that cannot bind a privileged port is not refused (it has no safer choice; the
/// service docs say how to give it one).
pub fn fri_port_policy(
    fri_address: std::net::SocketAddr,
    allow_unprivileged_port: bool,
    privileged: bool,
    unprivileged_start: u16,
) -> Result<(), String> {
    let port = fri_address.port();
    // Port 0 is an ephemeral port (≥ 1024 on every Linux): as unprivileged as any.
    if !privileged || allow_unprivileged_port || (port != 0 && u32::from(port) < u32::from(unprivileged_start)) {
        return Ok(());
    }
    Err(format!(
        "robot.fri_address = \"{fri_address}\": port {port} is unprivileged (>= {unprivileged_start}, \
         net.ipv4.ip_unprivileged_port_start), so any local user can bind it before reblendd and take the robot's \
         measurements and answers; running with privileges, reblendd refuses it. Use a port below \
         {unprivileged_start} (and the same port in the KRC's FRI configuration), or set \
         robot.allow_unprivileged_port = true to accept the risk (a host without untrusted local users, a test)"
    ))
}

/// `robot.home_deg` and the `[limits]` \[deg\], checked against the LWR 4+'s and each
/// other, as the home pose \[deg\] and the limits \[rad\].
pub(super) fn home_and_limits(robot: &RawRobot, lim: &RawLimits) -> Result<([f64; 7], JointLimits), String> {
    let d2r = std::f64::consts::PI / 180.0;
    let home = seven("robot.home_deg", robot.home_deg.clone(), reblend_lwr::HOME_DEG, false)?;
    let lwr = JointLimits::lwr4(0.0);
    let r2d = |a: [f64; MAX_DOF]| -> [f64; 7] { std::array::from_fn(|j| a[j] / d2r) };
    let pos = seven("limits.position_deg", lim.position_deg.clone(), r2d(lwr.pos_max), true)?;
    let vel = seven("limits.velocity_deg_s", lim.velocity_deg_s.clone(), r2d(lwr.vel_max), true)?;
    let acc = seven("limits.acceleration_deg_s2", lim.acceleration_deg_s2.clone(), [300.0; 7], true)?;
    // Never so small that the limiter degenerates: 5e-324 °/s is positive, and 0 in radians
    // (a home then answers "homing" forever).
    for j in 0..7 {
        let minima = [
            ("limits.position_deg", pos[j], MIN_POSITION_DEG, "°", "a range of ±0.1° at least"),
            ("limits.velocity_deg_s", vel[j], MIN_VELOCITY_DEG_S, " °/s", "slower, a home or a brake takes hours"),
            (
                "limits.acceleration_deg_s2",
                acc[j],
                MIN_ACCELERATION_DEG_S2,
                " °/s²",
                "lower, a stop brakes for minutes",
            ),
        ];
        for (key, v, min, unit, why) in minima {
            if v < min {
                return Err(format!("{key}[{j}] = {v}{unit} is below the minimum of {min}{unit} ({why})"));
            }
        }
    }
    // Never beyond the hardware: a setting may only tighten the LWR 4+'s limits.
    for j in 0..7 {
        let checks = [
            ("limits.position_deg", pos[j], LWR4_POSITION_DEG[j], "°", "its joint range"),
            ("limits.velocity_deg_s", vel[j], LWR4_VELOCITY_DEG_S[j], " °/s", "the KUKA manual's velocity"),
            ("limits.acceleration_deg_s2", acc[j], ACCELERATION_CAP_DEG_S2, " °/s²", "reblend's assumed cap"),
        ];
        for (key, v, hw, unit, what) in checks {
            if v > hw {
                return Err(format!(
                    "{key}[{j}] = {v}{unit} exceeds the LWR 4+'s {hw}{unit} ({what}; fri-lwr-facts §3.3): a setting may only tighten it"
                ));
            }
        }
    }
    let mut limits = JointLimits::lwr4(0.0);
    for j in 0..7 {
        limits.pos_min[j] = -pos[j] * d2r;
        limits.pos_max[j] = pos[j] * d2r;
        limits.vel_max[j] = vel[j] * d2r;
        limits.acc_max[j] = acc[j] * d2r;
        if home[j].abs() > pos[j] {
            // The default limits come from radians: 119.99999999999999° reads as 120.
            let limit = (pos[j] * 1e6).round() / 1e6;
            return Err(format!("robot.home_deg[{j}] = {} lies outside limits.position_deg ±{limit}", home[j]));
        }
    }
    Ok((home, limits))
}

/// `blend.alpha_s`: "auto", "model" or a rate in (0, 1000] 1/s.
pub(super) fn alpha_s_setting(raw: &Option<toml::Value>) -> Result<AlphaS, String> {
    Ok(match raw {
        None => AlphaS::Auto,
        Some(toml::Value::String(s)) if s == "auto" => AlphaS::Auto,
        Some(toml::Value::String(s)) if s == "model" => AlphaS::Model,
        Some(v) => match v.as_float().or_else(|| v.as_integer().map(|i| i as f64)) {
            Some(a) if a.is_finite() && a > 0.0 && a <= 1000.0 => AlphaS::Fixed(a),
            _ => {
                return Err(format!("blend.alpha_s = {v}: expected \"auto\", \"model\" or a number in (0, 1000] 1/s"));
            }
        },
    })
}

/// `[models]`: what a model file may be, and how long its load may take.
pub(super) fn model_limits(m: &RawModels) -> Result<ModelLimits, String> {
    let max_file_mib = m.max_file_mib.unwrap_or(16.0);
    if !(max_file_mib.is_finite() && max_file_mib > 0.0 && max_file_mib <= 2048.0) {
        return Err(format!("models.max_file_mib = {max_file_mib}: must be in (0, 2048] MiB"));
    }
    let max_entries = m.max_entries.unwrap_or(1000);
    if !(1..=100_000).contains(&max_entries) {
        return Err(format!("models.max_entries = {max_entries}: must be 1..100000"));
    }
    let max_basis = m.max_basis.unwrap_or(500);
    if !(2..=reblend_maths::dmp::MAX_BASIS as u64).contains(&max_basis) {
        return Err(format!("models.max_basis = {max_basis}: must be 2..{}", reblend_maths::dmp::MAX_BASIS));
    }
    let tick_budget = m.tick_budget.unwrap_or(0.5);
    if !(tick_budget.is_finite() && tick_budget > 0.0 && tick_budget <= 1.0) {
        return Err(format!("models.tick_budget = {tick_budget}: must be a share of the period in (0, 1]"));
    }
    let load_timeout =
        parse_duration(m.load_timeout.as_deref().unwrap_or("10s")).map_err(|e| format!("models.load_timeout: {e}"))?;
    // Below the clients' wait for a load's reply (reblend_client::LOAD_TIMEOUT, 25 s), so
    // a client hears how a load ended rather than "not answering".
    if load_timeout < Duration::from_millis(100) || load_timeout > Duration::from_secs(20) {
        return Err(format!("models.load_timeout = {load_timeout:?}: must be between 100 ms and 20 s"));
    }
    Ok(ModelLimits {
        max_file_bytes: (max_file_mib * 1048576.0) as u64,
        max_entries: max_entries as usize,
        max_basis: max_basis as usize,
        tick_budget,
        load_timeout,
    })
}

pub(super) fn seven(key: &str, v: Option<Vec<f64>>, default: [f64; 7], positive: bool) -> Result<[f64; 7], String> {
    let Some(v) = v else { return Ok(default) };
    if v.len() != 7 {
        return Err(format!("{key}: {} values given, the LWR 4+ has 7 joints", v.len()));
    }
    let mut out = [0.0; 7];
    for (j, x) in v.iter().enumerate() {
        if !x.is_finite() || (positive && *x <= 0.0) {
            return Err(format!(
                "{key}[{j}] = {x} must be {}",
                if positive { "positive and finite" } else { "finite" }
            ));
        }
        out[j] = *x;
    }
    Ok(out)
}
