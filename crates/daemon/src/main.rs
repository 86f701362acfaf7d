//! `reblendd`: the fixed-rate control daemon. This file stays a shell: arguments and
//! config, then [`service::run`].

mod awake;
mod commands;
mod env;
mod record;
mod rt;
mod service;
mod stats;
mod telemetry;
mod watchdog;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

#[global_allocator]
static ALLOC: reblend_rt::alloc::CountingAlloc = reblend_rt::alloc::CountingAlloc;

/// The reblend control daemon: runs the blended policy at a fixed rate (default 1 kHz),
/// takes environment updates and commands from clients over iceoryx2 and streams joint
/// setpoints to the robot. SIGINT/SIGTERM stop the motion, hold, write statistics and exit 0.
#[derive(Parser)]
#[command(
    name = "reblendd",
    version,
    about = "The reblend control daemon: blends demonstrated DMPs under a learned metric and streams joint setpoints at a fixed rate (1 kHz)",
    long_about = None
)]
struct Args {
    /// Configuration file (TOML); without it the built-in defaults apply
    /// (see config/reblendd.toml for every key with its default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Instance name (services live under reblend/INSTANCE/); overrides the config.
    #[arg(long)]
    instance: Option<String>,
    /// Model file to load at start; overrides the config's `model`.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Directory for the .hgrm statistics files (each with its lossless .counts); overrides
    /// the config's `stats.dir`. "" writes none.
    #[arg(long)]
    stats_dir: Option<std::ffi::OsString>,
}

/// What a hostile local user could race or plant, checked and taken before anything else:
/// the FRI socket (bound now: the port policy of `robot.allow_unprivileged_port`, and a
/// port in use named with its holder), then the iceoryx2 root (another user's, or one
/// others may write, is refused).
fn guard_the_start(cfg: &reblend_config::daemon::Config) -> anyhow::Result<()> {
    use reblend_config::daemon as config;
    if cfg.link == config::Link::FriUdp {
        config::fri_port_policy(
            cfg.fri_address,
            cfg.allow_unprivileged_port,
            config::may_bind_privileged_ports(),
            config::unprivileged_port_start(),
        )
        .map_err(anyhow::Error::msg)?;
        reblend_rt::fri_link::reserve(cfg.fri_address).map_err(anyhow::Error::msg)?;
    }
    reblend_ipc::check_root().map_err(anyhow::Error::msg)
}

fn main() -> ExitCode {
    let args = Args::parse();
    let result = (|| -> anyhow::Result<()> {
        let mut cfg = match &args.config {
            Some(p) => reblend_config::daemon::Config::load(p)?,
            None => reblend_config::daemon::Config::defaults()?,
        };
        if let Some(i) = args.instance {
            reblend_ipc::check_instance(&i).map_err(|e| anyhow::anyhow!("--instance: {e}"))?;
            cfg.instance = i;
        }
        if let Some(m) = args.model {
            cfg.model = Some(m);
        }
        if let Some(d) = args.stats_dir {
            cfg.stats_dir = if d.is_empty() { None } else { Some(PathBuf::from(d)) };
        }
        guard_the_start(&cfg)?;
        service::run(cfg)
    })();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("reblendd: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
