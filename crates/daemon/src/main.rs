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
