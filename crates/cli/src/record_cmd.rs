//! `reblend record start FILE | stop` and `reblend replay FILE`: recording a run of the
//! daemon to MCAP and re-executing it offline (the format: `reblend_record`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, anyhow, bail};
use reblend_client::Daemon;

use crate::online::Target;

/// `reblend record …`.
#[derive(clap::Subcommand)]
pub enum RecordCommand {
    /// Start recording to FILE, a new MCAP file (never overwritten); the daemon writes it, so it must be a path the daemon can create.
    Start {
        /// The recording to create.
        file: PathBuf,
        #[command(flatten)]
        target: Target,
    },
    /// End the recording; prints the message count of every channel.
    Stop {
        #[command(flatten)]
        target: Target,
    },
}

pub fn record(c: RecordCommand) -> Result<()> {
    match c {
        RecordCommand::Start { file, target } => {
            // The daemon resolves nothing: it gets an absolute path.
            let file = if file.is_absolute() {
                file
            } else {
                std::env::current_dir().context("the current directory")?.join(file)
            };
            if file.exists() {
                bail!("{} exists: a recording never overwrites a file", file.display());
            }
            println!("{}", Daemon::connect(&target.instance)?.record_start(&file)?);
        }
        RecordCommand::Stop { target } => println!("{}", Daemon::connect(&target.instance)?.record_stop()?),
    }
    Ok(())
}

/// Arguments of `reblend replay`.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// A recording (`reblend record`).
    file: PathBuf,
    /// Write the replayed setpoints here: tick, t [s], then one column per joint [rad].
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Compare the replayed setpoints with the recorded ones: print the largest difference
    /// and the first tick that differs; fail unless they are bit-identical.
    #[arg(long)]
    compare: bool,
}

pub fn replay(a: ReplayArgs) -> Result<()> {
    if let Some(csv) = &a.csv
        && let (Ok(x), Ok(y)) = (std::fs::canonicalize(csv), std::fs::canonicalize(&a.file))
        && x == y
    {
        bail!("--csv {} is the recording itself: give another file", csv.display());
    }
    let bytes = std::fs::read(&a.file).with_context(|| format!("reading {}", a.file.display()))?;
    let rec = reblend_record::read(&bytes).map_err(|e| anyhow!("{}: {e}", a.file.display()))?;
    let out = reblend_record::replay(&rec).map_err(|e| anyhow!("{}: {e}", a.file.display()))?;
    println!("{}: {}; replayed {} ticks", a.file.display(), rec.counts, out.ticks.len());
    if let Some(why) = &rec.cut_short {
        println!(
            "  the recording is cut short (the daemon did not finish it: killed, or the disk full?): read up to its last whole chunk, the rest is lost ({why})"
        );
    }
    if out.began_moving {
        println!(
            "  the recording began while the arm may have moved (running, stopping, homing or braking in a fault): that motion may not replay exactly"
        );
    }
    if let Some(path) = &a.csv {
        let mut w = std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
        );
        let dofs = out.ticks.first().map_or(0, |t| t.1.len());
        let header: Vec<String> = (0..dofs).map(|j| format!("q{j}")).collect();
        writeln!(w, "tick,t,{}", header.join(","))?;
        let mut t = 0.0;
        for ((tick, set, _), e) in out.ticks.iter().zip(rec.events.iter().filter_map(|e| match e {
            reblend_record::Recorded::Tick { dt, .. } => Some(*dt),
            _ => None,
        })) {
            t += e;
            let cols: Vec<String> = set.iter().map(|v| format!("{v:?}")).collect();
            writeln!(w, "{tick},{t:.6},{}", cols.join(","))?;
        }
        w.flush()?;
        println!("  wrote {}", path.display());
    }
    if a.compare {
        let (worst, first) = out.compare();
        match first {
            None => println!("  replayed = recorded setpoints, bit for bit, at every tick"),
            Some(tick) => {
                println!("  largest |replayed − recorded| {worst:.3e} rad; the first difference at tick {tick}");
                bail!("the replay differs from the recording");
            }
        }
    }
    Ok(())
}
