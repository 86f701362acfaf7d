//! A robot session for experiments: reblendd (robot-paced) driving lwr-sim in lockstep on a
//! fresh instance, in a directory of its own, both killed and reaped on every exit path.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use reblend_config::LinkKind;

use crate::configs;
use reblend_cli::child::{Proc, spawn_logged};

/// reblendd and lwr-sim, running. Dropped without [`finish`](RobotSession::finish) (the
/// experiment failed or was interrupted), it prints what became of both — still running,
/// or how they exited — and the end of each one's log before it kills them, and keeps its
/// directory: a failure on a CI machine then explains itself.
pub struct RobotSession {
    /// Their configs, logs and statistics.
    pub dir: PathBuf,
    daemon: Proc,
    sim: Proc,
    finished: bool,
}

/// How many lines of each log a post-mortem shows.
const LOG_TAIL: usize = 12;

impl RobotSession {
    /// Starts reblendd with `model` and lwr-sim in lockstep over `link` on instance `instance`, files in `dir`; returns when reblendd
    /// answers.
    pub fn start(dir: &Path, instance: &str, model: &Path, link: LinkKind) -> Result<Self> {
        Self::start_with(dir, instance, model, link, &[])
    }

    /// As [`start`](Self::start), with more arguments for lwr-sim (its world, say).
    pub fn start_with(dir: &Path, instance: &str, model: &Path, link: LinkKind, sim_args: &[String]) -> Result<Self> {
        Self::start_configured(dir, instance, model, link, sim_args, &|_| {})
    }

    /// As [`start_with`](Self::start_with), lwr-sim's configuration changed by `tune` (its
    /// camera, say) after the session's own settings.
    pub fn start_configured(
        dir: &Path,
        instance: &str,
        model: &Path,
        link: LinkKind,
        sim_args: &[String],
        tune: &dyn Fn(&mut reblend_sim::config::Raw),
    ) -> Result<Self> {
        reblend_ipc::check_instance(instance).map_err(|e| anyhow::anyhow!("instance: {e}"))?;
        reblend_cli::online::refuse_if_served(instance)?;
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let daemon_bin = crate::demo::reblendd_path()?;
        let sim_bin = daemon_bin.with_file_name("lwr-sim");
        if !sim_bin.exists() {
            bail!("{} not found: build it first (cargo build --release)", sim_bin.display());
        }
        let ports = configs::free_ports()?;
        let mut daemon_cfg = configs::daemon_on_robot(link, ports, 0, 0, false);
        // Lockstep has no real-time meaning: a shared machine's stall must not lose the link.
        daemon_cfg.robot.timeout = Some("1s".into());
        configs::write(&dir.join("reblendd.toml"), &daemon_cfg.to_toml())?;
        let mut sim_cfg = configs::tolerant_sim(link, ports, 0, 0, &dir.join("sim-stats"));
        sim_cfg.fri.lockstep_timeout = Some("2s".into());
        // Each sample of cup B's position is in reblendd's hands before the next
        // measurement, however slow the minute (half its robot.timeout).
        sim_cfg.world.lockstep_env_wait = Some("500ms".into());
        tune(&mut sim_cfg);
        configs::write(&dir.join("lwr-sim.toml"), &sim_cfg.to_toml())?;
        let mut daemon = spawn_logged(
            Command::new(&daemon_bin)
                .args(["--instance", instance, "--config"])
                .arg(dir.join("reblendd.toml"))
                .arg("--model")
                .arg(model)
                .arg("--stats-dir")
                .arg(dir.join("stats")),
            None,
            &dir.join("reblendd.log"),
        )?;
        let sim = spawn_logged(
            Command::new(&sim_bin)
                .arg("--config")
                .arg(dir.join("lwr-sim.toml"))
                .args(["--instance", instance, "--lockstep", "--seconds", "1e9"])
                .args(sim_args),
            Some(&dir.join("lwr-sim.out")),
            &dir.join("lwr-sim.log"),
        )?;
        let target = reblend_cli::online::Target { instance: instance.into() };
        reblend_cli::online::await_daemon(&target, &mut daemon, Duration::from_secs(20), &dir.join("reblendd.log"))?;
        Ok(Self { dir: dir.to_path_buf(), daemon, sim, finished: false })
    }

    /// Stops both (lwr-sim first, reporting its summary line; then reblendd).
    pub fn finish(mut self) -> String {
        self.finished = true;
        self.sim.stop(libc::SIGINT, Duration::from_secs(10));
        self.daemon.stop(libc::SIGTERM, Duration::from_secs(10));
        std::fs::read_to_string(self.dir.join("lwr-sim.out")).unwrap_or_default()
    }
}

impl RobotSession {
    /// What became of both processes and the last lines of their logs.
    pub fn post_mortem(&mut self) -> String {
        let mut out = format!("the robot session (files kept in {}):", self.dir.display());
        for (name, proc, log) in
            [("reblendd", &mut self.daemon, "reblendd.log"), ("lwr-sim", &mut self.sim, "lwr-sim.log")]
        {
            let fate = match proc.exited() {
                None => "still running".to_string(),
                Some(st) => format!("exited: {st}"),
            };
            out.push_str(&format!("\n  {name}: {fate}; the end of {log}:"));
            let text = std::fs::read_to_string(self.dir.join(log)).unwrap_or_else(|e| format!("(unreadable: {e})"));
            let lines: Vec<&str> = text.lines().collect();
            for line in &lines[lines.len().saturating_sub(LOG_TAIL)..] {
                out.push_str(&format!("\n    {line}"));
            }
        }
        out
    }
}

impl Drop for RobotSession {
    fn drop(&mut self) {
        if !self.finished {
            eprintln!("reblend: {}", self.post_mortem());
        }
    }
}
