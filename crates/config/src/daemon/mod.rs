//! reblendd's configuration: `RawConfig` (serde, every key optional) → `validate()` →
//! `Config` (typed, checked). A bad file fails at start naming the file, key and reason.

mod sections;

pub use sections::*;

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::LinkKind;
use crate::parse_duration;
use anyhow::{Context, Result, anyhow};
use reblend_ipc::MAX_DOF;
use reblend_lwr::limits::{ACCELERATION_CAP_DEG_S2, JointLimits, LWR4_POSITION_DEG, LWR4_VELOCITY_DEG_S};
use reblend_maths::blend::{GlideBounds, WeightFilter};
use reblend_maths::model::Model;
use serde::{Deserialize, Serialize};

/// `config/reblendd.toml` as written: every key optional, unknown keys refused.
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawConfig {
    /// `instance`.
    pub instance: Option<String>,
    /// `model`.
    pub model: Option<PathBuf>,
    /// `loop`.
    #[serde(rename = "loop")]
    pub loop_: RawLoop,
    /// `realtime`.
    pub realtime: RawRealtime,
    /// `robot`.
    pub robot: RawRobot,
    /// `limits`.
    pub limits: RawLimits,
    /// `blend`.
    pub blend: RawBlend,
    /// `telemetry`.
    pub telemetry: RawTelemetry,
    /// `stats`.
    pub stats: RawStats,
    /// `models`.
    pub models: RawModels,
}

/// The `[loop]` table of `config/reblendd.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawLoop {
    /// `loop.rate_hz`.
    pub rate_hz: Option<f64>,
    /// `loop.pacing`.
    pub pacing: Option<String>,
    /// `loop.warmup_ticks`.
    pub warmup_ticks: Option<u64>,
    /// `loop.env_poll`.
    pub env_poll: Option<String>,
}

/// The `[realtime]` table of `config/reblendd.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawRealtime {
    /// `realtime.fifo_priority`.
    pub fifo_priority: Option<i64>,
    /// `realtime.lock_memory`.
    pub lock_memory: Option<bool>,
    /// `realtime.cpu`.
    pub cpu: Option<i64>,
    /// `realtime.enforce`.
    pub enforce: Option<bool>,
    /// `realtime.keep_awake`.
    pub keep_awake: Option<bool>,
    /// `realtime.cpu_dma_latency_us`: µs, -1, or `"auto"`.
    pub cpu_dma_latency_us: Option<RawLatency>,
}

/// `realtime.cpu_dma_latency_us` as written: a number of µs (-1: no request) or a word.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum RawLatency {
    /// µs, or -1.
    Us(i64),
    /// `"auto"` (anything else is refused).
    Word(String),
}

/// The CPU wake-up latency request the RT thread holds while the loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CpuLatency {
    /// No request (`-1`).
    Off,
    /// Hold this many µs; a refusal is a failed real-time setting.
    Hold(u32),
    /// `"auto"`, the default: hold 0 µs when the RT thread runs SCHED_FIFO, as cyclictest
    /// does; a refusal (not root) is reported and is no failed setting.
    WithFifo,
}

/// The `[robot]` table of `config/reblendd.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawRobot {
    /// `robot.link`.
    pub link: Option<String>,
    /// `robot.home_deg`.
    pub home_deg: Option<Vec<f64>>,
    /// `robot.fri_address`.
    pub fri_address: Option<String>,
    /// `robot.krc_address`.
    pub krc_address: Option<String>,
    /// `robot.timeout`.
    pub timeout: Option<String>,
    /// `robot.spin`.
    pub spin: Option<String>,
    /// `robot.allow_unprivileged_port`.
    pub allow_unprivileged_port: Option<bool>,
    /// `[robot.handshake]`.
    pub handshake: crate::handshake::RawHandshake,
}

/// The `[limits]` table of `config/reblendd.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawLimits {
    /// `limits.position_deg`.
    pub position_deg: Option<Vec<f64>>,
    /// `limits.velocity_deg_s`.
    pub velocity_deg_s: Option<Vec<f64>>,
    /// `limits.acceleration_deg_s2`.
    pub acceleration_deg_s2: Option<Vec<f64>>,
}

/// How the daemon chooses a model's `α_s` at load (`blend.alpha_s`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AlphaS {
    /// The fastest glide whose bound ([`reblend_maths::blend::GlideBounds`]) keeps the motion within
    /// `blend.limit_margin` of the joint limits for any sequence of updates (second-order
    /// filter only; otherwise the model's).
    Auto,
    /// The model file's `alpha_s`.
    Model,
    /// This value \[1/s\].
    Fixed(f64),
}

/// The smallest `limits.position_deg` \[deg\] (a range of ±0.1°).
pub const MIN_POSITION_DEG: f64 = 0.1;
/// The smallest `limits.velocity_deg_s` \[deg/s\].
pub const MIN_VELOCITY_DEG_S: f64 = 0.1;
/// The smallest `limits.acceleration_deg_s2` \[deg/s²\].
pub const MIN_ACCELERATION_DEG_S2: f64 = 1.0;

/// Default `blend.limit_margin`.
pub const DEFAULT_LIMIT_MARGIN: f64 = 0.7;
/// The fastest `α_s` `auto` chooses \[1/s\] (a mean delay of 50 ms).
pub const AUTO_ALPHA_S_MAX: f64 = 20.0;

/// The `[blend]` table of `config/reblendd.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawBlend {
    /// `blend.filter`.
    pub filter: Option<String>,
    /// `blend.alpha_s`: `"auto"`, `"model"` or a number \[1/s\].
    pub alpha_s: Option<toml::Value>,
    /// `blend.limit_margin`.
    pub limit_margin: Option<f64>,
    /// `blend.start_blend`.
    pub start_blend: Option<String>,
    /// `blend.prune`.
    pub prune: Option<f64>,
}

/// The `[telemetry]` table of `config/reblendd.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawTelemetry {
    /// `telemetry.rate_hz`.
    pub rate_hz: Option<f64>,
}

/// The `[stats]` table of `config/reblendd.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawStats {
    /// `stats.dir`.
    pub dir: Option<String>,
}

/// The `[models]` table of `config/reblendd.toml`, as written (every key optional).
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawModels {
    /// `models.max_file_mib`.
    pub max_file_mib: Option<f64>,
    /// `models.max_entries`.
    pub max_entries: Option<u64>,
    /// `models.max_basis`.
    pub max_basis: Option<u64>,
    /// `models.tick_budget`.
    pub tick_budget: Option<f64>,
    /// `models.load_timeout`.
    pub load_timeout: Option<String>,
}

/// What a model must fit to be loaded (`[models]`).
#[derive(Debug, Clone, Copy)]
pub struct ModelLimits {
    /// Largest model file \[bytes\].
    pub max_file_bytes: u64,
    /// Most database entries.
    pub max_entries: usize,
    /// Most basis functions per DMP.
    pub max_basis: usize,
    /// Share of the period the blend's step may take, by a timed trial at load.
    pub tick_budget: f64,
    /// Longest a load may take before it is abandoned.
    pub load_timeout: Duration,
}

/// The robot link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    /// The setpoint becomes the measurement.
    Loopback,
    /// FRI 1.x over UDP: reblendd is the remote, bound to `fri_address`.
    FriUdp,
    /// FRI 1.x frames on iceoryx2 blackboard entries, read and written by the RT thread
    /// itself (no bridge thread; lwr-sim with `fri.link = "iceoryx2-board"`).
    Iceoryx2Board,
}

/// What paces the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// Absolute deadlines on CLOCK_MONOTONIC.
    Timer,
    /// One tick per robot measurement (FRI); a timeout is a fault.
    Robot,
}

/// The validated configuration.
#[derive(Debug, Clone)]
pub struct Config {
    /// Instance name: services live under `reblend/<instance>/`.
    pub instance: String,
    /// Model file loaded at start (relative paths resolved against the config's folder).
    pub model: Option<PathBuf>,
    /// Loop rate \[Hz\] (timer pacing; robot pacing follows the robot).
    pub rate_hz: f64,
    /// Ticks before the allocation counter is armed.
    pub warmup_ticks: u64,
    /// The env thread's longest sleep without a client's wake-up.
    pub env_poll: Duration,
    /// SCHED_FIFO priority of the RT thread (`None`: SCHED_OTHER).
    pub fifo_priority: Option<i32>,
    /// `mlockall` before the loop.
    pub lock_memory: bool,
    /// CPU the RT thread is pinned to (`None`: any).
    pub cpu: Option<usize>,
    /// Refuse to run when a requested real-time setting fails.
    pub enforce: bool,
    /// One SCHED_IDLE busy thread per CPU, so no vCPU halts (see config/reblendd.toml).
    pub keep_awake: bool,
    /// The CPU wake-up latency to hold on `/dev/cpu_dma_latency` while the loop runs.
    pub cpu_dma_latency_us: CpuLatency,
    /// The robot link.
    pub link: Link,
    /// What paces the loop.
    pub pacing: Pacing,
    /// FRI-UDP: the address reblendd binds (the KRC sends its measurements here).
    pub fri_address: std::net::SocketAddr,
    /// FRI-UDP: the robot's address; every other sender is dropped.
    pub krc_address: std::net::SocketAddr,
    /// FRI-UDP: a process that may bind privileged ports (root) still binds a
    /// `fri_address` port any local user could bind first (see [`fri_port_policy`]).
    pub allow_unprivileged_port: bool,
    /// The FRI links: the command-mode convention with the KRC's KRL program.
    pub handshake: reblend_lwr::fri::Handshake,
    /// Robot pacing: no measurement within this is a fault.
    pub robot_timeout: Duration,
    /// Blackboard link: how long the RT thread busy-waits for the next measurement.
    pub robot_spin: Duration,
    /// Loopback robot's start pose \[rad\].
    pub home: Vec<f64>,
    /// Joint limits every setpoint is held to.
    pub limits: JointLimits,
    /// Weight filter of the blend.
    pub filter: WeightFilter,
    /// How a model's `α_s` is chosen at load.
    pub alpha_s: AlphaS,
    /// `auto` keeps the glide's bound within this fraction of the joint limits.
    pub limit_margin: f64,
    /// Time over which a start's offset to the blend fades out.
    pub start_blend: Duration,
    /// The pruned blend's `ε` (entries below `ε` of the strongest left out); 0: dense.
    pub prune: f64,
    /// A telemetry snapshot every this many ticks.
    pub telemetry_every: u64,
    /// Directory of the `.hgrm` files (`None`: statistics disabled).
    pub stats_dir: Option<PathBuf>,
    /// What a model must fit.
    pub models: ModelLimits,
}

impl Config {
    /// Built-in defaults (what an empty file gives).
    pub fn defaults() -> Result<Self> {
        Self::from_raw(RawConfig::default(), Path::new(".")).map_err(|e| anyhow!("built-in defaults: {e}"))
    }

    /// Reads and validates `path`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading config {}", path.display()))?;
        Self::from_toml(&text, path)
    }

    /// Parses and validates a configuration's text; errors name `path` (relative paths in
    /// it resolve against its folder).
    pub fn from_toml(text: &str, path: &Path) -> Result<Self> {
        let raw: RawConfig = toml::from_str(text).map_err(|e| anyhow!("config {}: {e}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::from_raw(raw, base).map_err(|e| anyhow!("config {}: {e}", path.display()))
    }

    /// Validates `raw`; relative paths in it resolve against `base`.
    pub fn from_raw(raw: RawConfig, base: &Path) -> Result<Self, String> {
        let instance = raw.instance.unwrap_or_else(|| "default".into());
        reblend_ipc::check_instance(&instance).map_err(|e| format!("instance: {e}"))?;
        let rate_hz = raw.loop_.rate_hz.unwrap_or(1000.0);
        if !(rate_hz.is_finite() && (1.0..=10_000.0).contains(&rate_hz)) {
            return Err(format!("loop.rate_hz = {rate_hz}: must be between 1 and 10000 Hz"));
        }
        let pacing = match raw.loop_.pacing.as_deref().unwrap_or("timer") {
            "timer" => Pacing::Timer,
            "robot" => Pacing::Robot,
            other => return Err(format!("loop.pacing = {other:?}: expected \"timer\" or \"robot\"")),
        };
        let env_poll = parse_duration(raw.loop_.env_poll.as_deref().unwrap_or("2ms"))
            .map_err(|e| format!("loop.env_poll: {e}"))?;
        if env_poll < Duration::from_micros(10) || env_poll > Duration::from_millis(100) {
            return Err(format!("loop.env_poll = {env_poll:?}: must be between 10 µs and 100 ms"));
        }
        let fifo_priority = match raw.realtime.fifo_priority.unwrap_or(0) {
            0 => None,
            p @ 1..=99 => Some(p as i32),
            p => return Err(format!("realtime.fifo_priority = {p}: must be 0 (SCHED_OTHER) or 1..99")),
        };
        let cpu = crate::cpu_setting(raw.realtime.cpu.unwrap_or(-1))?;
        let cpu_dma_latency_us = cpu_latency(&raw.realtime.cpu_dma_latency_us)?;
        let link = robot_link(raw.robot.link.as_deref(), pacing)?;
        let (fri_address, krc_address) = fri_addresses(&raw.robot)?;
        let allow_unprivileged_port = raw.robot.allow_unprivileged_port.unwrap_or(false);
        let handshake = crate::handshake::handshake("robot.handshake", &raw.robot.handshake)?;
        let robot_timeout = parse_duration(raw.robot.timeout.as_deref().unwrap_or("10ms"))
            .map_err(|e| format!("robot.timeout: {e}"))?;
        if robot_timeout < Duration::from_millis(1) || robot_timeout > Duration::from_secs(1) {
            return Err(format!("robot.timeout = {robot_timeout:?}: must be between 1 ms and 1 s"));
        }
        let robot_spin =
            parse_duration(raw.robot.spin.as_deref().unwrap_or("0us")).map_err(|e| format!("robot.spin: {e}"))?;
        if robot_spin > Duration::from_millis(1) {
            return Err(format!("robot.spin = {robot_spin:?}: at most 1 ms"));
        }
        let d2r = std::f64::consts::PI / 180.0;
        let (home, limits) = home_and_limits(&raw.robot, &raw.limits)?;
        let filter: WeightFilter =
            raw.blend.filter.as_deref().unwrap_or("second").parse().map_err(|e| format!("blend.filter: {e}"))?;
        let alpha_s = alpha_s_setting(&raw.blend.alpha_s)?;
        let limit_margin = raw.blend.limit_margin.unwrap_or(DEFAULT_LIMIT_MARGIN);
        if !(limit_margin.is_finite() && limit_margin > 0.0 && limit_margin <= 1.0) {
            return Err(format!("blend.limit_margin = {limit_margin}: must be in (0, 1]"));
        }
        let prune = raw.blend.prune.unwrap_or(0.0);
        if !(prune.is_finite() && (0.0..1e-2).contains(&prune)) {
            return Err(format!("blend.prune = {prune}: must be 0 (dense) or in (0, 0.01)"));
        }
        let start_blend = parse_duration(raw.blend.start_blend.as_deref().unwrap_or("1s"))
            .map_err(|e| format!("blend.start_blend: {e}"))?;
        if start_blend > Duration::from_secs(60) {
            return Err("blend.start_blend: at most 60 s".into());
        }
        let warmup_ticks = raw.loop_.warmup_ticks.unwrap_or(100);
        if warmup_ticks > 1_000_000 {
            return Err(format!(
                "loop.warmup_ticks = {warmup_ticks}: at most 1000000, so the RT thread's allocation counter arms \
                 (at 1 kHz that is 1000 s after start)"
            ));
        }
        // Unset: 50 Hz, or the loop's rate when that is slower.
        let telemetry_hz = raw.telemetry.rate_hz.unwrap_or(50f64.min(rate_hz));
        if !(telemetry_hz.is_finite() && telemetry_hz > 0.0 && telemetry_hz <= rate_hz) {
            return Err(format!(
                "telemetry.rate_hz = {telemetry_hz}: must be positive and at most loop.rate_hz ({rate_hz})"
            ));
        }
        let models = model_limits(&raw.models)?;
        let stats_dir = match raw.stats.dir.as_deref().unwrap_or("stats") {
            "" => None,
            d => Some(PathBuf::from(d)),
        };
        Ok(Self {
            instance,
            model: raw.model.map(|m| if m.is_relative() { base.join(m) } else { m }),
            rate_hz,
            warmup_ticks,
            env_poll,
            fifo_priority,
            lock_memory: raw.realtime.lock_memory.unwrap_or(false),
            cpu,
            enforce: raw.realtime.enforce.unwrap_or(false),
            keep_awake: raw.realtime.keep_awake.unwrap_or(false),
            cpu_dma_latency_us,
            link,
            pacing,
            fri_address,
            krc_address,
            allow_unprivileged_port,
            handshake,
            robot_timeout,
            robot_spin,
            home: home.iter().map(|h| h * d2r).collect(),
            limits,
            filter,
            alpha_s,
            limit_margin,
            prune,
            start_blend,
            telemetry_every: (rate_hz / telemetry_hz).round().max(1.0) as u64,
            stats_dir,
            models,
        })
    }

    /// The `α_s` \[1/s\] a model runs with under this configuration, and a sentence on
    /// how it was chosen (for the log). `bounds` are the model's
    /// [`glide_bounds`](reblend_maths::blend::BlendedPolicy::glide_bounds). Allocates: off the RT
    /// thread.
    pub fn alpha_s_for(&self, model: &Model, bounds: &GlideBounds) -> (f64, String) {
        match self.alpha_s {
            AlphaS::Fixed(a) => (a, format!("α_s = {a} 1/s (blend.alpha_s)")),
            AlphaS::Model => (model.alpha_s, format!("α_s = {} 1/s (the model's)", model.alpha_s)),
            AlphaS::Auto if self.filter != WeightFilter::Second => (
                model.alpha_s,
                format!(
                    "α_s = {} 1/s (the model's: blend.alpha_s = \"auto\" needs the second-order filter)",
                    model.alpha_s
                ),
            ),
            AlphaS::Auto => {
                let (v, a) = (&self.limits.vel_max[..self.home.len()], &self.limits.acc_max[..self.home.len()]);
                match bounds.fastest_alpha_s(v, a, self.limit_margin, AUTO_ALPHA_S_MAX) {
                    Ok(alpha) => (
                        alpha,
                        format!(
                            "α_s = {alpha:.4} 1/s (auto: the fastest glide whose bound stays within {} of the joint limits)",
                            self.limit_margin
                        ),
                    ),
                    Err(e) => (
                        model.alpha_s,
                        format!("α_s = {} 1/s (the model's; auto found no safe glide: {e})", model.alpha_s),
                    ),
                }
            }
        }
    }

    /// A warning, if the model's demonstrations alone (no glide) move a joint faster or
    /// accelerate it harder than this configuration's limits allow: the limiter then holds
    /// the robot within the limits, so it does not follow the demonstrations. `None` if
    /// they stay within. Sent with the load's reply and logged.
    pub fn limits_warning(&self, bounds: &GlideBounds) -> Option<String> {
        let (v, a) = (&self.limits.vel_max[..self.home.len()], &self.limits.acc_max[..self.home.len()]);
        let (n, rv, ra) = bounds.beyond_limits(v, a)?;
        // Bounded length whatever the ratios (the reply holds 256 bytes).
        let ratio = |r: f64| if r < 1e4 { format!("{r:.2}") } else { format!("{r:.1e}") };
        Some(format!(
            "warning: the demonstrations alone take joint {n} to up to {}× its velocity and {}× its acceleration limit; \
             the limiter holds the robot within the limits, so it will not follow them",
            ratio(rv),
            ratio(ra)
        ))
    }

    /// The period \[ns\].
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

impl RawConfig {
    /// The TOML text of this configuration (unset keys left out), e.g. for a harness that
    /// starts daemons with settings of its own.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a RawConfig always serialises: plain options, strings and numbers")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config> {
        Config::from_toml(text, Path::new("/etc/reblendd.toml"))
    }

    /// The load's warning fits the reply with its prefix whatever the ratios.
    #[test]
    fn the_limits_warning_fits_the_reply_at_any_ratio() {
        let c = parse("").unwrap();
        let mut b = GlideBounds {
            spread: vec![0.0; 7],
            rate_spread: vec![0.0; 7],
            rate: vec![0.0; 7],
            curvature: vec![0.0; 7],
            tau_min: 1.0,
            tau_max: 1.0,
        };
        assert_eq!(c.limits_warning(&b), None);
        b.rate[3] = 1e300;
        b.curvature[3] = 1e300;
        let w = c.limits_warning(&b).unwrap();
        assert!(w.contains("joint 3 to up to") && w.contains("e29"), "{w}");
        assert!(format!("model swapped in; {w}").len() <= reblend_ipc::TEXT, "{} bytes: {w}", w.len());
    }

    /// The wake-up latency request: "auto" (with SCHED_FIFO) by default, none, 0 µs up to
    /// 1 s, and nothing else.
    #[test]
    fn the_cpu_latency_request_is_auto_by_default_and_checked() {
        let at = |v: &str| parse(&format!("[realtime]\ncpu_dma_latency_us = {v}\n"));
        assert_eq!(parse("").unwrap().cpu_dma_latency_us, CpuLatency::WithFifo);
        assert_eq!(at("\"auto\"").unwrap().cpu_dma_latency_us, CpuLatency::WithFifo);
        assert_eq!(at("-1").unwrap().cpu_dma_latency_us, CpuLatency::Off);
        assert_eq!(at("0").unwrap().cpu_dma_latency_us, CpuLatency::Hold(0));
        assert_eq!(at("1000000").unwrap().cpu_dma_latency_us, CpuLatency::Hold(1_000_000));
        for bad in ["-2", "1000001", "\"fast\"", "\"\""] {
            let e = at(bad).unwrap_err().to_string();
            assert!(
                e.contains("realtime.cpu_dma_latency_us = ") && e.contains("\"auto\", -1 (no request)"),
                "{bad}: {e}"
            );
        }
        assert!(at("1.5").is_err(), "a fraction of a µs is no setting");
        // What the bench and the tests write comes back as written.
        let mut raw = RawConfig::default();
        raw.realtime.cpu_dma_latency_us = Some(RawLatency::Us(-1));
        assert_eq!(parse(&raw.to_toml()).unwrap().cpu_dma_latency_us, CpuLatency::Off);
        raw.realtime.cpu_dma_latency_us = Some(RawLatency::Word("auto".into()));
        assert_eq!(parse(&raw.to_toml()).unwrap().cpu_dma_latency_us, CpuLatency::WithFifo);
    }

    /// A warm-up so long that the allocation counter would never arm is refused.
    #[test]
    fn a_warm_up_that_never_ends_is_refused() {
        assert_eq!(parse("[loop]\nwarmup_ticks = 1000000\n").unwrap().warmup_ticks, 1_000_000);
        let e = parse("[loop]\nwarmup_ticks = 100000000000\n").unwrap_err().to_string();
        assert!(e.contains("loop.warmup_ticks = 100000000000") && e.contains("arms"), "{e}");
    }

    /// A slow loop alone is a valid config: the telemetry's default follows it down.
    #[test]
    fn a_loop_slower_than_the_telemetry_default_needs_no_telemetry_key() {
        let c = parse("[loop]\nrate_hz = 10\n").unwrap();
        assert_eq!(c.telemetry_every, 1);
        assert_eq!(parse("").unwrap().telemetry_every, 20);
        let e = parse("[loop]\nrate_hz = 10\n[telemetry]\nrate_hz = 50\n").unwrap_err().to_string();
        assert!(e.contains("telemetry.rate_hz = 50"), "{e}");
    }

    #[test]
    fn limits_beyond_the_hardware_are_refused_naming_the_key_and_the_limit() {
        let e = parse("[limits]\nposition_deg = [1700, 120, 170, 120, 170, 120, 170]\n").unwrap_err().to_string();
        assert!(e.contains("limits.position_deg[0] = 1700°") && e.contains("170°"), "{e}");
        let e = parse("[limits]\nvelocity_deg_s = [112.5, 112.5, 112.5, 112.5, 1e9, 112.5, 112.5]\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("limits.velocity_deg_s[4]") && e.contains("180 °/s"), "{e}");
        let e =
            parse("[limits]\nacceleration_deg_s2 = [300, 300, 300, 300, 300, 300, 5000]\n").unwrap_err().to_string();
        assert!(e.contains("limits.acceleration_deg_s2[6]"), "{e}");
        // Tighter than the hardware is what the keys are for.
        let c = parse("[limits]\nvelocity_deg_s = [50, 50, 50, 50, 50, 50, 50]\n").unwrap();
        assert!((c.limits.vel_max[0] - 50f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn the_robot_is_named_by_its_own_address_and_model_limits_are_checked() {
        let c = parse("").unwrap();
        assert_eq!(c.krc_address, "127.0.0.1:49939".parse().unwrap());
        assert!(parse("[robot]\nkrc_address = \"0.0.0.0:49939\"\n").unwrap_err().to_string().contains("krc_address"));
        assert!(parse("[robot]\nkrc_address = \"127.0.0.1:0\"\n").is_err());
        let same = parse("[robot]\nfri_address = \"127.0.0.1:49938\"\nkrc_address = \"127.0.0.1:49938\"\n");
        assert!(same.unwrap_err().to_string().contains("need an address each"));
        assert_eq!((c.models.max_entries, c.models.max_basis, c.models.max_file_bytes), (1000, 500, 16 << 20));
        assert!(parse("[models]\ntick_budget = 1.5\n").unwrap_err().to_string().contains("models.tick_budget"));
        assert!(parse("[models]\nmax_entries = 0\n").is_err());
    }

    /// Limits that are positive but degenerate (5e-324 °/s is 0 in radians: a home then
    /// answers "homing" forever) are refused below sane minima; the minima themselves pass.
    #[test]
    fn limits_below_the_minima_are_refused() {
        let at = |key: &str, j: usize, v: &str| {
            let mut vals = ["50"; 7];
            vals[j] = v;
            parse(&format!("[limits]\n{key} = [{}]\n", vals.join(", ")))
        };
        for (key, j, bad) in [
            ("velocity_deg_s", 3, "5e-324"),
            ("velocity_deg_s", 0, "0.09"),
            ("acceleration_deg_s2", 6, "1e-300"),
            ("acceleration_deg_s2", 2, "0.5"),
            ("position_deg", 1, "1e-9"),
            ("position_deg", 4, "0.05"),
        ] {
            let e = at(key, j, bad).unwrap_err().to_string();
            assert!(
                e.contains(&format!("limits.{key}[{j}] = ")) && e.contains("below the minimum"),
                "{key} {bad}: {e}"
            );
        }
        // The minima are allowed (home at 0 fits a ±0.1° range).
        let c = parse(
            "[robot]\nhome_deg = [0, 0, 0, 0, 0, 0, 0]\n[limits]\nposition_deg = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]\n\
             velocity_deg_s = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]\nacceleration_deg_s2 = [1, 1, 1, 1, 1, 1, 1]\n",
        )
        .unwrap();
        assert!(c.limits.vel_max.iter().take(7).all(|v| *v > 1e-3) && c.limits.acc_max[0] > 1e-2);
    }

    /// The robot is one host: no broadcast, multicast or unspecified krc_address, and
    /// reblendd bound to every address on the robot's port would answer itself.
    #[test]
    fn the_robot_address_is_one_host() {
        for bad in [
            "255.255.255.255:49939",
            "224.0.0.1:49939",
            "239.1.2.3:49939",
            "[ff02::1]:49939",
            "[::]:49939",
            "0.0.0.0:49939",
            "[::ffff:255.255.255.255]:49939",
        ] {
            let e = parse(&format!("[robot]\nkrc_address = \"{bad}\"\n")).unwrap_err().to_string();
            assert!(e.contains("robot.krc_address") && e.contains("robot's own IP"), "{bad}: {e}");
        }
        for bad in ["255.255.255.255:49938", "224.0.0.1:49938"] {
            let e = parse(&format!("[robot]\nfri_address = \"{bad}\"\n")).unwrap_err().to_string();
            assert!(e.contains("robot.fri_address") && e.contains("unicast"), "{bad}: {e}");
        }
        let e = parse("[robot]\nfri_address = \"0.0.0.0:49939\"\n").unwrap_err().to_string();
        assert!(e.contains("need an address each"), "{e}");
        let e = parse("[robot]\nfri_address = \"127.0.0.1:49939\"\nkrc_address = \"[::ffff:127.0.0.1]:49939\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("need an address each"), "{e}");
        // A real robot on its own network, reblendd on every address: fine.
        let c = parse("[robot]\nfri_address = \"0.0.0.0:938\"\nkrc_address = \"192.168.0.20:49939\"\n").unwrap();
        assert_eq!(c.krc_address, "192.168.0.20:49939".parse().unwrap());
    }

    /// Root (or CAP_NET_BIND_SERVICE) refuses an FRI port any user could bind first, unless
    /// robot.allow_unprivileged_port says so; a daemon without the privilege is not refused.
    #[test]
    fn a_privileged_daemon_refuses_an_unprivileged_fri_port_unless_allowed() {
        let a = |s: &str| s.parse::<std::net::SocketAddr>().unwrap();
        let e = fri_port_policy(a("127.0.0.1:49938"), false, true, 1024).unwrap_err();
        assert!(e.contains("port 49938 is unprivileged") && e.contains("robot.allow_unprivileged_port = true"), "{e}");
        assert!(fri_port_policy(a("127.0.0.1:1024"), false, true, 1024).is_err());
        assert!(fri_port_policy(a("127.0.0.1:0"), false, true, 1024).is_err(), "port 0 is an ephemeral port");
        assert!(fri_port_policy(a("127.0.0.1:1023"), false, true, 1024).is_ok());
        assert!(fri_port_policy(a("127.0.0.1:49938"), true, true, 1024).is_ok());
        assert!(fri_port_policy(a("127.0.0.1:49938"), false, false, 1024).is_ok());
        // A host that lets every user bind every port: no port is safe.
        assert!(fri_port_policy(a("127.0.0.1:938"), false, true, 0).is_err());
        assert!(!parse("").unwrap().allow_unprivileged_port);
        assert!(parse("[robot]\nallow_unprivileged_port = true\n").unwrap().allow_unprivileged_port);
        let mut raw = RawConfig::default();
        raw.robot.allow_unprivileged_port = Some(true);
        assert!(parse(&raw.to_toml()).unwrap().allow_unprivileged_port);
    }

    #[test]
    fn alpha_s_is_auto_by_default_a_number_or_the_models_and_nothing_else() {
        let c = parse("").unwrap();
        assert_eq!((c.filter, c.alpha_s, c.limit_margin), (WeightFilter::Second, AlphaS::Auto, DEFAULT_LIMIT_MARGIN));
        assert_eq!(parse("[blend]\nalpha_s = 2\n").unwrap().alpha_s, AlphaS::Fixed(2.0));
        assert_eq!(parse("[blend]\nalpha_s = 0.5\n").unwrap().alpha_s, AlphaS::Fixed(0.5));
        assert_eq!(parse("[blend]\nalpha_s = \"model\"\n").unwrap().alpha_s, AlphaS::Model);
        for bad in ["-1", "0", "1e9", "\"fast\"", "nan", "[1]"] {
            let e = parse(&format!("[blend]\nalpha_s = {bad}\n")).unwrap_err().to_string();
            assert!(e.contains("blend.alpha_s"), "{bad}: {e}");
        }
        for bad in ["0", "1.5", "-0.2"] {
            let e = parse(&format!("[blend]\nlimit_margin = {bad}\n")).unwrap_err().to_string();
            assert!(e.contains("blend.limit_margin"), "{bad}: {e}");
        }
        assert_eq!(parse("").unwrap().prune, 0.0, "dense by default");
        assert_eq!(parse("[blend]\nprune = 1e-9\n").unwrap().prune, 1e-9);
        for bad in ["-1e-9", "0.01", "0.5", "nan", "inf", "\"1e-9\""] {
            let e = parse(&format!("[blend]\nprune = {bad}\n")).unwrap_err().to_string();
            assert!(e.contains("prune"), "{bad}: {e}");
        }
    }

    /// `[robot.handshake]`: reblend's convention by default, a preset by name, overrides
    /// checked; a bad table fails naming its key, and the file names the config.
    #[test]
    fn the_robot_handshake_table_chooses_a_preset_and_refuses_bad_keys() {
        use reblend_lwr::fri::Preset;
        assert_eq!(parse("").unwrap().handshake, Preset::Reblend.handshake());
        let c = parse("[robot.handshake]\npreset = \"kuka-first-app\"\n").unwrap();
        assert_eq!(c.handshake, Preset::KukaFirstApp.handshake());
        let c = parse("[robot.handshake]\npreset = \"centro-piaggio\"\nmon = 3\n").unwrap();
        assert_eq!((c.handshake.request_index, c.handshake.cmd, c.handshake.mon), (1, 1, 3));
        for (bad, key) in [
            ("preset = \"piaggio\"", "robot.handshake.preset"),
            ("index = 17", "robot.handshake.index"),
            ("index = 15", "robot.handshake.index"),
            ("cmd = 2", "robot.handshake"),
        ] {
            let e = parse(&format!("[robot.handshake]\n{bad}\n")).unwrap_err().to_string();
            assert!(e.starts_with("config /etc/reblendd.toml: ") && e.contains(key), "{bad}: {e}");
        }
        let e = parse("[robot.handshake]\nstrategy = 10\n").unwrap_err().to_string();
        assert!(e.contains("unknown field `strategy`"), "{e}");
    }
}
