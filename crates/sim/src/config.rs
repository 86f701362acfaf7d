//! lwr-sim's configuration: the TOML file (config/lwr-sim.toml documents every key), read
//! into raw optional values and validated into [`Config`] with errors that name the key.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use crate::arm::SimParams;
use reblend_config::parse_duration;
use reblend_lwr::fri::Quality;
use reblend_lwr::limits::JointLimits;
use serde::{Deserialize, Serialize};

/// The joint loop's natural frequency by default \[Hz\] (decision 54).
pub const DEFAULT_BANDWIDTH_HZ: f64 = 10.0;
/// The joint loop's damping ratio by default: about 5 % overshoot on a step (decision 54).
pub const DEFAULT_DAMPING: f64 = 0.7;
/// Cycles from a command's arrival to the joint loop acting on it, by default (decision 54).
pub const DEFAULT_DELAY_CYCLES: usize = 2;
/// The measured joints' noise by default \[deg\] (decision 54).
pub const DEFAULT_NOISE_STD_DEG: f64 = 0.001;
/// The encoder resolution by default \[deg\] (decision 54).
pub const DEFAULT_QUANTUM_DEG: f64 = 0.0005;

/// Parses and validates a configuration's text.
pub fn from_toml(text: &str) -> Result<Config, String> {
    let raw: Raw = toml::from_str(text).map_err(|e| e.to_string())?;
    config(raw)
}

/// `config/lwr-sim.toml` as written: every key optional, unknown keys refused.
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Raw {
    /// `fri`.
    pub fri: RawFri,
    /// `joints`.
    pub joints: RawJoints,
    /// `faults`.
    pub faults: RawFaults,
    /// `stats`.
    pub stats: RawStats,
    /// `realtime`.
    pub realtime: RawRealtime,
    /// `world`.
    pub world: RawWorld,
    /// `camera`.
    pub camera: RawCamera,
}

/// The `[camera]` table of `config/lwr-sim.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawCamera {
    /// `camera.enabled`.
    pub enabled: Option<bool>,
    /// `camera.rate_hz`.
    pub rate_hz: Option<f64>,
    /// `camera.noise_mm`.
    pub noise_mm: Option<f64>,
    /// `camera.latency`.
    pub latency: Option<String>,
    /// `camera.drop_rate`.
    pub drop_rate: Option<f64>,
    /// `camera.seed`.
    pub seed: Option<u64>,
}

/// The `[world]` table of `config/lwr-sim.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawWorld {
    /// `world.kind`: `"none"`, `"pour"`, `"pour-physics"` or `"reach-target"`.
    pub kind: Option<String>,
    /// `world.pour_seed`.
    pub pour_seed: Option<u64>,
    /// `world.kernels`.
    pub kernels: Option<u64>,
    /// `world.lockstep_env_wait`.
    pub lockstep_env_wait: Option<String>,
}

/// The world around the simulated robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorldKind {
    /// Nothing: the arm alone.
    None,
    /// The pouring world of `crate::tasks::pour`: the surrogate (a formula).
    Pour,
    /// The pouring world on a physics engine (`crate::tasks::pour::physics`).
    PourPhysics,
    /// The moving table target of `crate::tasks::reach_target`.
    ReachTarget,
}

/// Parses a world name (`key` names the setting in errors).
pub fn world_kind(key: &str, v: &str) -> Result<WorldKind, String> {
    match v {
        "none" => Ok(WorldKind::None),
        "pour" => Ok(WorldKind::Pour),
        "pour-physics" => Ok(WorldKind::PourPhysics),
        "reach-target" => Ok(WorldKind::ReachTarget),
        other => Err(format!("{key} = {other:?}: expected \"none\", \"pour\", \"pour-physics\" or \"reach-target\"")),
    }
}

/// The fewest and most kernels the physics pouring world takes.
pub const KERNELS: (u64, u64) = (10, 5000);

/// Checks a kernel count (`key` names the setting in errors).
pub fn kernel_count(key: &str, k: u64) -> Result<usize, String> {
    if (KERNELS.0..=KERNELS.1).contains(&k) {
        Ok(k as usize)
    } else {
        Err(format!("{key} = {k}: must be {} to {} (0.45 kg of maize is about 1,600)", KERNELS.0, KERNELS.1))
    }
}

/// The `[realtime]` table of `config/lwr-sim.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawRealtime {
    /// `realtime.fifo_priority`.
    pub fifo_priority: Option<i64>,
    /// `realtime.spin`.
    pub spin: Option<String>,
    /// `realtime.cpu`.
    pub cpu: Option<i64>,
}

/// The `[fri]` table of `config/lwr-sim.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawFri {
    /// `fri.link`.
    pub link: Option<String>,
    /// `fri.sample_time`.
    pub sample_time: Option<String>,
    /// `fri.remote`.
    pub remote: Option<String>,
    /// `fri.bind`.
    pub bind: Option<String>,
    /// `fri.cycles_to_cmd`.
    pub cycles_to_cmd: Option<u32>,
    /// `fri.start_quality`.
    pub start_quality: Option<String>,
    /// `fri.misses_to_mon`.
    pub misses_to_mon: Option<u32>,
    /// `fri.min_quality`.
    pub min_quality: Option<String>,
    /// `fri.pacing`: `"realtime"` or `"lockstep"`.
    pub pacing: Option<String>,
    /// `fri.lockstep_timeout`.
    pub lockstep_timeout: Option<String>,
    /// `[fri.handshake]`: the convention the emulated KRL program follows.
    pub handshake: reblend_config::handshake::RawHandshake,
}

/// The `[joints]` table of `config/lwr-sim.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawJoints {
    /// `joints.bandwidth_hz`.
    pub bandwidth_hz: Option<f64>,
    /// `joints.damping`.
    pub damping: Option<f64>,
    /// `joints.delay_cycles`.
    pub delay_cycles: Option<usize>,
    /// `joints.quantum_deg`.
    pub quantum_deg: Option<f64>,
    /// `joints.home_deg`.
    pub home_deg: Option<Vec<f64>>,
    /// `joints.noise_std_deg`.
    pub noise_std_deg: Option<f64>,
    /// `joints.seed`.
    pub seed: Option<u64>,
    /// `joints.acceleration_deg_s2`.
    pub acceleration_deg_s2: Option<f64>,
}

/// The `[faults]` table of `config/lwr-sim.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawFaults {
    /// `faults.drop_rate`.
    pub drop_rate: Option<f64>,
    /// `faults.extra_latency`.
    pub extra_latency: Option<String>,
    /// `faults.when`.
    pub when: Option<String>,
    /// `faults.drives_off_at`.
    pub drives_off_at: Option<String>,
    /// `faults.drives_off_for`.
    pub drives_off_for: Option<String>,
    /// `faults.drives_off_from`: `"open"`, `"cmd"` or `"moving"`.
    pub drives_off_from: Option<String>,
}

/// The `[stats]` table of `config/lwr-sim.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawStats {
    /// `stats.dir`.
    pub dir: Option<String>,
}

impl Raw {
    /// The TOML text of this configuration (unset keys left out).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a Raw always serialises: plain options, strings and numbers")
    }
}

/// When the injected faults apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultWindow {
    /// From start to end.
    Always,
    /// Off at start; every SIGUSR1 toggles them.
    Sigusr1,
}

pub use reblend_config::{LinkKind, link_kind};

/// lwr-sim's validated configuration.
pub struct Config {
    /// The transport.
    pub link: LinkKind,
    /// The simulated arm and its FRI front.
    pub params: SimParams,
    /// FRI-UDP: where measurements go (reblendd's `robot.fri_address`).
    pub remote: SocketAddr,
    /// FRI-UDP: the address lwr-sim binds.
    pub bind: SocketAddr,
    /// Injected: share of answers treated as missing.
    pub drop_rate: f64,
    /// Injected: latency added to every answer \[s\].
    pub extra_latency: f64,
    /// When the injected faults apply.
    pub fault_window: FaultWindow,
    /// Injected: the drives off once, for a while (`None`: always on).
    pub drives_off: Option<crate::drives::DrivesWindow>,
    /// Directory of the `.hgrm` files (`None`: none written).
    pub stats_dir: Option<PathBuf>,
    /// SCHED_FIFO priority (`None`: SCHED_OTHER).
    pub fifo_priority: Option<i32>,
    /// Busy-wait for the answer this long before sleeping \[ns\].
    pub spin_ns: u64,
    /// CPU to pin to (`None`: any).
    pub cpu: Option<usize>,
    /// Lockstep pacing: the next measurement leaves as soon as the answer to the last is in,
    /// simulated time one sample time per cycle; a cycle without an answer within this is a
    /// missed answer (`None`: real-time pacing, one measurement per sample time).
    pub lockstep: Option<std::time::Duration>,
    /// `fri.lockstep_timeout`, also what `lwr-sim --lockstep` waits.
    pub lockstep_timeout: std::time::Duration,
    /// The world around the robot.
    pub world: WorldKind,
    /// The pouring world's balance-noise seed (the `k`-th pour reads `seed + k`).
    pub pour_seed: u64,
    /// The physics pouring world's kernels in cup A (`None`: [`INITIAL_MASS`]'s worth).
    ///
    /// [`INITIAL_MASS`]: crate::tasks::pour::INITIAL_MASS
    pub kernels: Option<usize>,
    /// In lockstep, how long the pouring world waits for reblendd to take each sample of
    /// cup B's position before the next measurement leaves (zero: it does not wait).
    pub lockstep_env_wait: std::time::Duration,
    /// What the world's environment state goes to reblendd through (`None`: exactly, every
    /// `tasks::pour::ENV_PERIOD`, as `camera.enabled = false` asks).
    pub camera: Option<crate::camera::CameraSpec>,
}

/// Validates `raw`.
pub fn config(raw: Raw) -> Result<Config, String> {
    let t =
        parse_duration(raw.fri.sample_time.as_deref().unwrap_or("1ms")).map_err(|e| format!("fri.sample_time: {e}"))?;
    if t < Duration::from_millis(1) || t > Duration::from_millis(100) {
        return Err(format!("fri.sample_time = {t:?}: FRI allows 1 to 100 ms"));
    }
    let addr = |key: &str, v: Option<&str>, d: &str| -> Result<SocketAddr, String> {
        let text = v.unwrap_or(d);
        text.parse().map_err(|_| format!("{key} = {text:?}: expected IP:PORT"))
    };
    let link = link_kind("fri.link", raw.fri.link.as_deref().unwrap_or("iceoryx2-board"))?;
    let remote = addr("fri.remote", raw.fri.remote.as_deref(), "127.0.0.1:49938")?;
    let bind = addr("fri.bind", raw.fri.bind.as_deref(), "127.0.0.1:49939")?;
    check_fri_addresses(bind, remote)?;
    let (start_quality, min_quality) = qualities(&raw.fri)?;
    let bandwidth_hz = raw.joints.bandwidth_hz.unwrap_or(DEFAULT_BANDWIDTH_HZ);
    if !(bandwidth_hz.is_finite() && bandwidth_hz > 0.0 && bandwidth_hz <= 0.2 / t.as_secs_f64()) {
        return Err(format!("joints.bandwidth_hz = {bandwidth_hz}: must be positive and at most 0.2 / sample_time"));
    }
    let home_deg = raw.joints.home_deg.clone().unwrap_or_else(|| reblend_lwr::HOME_DEG.to_vec());
    if home_deg.len() != 7 || home_deg.iter().any(|v| !v.is_finite()) {
        return Err("joints.home_deg: 7 finite angles [deg]".into());
    }
    let acc = raw.joints.acceleration_deg_s2.unwrap_or(600.0);
    // At least reblendd's minimum (1 °/s²): a positive 5e-324 is 0 in radians.
    if !(acc.is_finite() && acc >= 1.0) {
        return Err(format!("joints.acceleration_deg_s2 = {acc}: must be at least 1 °/s²"));
    }
    let JointModel { noise, damping, delay_cycles, quantum } = joint_model(&raw.joints)?;
    let (drop_rate, extra_latency, fault_window) = faults(&raw.faults)?;
    let home: [f64; 7] = std::array::from_fn(|j| home_deg[j].to_radians());
    let limits = JointLimits::lwr4(acc.to_radians());
    for (j, h) in home.iter().enumerate() {
        if *h < limits.pos_min[j] || *h > limits.pos_max[j] {
            return Err(format!("joints.home_deg[{j}] lies outside the joint limits"));
        }
    }
    let (lockstep_timeout, lockstep) = pacing(&raw.fri)?;
    let drives_off = drives_window(&raw.faults, t.as_secs_f64())?;
    let misses_to_mon = raw.fri.misses_to_mon.unwrap_or(3);
    if misses_to_mon < 2 {
        return Err(format!(
            "fri.misses_to_mon = {misses_to_mon}: must be at least 2 (one late answer is FRI's normal jitter)"
        ));
    }
    let world = world_kind("world.kind", raw.world.kind.as_deref().unwrap_or("none"))?;
    let pour_seed = raw.world.pour_seed.unwrap_or(1);
    let kernels = raw.world.kernels.map(|k| kernel_count("world.kernels", k)).transpose()?;
    let lockstep_env_wait = parse_duration(raw.world.lockstep_env_wait.as_deref().unwrap_or("5ms"))
        .map_err(|e| format!("world.lockstep_env_wait: {e}"))?;
    if lockstep_env_wait > std::time::Duration::from_secs(1) {
        return Err(format!(
            "world.lockstep_env_wait = {lockstep_env_wait:?}: must be at most 1 s (reblendd's longest robot.timeout)"
        ));
    }
    let camera = camera(&raw.camera, t)?;
    Ok(Config {
        camera,
        lockstep_timeout,
        world,
        pour_seed,
        kernels,
        lockstep_env_wait,
        lockstep,
        link,
        params: SimParams {
            sample_time: t.as_secs_f64(),
            bandwidth_hz,
            damping,
            delay_cycles,
            quantum: quantum.to_radians(),
            limits,
            noise_std: noise.to_radians(),
            seed: raw.joints.seed.unwrap_or(1),
            cycles_to_cmd: raw.fri.cycles_to_cmd.unwrap_or(100),
            start_quality,
            misses_to_mon,
            min_quality,
            home,
            step_tolerance: 1.5,
            handshake: reblend_config::handshake::handshake("fri.handshake", &raw.fri.handshake)?,
        },
        remote,
        bind,
        drop_rate,
        extra_latency: extra_latency.as_secs_f64(),
        fault_window,
        drives_off,
        spin_ns: {
            let d = parse_duration(raw.realtime.spin.as_deref().unwrap_or("0us"))
                .map_err(|e| format!("realtime.spin: {e}"))?;
            if d >= t {
                return Err(format!("realtime.spin = {d:?}: must be shorter than the sample time"));
            }
            d.as_nanos() as u64
        },
        fifo_priority: match raw.realtime.fifo_priority.unwrap_or(0) {
            0 => None,
            p @ 1..=99 => Some(p as i32),
            p => return Err(format!("realtime.fifo_priority = {p}: must be 0 or 1..99")),
        },
        cpu: reblend_config::cpu_setting(raw.realtime.cpu.unwrap_or(-1))?,
        stats_dir: match raw.stats.dir.as_deref().unwrap_or("") {
            "" => None,
            d => Some(PathBuf::from(d)),
        },
    })
}

/// The joint model's keys of `[joints]` (decision 54), checked.
struct JointModel {
    noise: f64,
    damping: f64,
    delay_cycles: usize,
    quantum: f64,
}

fn joint_model(joints: &RawJoints) -> Result<JointModel, String> {
    let noise = joints.noise_std_deg.unwrap_or(DEFAULT_NOISE_STD_DEG);
    if !(noise.is_finite() && (0.0..=1.0).contains(&noise)) {
        return Err(format!("joints.noise_std_deg = {noise}: must be in [0, 1]"));
    }
    let damping = joints.damping.unwrap_or(DEFAULT_DAMPING);
    if !(damping.is_finite() && (0.1..=2.0).contains(&damping)) {
        return Err(format!("joints.damping = {damping}: must be in [0.1, 2] (1 = critically damped)"));
    }
    let delay_cycles = joints.delay_cycles.unwrap_or(DEFAULT_DELAY_CYCLES);
    if delay_cycles > crate::arm::MAX_DELAY_CYCLES {
        return Err(format!("joints.delay_cycles = {delay_cycles}: must be at most {}", crate::arm::MAX_DELAY_CYCLES));
    }
    let quantum = joints.quantum_deg.unwrap_or(DEFAULT_QUANTUM_DEG);
    if !(quantum.is_finite() && (0.0..=0.1).contains(&quantum)) {
        return Err(format!("joints.quantum_deg = {quantum}: must be in [0, 0.1] (0 = exact)"));
    }
    Ok(JointModel { noise, damping, delay_cycles, quantum })
}

/// `fri.bind` (the robot's socket) and `fri.remote` (reblendd's): the remote one host (not
/// unspecified, broadcast or multicast, a port given), and not the robot's own socket: a
/// robot that sends its measurements to itself reads them back as answers. Call it again
/// after a command line moved either (`lwr-sim --remote`).
pub fn check_fri_addresses(bind: SocketAddr, remote: SocketAddr) -> Result<(), String> {
    let r = remote.ip().to_canonical();
    let many = r.is_unspecified() || r.is_multicast() || matches!(r, std::net::IpAddr::V4(v) if v.is_broadcast());
    if remote.port() == 0 || many {
        return Err(format!(
            "fri.remote = \"{remote}\": give the remote's own IP and port (not unspecified, broadcast or multicast)"
        ));
    }
    let b = bind.ip().to_canonical();
    if bind.port() == remote.port() && (b == r || b.is_unspecified()) {
        return Err(format!(
            "fri.bind = \"{bind}\" is fri.remote = \"{remote}\": the robot and the remote need an address each \
             (the robot would read its own measurements as answers)"
        ));
    }
    Ok(())
}

/// The `[camera]` table at sample time `t`: `None` if disabled.
fn camera(c: &RawCamera, t: Duration) -> Result<Option<crate::camera::CameraSpec>, String> {
    let d = crate::camera::CameraSpec::DEFAULT;
    let rate_hz = c.rate_hz.unwrap_or(d.rate_hz);
    let max_rate = 1.0 / t.as_secs_f64();
    if !(rate_hz.is_finite() && rate_hz >= 1.0 && rate_hz <= max_rate) {
        return Err(format!(
            "camera.rate_hz = {rate_hz}: must be from 1 Hz to one frame per sample time ({max_rate} Hz)"
        ));
    }
    let noise_mm = c.noise_mm.unwrap_or(d.noise_m * 1e3);
    if !(noise_mm.is_finite() && (0.0..=100.0).contains(&noise_mm)) {
        return Err(format!("camera.noise_mm = {noise_mm}: must be in [0, 100] mm"));
    }
    let latency = match &c.latency {
        Some(text) => parse_duration(text).map_err(|e| format!("camera.latency: {e}"))?.as_secs_f64(),
        None => d.latency_s,
    };
    if latency > 1.0 || latency * rate_hz >= crate::camera::QUEUE as f64 {
        return Err(format!(
            "camera.latency = {latency} s: must be at most 1 s and hold fewer than {} frames in flight at camera.rate_hz",
            crate::camera::QUEUE
        ));
    }
    let drop_rate = c.drop_rate.unwrap_or(d.drop_rate);
    if !(0.0..1.0).contains(&drop_rate) {
        return Err(format!("camera.drop_rate = {drop_rate}: must be in [0, 1) (1 would send nothing)"));
    }
    let spec = crate::camera::CameraSpec {
        rate_hz,
        noise_m: noise_mm * 1e-3,
        latency_s: latency,
        drop_rate,
        seed: c.seed.unwrap_or(d.seed),
    };
    Ok(c.enabled.unwrap_or(true).then_some(spec))
}

/// `[faults]`: the share of answers dropped, the latency added, when they apply.
fn faults(f: &RawFaults) -> Result<(f64, Duration, FaultWindow), String> {
    let drop_rate = f.drop_rate.unwrap_or(0.0);
    if !(0.0..=1.0).contains(&drop_rate) {
        return Err(format!("faults.drop_rate = {drop_rate}: must be in [0, 1]"));
    }
    let extra_latency = parse_duration(f.extra_latency.as_deref().unwrap_or("0us"))
        .map_err(|e| format!("faults.extra_latency: {e}"))?;
    let fault_window = match f.when.as_deref().unwrap_or("always") {
        "always" => FaultWindow::Always,
        "sigusr1" => FaultWindow::Sigusr1,
        other => return Err(format!("faults.when = {other:?}: expected \"always\" or \"sigusr1\"")),
    };
    Ok((drop_rate, extra_latency, fault_window))
}

/// `fri.start_quality` and `fri.min_quality`.
fn qualities(fri: &RawFri) -> Result<(Quality, Quality), String> {
    let start_quality = match fri.start_quality.as_deref().unwrap_or("perfect") {
        "bad" => Quality::Bad,
        "ok" => Quality::Ok,
        "perfect" => Quality::Perfect,
        other => return Err(format!("fri.start_quality = {other:?}: expected \"bad\", \"ok\" or \"perfect\"")),
    };
    let min_quality = match fri.min_quality.as_deref().unwrap_or("ok") {
        "unacceptable" => Quality::Unacceptable,
        "bad" => Quality::Bad,
        "ok" => Quality::Ok,
        "perfect" => Quality::Perfect,
        other => {
            return Err(format!(
                "fri.min_quality = {other:?}: expected \"unacceptable\", \"bad\", \"ok\" or \"perfect\""
            ));
        }
    };
    Ok((start_quality, min_quality))
}

/// `faults.drives_off_at`, `faults.drives_off_for` and `faults.drives_off_from`: both
/// durations or neither, the window at least one sample time `t` \[s\] long, each at most
/// an hour.
fn drives_window(f: &RawFaults, t: f64) -> Result<Option<crate::drives::DrivesWindow>, String> {
    let from =
        crate::drives::DrivesFrom::parse("faults.drives_off_from", f.drives_off_from.as_deref().unwrap_or("moving"))?;
    let dur = |key: &str, v: &str| -> Result<f64, String> {
        let d = parse_duration(v).map_err(|e| format!("{key}: {e}"))?.as_secs_f64();
        if d > 3600.0 {
            return Err(format!("{key} = {v:?}: must be at most 1 hour"));
        }
        Ok(d)
    };
    match (f.drives_off_at.as_deref(), f.drives_off_for.as_deref()) {
        (None, None) if f.drives_off_from.is_some() => {
            Err("faults.drives_off_from needs faults.drives_off_at and faults.drives_off_for".into())
        }
        (None, None) => Ok(None),
        (Some(_), None) => {
            Err("faults.drives_off_at needs faults.drives_off_for (how long the drives stay off)".into())
        }
        (None, Some(_)) => Err("faults.drives_off_for needs faults.drives_off_at (when the drives go off)".into()),
        (Some(at), Some(len)) => {
            let (at, duration) = (dur("faults.drives_off_at", at)?, dur("faults.drives_off_for", len)?);
            if duration < t {
                return Err(format!("faults.drives_off_for = {len:?}: must be at least one sample time"));
            }
            Ok(Some(crate::drives::DrivesWindow { from, at, duration }))
        }
    }
}

/// `fri.lockstep_timeout` and `fri.pacing`: the timeout, and the lockstep's if the pacing is
/// lockstep.
fn pacing(fri: &RawFri) -> Result<(Duration, Option<Duration>), String> {
    // Validated whatever the pacing: `lwr-sim --lockstep` uses it too.
    let lockstep_timeout = parse_duration(fri.lockstep_timeout.as_deref().unwrap_or("1s"))
        .map_err(|e| format!("fri.lockstep_timeout: {e}"))?;
    if lockstep_timeout.is_zero() || lockstep_timeout > std::time::Duration::from_secs(60) {
        return Err(format!("fri.lockstep_timeout = {lockstep_timeout:?}: must be in (0, 60 s]"));
    }
    let lockstep = match fri.pacing.as_deref().unwrap_or("realtime") {
        "realtime" => None,
        "lockstep" => Some(lockstep_timeout),
        other => return Err(format!("fri.pacing = {other:?}: expected \"realtime\" or \"lockstep\"")),
    };
    Ok((lockstep_timeout, lockstep))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_link_parses_back_from_its_name_and_the_message_lists_them_all() {
        for k in LinkKind::ALL {
            assert_eq!(LinkKind::parse(k.name()), Some(k));
        }
        assert_eq!(LinkKind::parse("udp"), None);
        assert_eq!(LinkKind::expected(&[]), r#""iceoryx2-board" or "fri-udp""#);
        assert_eq!(LinkKind::expected(&["loopback"]), r#""loopback", "iceoryx2-board" or "fri-udp""#);
        assert!(link_kind("fri.link", "iceoryx2").unwrap_err().contains("was removed"));
        assert_eq!(
            link_kind("fri.link", "udp").unwrap_err(),
            format!("fri.link = \"udp\": expected {}", LinkKind::expected(&[]))
        );
    }

    #[test]
    fn the_lockstep_env_wait_is_5_ms_by_default_zero_allowed_and_at_most_1_s() {
        use std::time::Duration;
        assert_eq!(from_toml("").unwrap().lockstep_env_wait, Duration::from_millis(5));
        assert_eq!(from_toml("[world]\nlockstep_env_wait = \"0s\"\n").unwrap().lockstep_env_wait, Duration::ZERO);
        for bad in ["1.5s", "5", "-1ms"] {
            let Err(e) = from_toml(&format!("[world]\nlockstep_env_wait = \"{bad}\"\n")) else {
                panic!("{bad} was accepted")
            };
            assert!(e.contains("world.lockstep_env_wait"), "{bad}: {e}");
        }
    }

    #[test]
    fn pacing_is_realtime_by_default_lockstep_on_request_and_nothing_else() {
        assert_eq!(from_toml("").unwrap().lockstep, None);
        let c = from_toml("[fri]\npacing = \"lockstep\"\n").unwrap();
        assert_eq!(c.lockstep, Some(std::time::Duration::from_secs(1)));
        let c = from_toml("[fri]\npacing = \"lockstep\"\nlockstep_timeout = \"250ms\"\n").unwrap();
        assert_eq!(c.lockstep, Some(std::time::Duration::from_millis(250)));
        for bad in ["[fri]\npacing = \"fast\"\n", "[fri]\npacing = \"lockstep\"\nlockstep_timeout = \"0s\"\n"] {
            let Err(e) = from_toml(bad) else { panic!("{bad} was accepted") };
            assert!(e.contains("fri.pacing") || e.contains("fri.lockstep_timeout"), "{bad}: {e}");
        }
    }

    /// The arm is realistic by default (decision 54) and exact on request; the joint
    /// model's keys are checked.
    #[test]
    fn the_joint_model_is_realistic_by_default_exact_on_request_and_checked() {
        let p = from_toml("").unwrap().params;
        assert_eq!((p.bandwidth_hz, p.damping, p.delay_cycles), (DEFAULT_BANDWIDTH_HZ, DEFAULT_DAMPING, 2));
        assert!(p.noise_std > 0.0 && p.quantum > 0.0 && p.damping < 1.0);
        let exact = "[joints]\ndamping = 1.0\ndelay_cycles = 0\nnoise_std_deg = 0.0\nquantum_deg = 0.0\n";
        let p = from_toml(exact).unwrap().params;
        assert_eq!((p.damping, p.delay_cycles, p.noise_std, p.quantum), (1.0, 0, 0.0, 0.0));
        for (bad, key) in [
            ("damping = 0.0", "joints.damping"),
            ("damping = nan", "joints.damping"),
            ("delay_cycles = 17", "joints.delay_cycles"),
            ("quantum_deg = -1.0", "joints.quantum_deg"),
            ("quantum_deg = 1.0", "joints.quantum_deg"),
        ] {
            let Err(e) = from_toml(&format!("[joints]\n{bad}\n")) else { panic!("{bad} was accepted") };
            assert!(e.contains(key), "{bad}: {e}");
        }
    }

    /// `lwr-sim --lockstep` waits the configured timeout, so the key is read and checked
    /// whatever `fri.pacing` says (it was ignored, and "0s" accepted, under realtime).
    #[test]
    fn the_lockstep_timeout_is_read_and_checked_under_either_pacing() {
        let c = from_toml("[fri]\nlockstep_timeout = \"100ms\"\n").unwrap();
        assert_eq!((c.lockstep, c.lockstep_timeout), (None, std::time::Duration::from_millis(100)));
        let Err(e) = from_toml("[fri]\nlockstep_timeout = \"0s\"\n") else { panic!("0s was accepted") };
        assert!(e.contains("fri.lockstep_timeout"), "{e}");
    }

    /// The robot's socket is not the remote's, and the remote is one host.
    #[test]
    fn bind_and_remote_are_distinct_and_the_remote_is_one_host() {
        let at = |bind: &str, remote: &str| from_toml(&format!("[fri]\nbind = \"{bind}\"\nremote = \"{remote}\"\n"));
        for (bind, remote) in [
            ("127.0.0.1:49938", "127.0.0.1:49938"),
            ("0.0.0.0:49938", "127.0.0.1:49938"),
            ("[::ffff:127.0.0.1]:49938", "127.0.0.1:49938"),
        ] {
            let Err(e) = at(bind, remote) else { panic!("{bind} → {remote} was accepted") };
            assert!(e.contains("need an address each"), "{bind} → {remote}: {e}");
        }
        for remote in ["255.255.255.255:49938", "224.0.0.1:49938", "0.0.0.0:49938", "127.0.0.1:0"] {
            let Err(e) = at("127.0.0.1:49939", remote) else { panic!("{remote} was accepted") };
            assert!(e.contains("fri.remote") && e.contains("own IP and port"), "{remote}: {e}");
        }
        assert!(at("127.0.0.1:49939", "127.0.0.1:49938").is_ok());
        assert!(at("127.0.0.1:0", "127.0.0.1:49938").is_ok(), "an ephemeral port for the robot");
        assert!(check_fri_addresses("127.0.0.1:5".parse().unwrap(), "127.0.0.1:5".parse().unwrap()).is_err());
        let Err(e) = from_toml("[joints]\nacceleration_deg_s2 = 5e-324\n") else { panic!("5e-324 was accepted") };
        assert!(e.contains("joints.acceleration_deg_s2") && e.contains("at least 1"), "{e}");
    }

    #[test]
    fn the_camera_is_on_by_default_off_on_request_and_every_key_is_checked() {
        use crate::camera::CameraSpec;
        assert_eq!(from_toml("").unwrap().camera, Some(CameraSpec::DEFAULT));
        assert_eq!(from_toml("[camera]\nenabled = false\n").unwrap().camera, None);
        let c = from_toml("[camera]\nrate_hz = 10.0\nnoise_mm = 0.0\nlatency = \"150ms\"\ndrop_rate = 0.0\nseed = 9\n")
            .unwrap()
            .camera
            .unwrap();
        assert_eq!(c, CameraSpec { rate_hz: 10.0, noise_m: 0.0, latency_s: 0.15, drop_rate: 0.0, seed: 9 });
        for (bad, key) in [
            ("rate_hz = 0.5", "camera.rate_hz"),
            ("rate_hz = 2000.0", "camera.rate_hz"),
            ("rate_hz = nan", "camera.rate_hz"),
            ("noise_mm = -1.0", "camera.noise_mm"),
            ("noise_mm = inf", "camera.noise_mm"),
            ("latency = \"2s\"", "camera.latency"),
            ("latency = \"80\"", "camera.latency"),
            ("drop_rate = 1.0", "camera.drop_rate"),
            ("drop_rate = -0.1", "camera.drop_rate"),
        ] {
            let Err(e) = from_toml(&format!("[camera]\n{bad}\n")) else { panic!("{bad} was accepted") };
            assert!(e.contains(key), "{bad}: {e}");
        }
        // Checked even when disabled: a typo is an error, not a surprise when enabled.
        assert!(from_toml("[camera]\nenabled = false\nrate_hz = 0.0\n").is_err());
        let Err(e) = from_toml("[camera]\nexposure = 1.0\n") else { panic!("an unknown key was accepted") };
        assert!(e.contains("exposure"), "{e}");
        assert_eq!(from_toml("[world]\nkind = \"reach-target\"\n").unwrap().world, WorldKind::ReachTarget);
        let Err(e) = from_toml("[world]\nkind = \"reach\"\n") else { panic!("kind \"reach\" was accepted") };
        assert!(e.contains("\"reach-target\""), "{e}");
    }

    /// The drives-off window: both keys or neither, a known trigger, one sample time at least.
    #[test]
    fn the_drives_off_window_needs_both_keys_a_known_trigger_and_a_length() {
        use crate::drives::{DrivesFrom, DrivesWindow};
        assert_eq!(from_toml("").unwrap().drives_off, None);
        let c = from_toml("[faults]\ndrives_off_at = \"500ms\"\ndrives_off_for = \"1s\"\n").unwrap();
        assert_eq!(c.drives_off, Some(DrivesWindow { from: DrivesFrom::Moving, at: 0.5, duration: 1.0 }));
        let c = from_toml("[faults]\ndrives_off_at = \"0s\"\ndrives_off_for = \"1ms\"\ndrives_off_from = \"open\"\n");
        assert_eq!(c.unwrap().drives_off.unwrap().from, DrivesFrom::Open);
        for (bad, key) in [
            ("drives_off_at = \"1s\"\n", "faults.drives_off_at"),
            ("drives_off_for = \"1s\"\n", "faults.drives_off_for"),
            ("drives_off_from = \"cmd\"\n", "faults.drives_off_from"),
            ("drives_off_at = \"1s\"\ndrives_off_for = \"0s\"\n", "faults.drives_off_for"),
            ("drives_off_at = \"1s\"\ndrives_off_for = \"2h\"\n", "faults.drives_off_for"),
            ("drives_off_at = \"5000s\"\ndrives_off_for = \"1s\"\n", "faults.drives_off_at"),
            (
                "drives_off_at = \"1s\"\ndrives_off_for = \"1s\"\ndrives_off_from = \"start\"\n",
                "faults.drives_off_from",
            ),
            ("drives_off = true\n", "drives_off"),
        ] {
            let Err(e) = from_toml(&format!("[faults]\n{bad}")) else { panic!("{bad} was accepted") };
            assert!(e.contains(key), "{bad}: {e}");
        }
    }

    /// Below its documented minimum, `fri.misses_to_mon` is an error, not quietly 2.
    #[test]
    fn misses_to_mon_below_two_is_refused() {
        assert_eq!(from_toml("[fri]\nmisses_to_mon = 2\n").unwrap().params.misses_to_mon, 2);
        for n in [0, 1] {
            let Err(e) = from_toml(&format!("[fri]\nmisses_to_mon = {n}\n")) else { panic!("{n} was accepted") };
            assert!(e.contains("fri.misses_to_mon") && e.contains("at least 2"), "{e}");
        }
    }

    /// `[fri.handshake]` chooses the emulated KRL program's convention, checked as reblendd's.
    #[test]
    fn the_handshake_table_chooses_the_krl_programs_convention() {
        use reblend_lwr::fri::Preset;
        assert_eq!(from_toml("").unwrap().params.handshake, Preset::Reblend.handshake());
        let c = from_toml("[fri.handshake]\npreset = \"centro-piaggio\"\n").unwrap();
        assert_eq!(c.params.handshake, Preset::CentroPiaggio.handshake());
        for (bad, key) in [("preset = \"stanford\"", "fri.handshake.preset"), ("index = 13", "fri.handshake.index")] {
            let Err(e) = from_toml(&format!("[fri.handshake]\n{bad}\n")) else { panic!("{bad} was accepted") };
            assert!(e.contains(key), "{bad}: {e}");
        }
    }
}
