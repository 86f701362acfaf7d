//! `reblend`: the operator's CLI of reblendd (its commands are in the reblend-cli library),
//! and the one entry point of the research commands, which it forwards to `reblend-lab`.

use std::ffi::OsString;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use reblend_cli::{lab, online, process, record_cmd};

/// Reactive, task-specific manipulation by metric-weighted blending of demonstrated
/// movement primitives (Hangl et al., ICAR 2015).
#[derive(Parser)]
#[command(name = "reblend", version, about, long_about = None, after_help = lab::AFTER_HELP)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Send environment states to a running reblendd (one, or streamed from a CSV file).
    State(online::StateArgs),
    /// Make reblendd load a model file (parsed off its real-time thread, swapped in at a tick boundary).
    Load(online::LoadArgs),
    /// Start executing from the robot's measured pose.
    Start(online::Target),
    /// Stop: decelerate to a hold.
    Stop(online::Target),
    /// Leave Fault or Done: back to Ready, holding the pose (the commanded one while the robot executes commands, else the measured one). Fails if the daemon faults again within 0.3 s (the cause is still there: a robot gone, say)
    Reset(online::Target),
    /// Move the arm to the start pose of the blend at the current state (within the limits), then Ready.
    Home(online::Target),
    /// Print reblendd's state, counters, latencies, weights and the last fault's cause.
    Status(online::StatusArgs),
    /// Live view of reblendd's telemetry.
    Monitor(online::MonitorArgs),
    /// Set α_s of eq. 12 on the running policy.
    SetAlphaS(online::AlphaArgs),
    /// Send a model file's metric to the running policy (same state dimension).
    SetMetric(online::MetricArgs),
    /// Record the running daemon's run to an MCAP file (`record start FILE`, `record stop`); `record recover IN OUT` completes a cut file.
    #[command(subcommand)]
    Record(record_cmd::RecordCommand),
    /// Re-execute a recording offline through the controller; write its setpoints, compare them with the recorded ones.
    Replay(record_cmd::ReplayArgs),
    /// Make reblendd write its .hgrm latency statistics now (--reset: then start a new window).
    WriteStats(online::WriteStatsArgs),
    /// Stop the motion, hold, write statistics and end reblendd; returns when it has exited (15 s at most).
    Shutdown(online::Target),
    /// Write the IPC contract for another language (the Python client's ctypes module).
    Schema(SchemaArgs),
    /// A research command (reproduce, bench, demo, fit, blend, learn, eval): run by the
    /// `reblend-lab` binary installed beside this one.
    #[command(external_subcommand)]
    Lab(Vec<OsString>),
}

/// Arguments of `reblend schema`.
#[derive(clap::Args)]
struct SchemaArgs {
    /// The Python module (ctypes structures, type names, codes, QoS).
    #[arg(long, required = true)]
    python: bool,
    /// Write it to this file (default: standard output).
    #[arg(long, conflicts_with = "check")]
    out: Option<std::path::PathBuf>,
    /// Fail unless this file is exactly what would be written (CI's drift check).
    #[arg(long)]
    check: Option<std::path::PathBuf>,
}

fn schema(a: SchemaArgs) -> anyhow::Result<()> {
    let text = reblend_ipc::schema::python();
    if let Some(path) = a.check {
        let have = std::fs::read_to_string(&path).map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
        if have != text {
            anyhow::bail!(
                "{} differs from what `reblend schema --python` generates: regenerate it with `reblend schema --python --out {}`",
                path.display(),
                path.display()
            );
        }
        println!("{} is up to date", path.display());
    } else if let Some(path) = a.out {
        std::fs::write(&path, &text).map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
        println!("wrote {}", path.display());
    } else {
        print!("{text}");
    }
    Ok(())
}

fn main() -> ExitCode {
    process::quiet_sigpipe();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Lab(args) => return lab::forward(&args),
        Command::State(a) => online::state(a),
        Command::Load(a) => online::load(a),
        Command::Start(t) => online::simple(online::Simple::Start, t),
        Command::Stop(t) => online::simple(online::Simple::Stop, t),
        Command::Reset(t) => online::simple(online::Simple::Reset, t),
        Command::Home(t) => online::simple(online::Simple::Home, t),
        Command::Status(a) => online::status(a),
        Command::Monitor(a) => online::monitor(a),
        Command::SetAlphaS(a) => online::set_alpha_s(a),
        Command::SetMetric(a) => online::set_metric(a),
        Command::WriteStats(a) => online::write_stats(a),
        Command::Shutdown(t) => online::simple(online::Simple::Shutdown, t),
        Command::Schema(a) => schema(a),
        Command::Record(c) => record_cmd::record(c),
        Command::Replay(a) => record_cmd::replay(a),
    };
    process::exit_code(result)
}
