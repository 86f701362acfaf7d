//! `reblend record start FILE | stop | recover IN OUT` and `reblend replay FILE`: recording a
//! run of the daemon to MCAP, re-executing it offline, and making a recording that was cut
//! short (a daemon killed, a full disk) a complete MCAP file (the format: `reblend_record`).

use std::io::Write;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use clap::{ArgMatches, FromArgMatches, Subcommand};
use reblend_client::Daemon;

/// The verbs of `reblend record`.
#[derive(clap::Subcommand)]
enum RecordVerb {
    /// Start recording to FILE, a new MCAP file (never overwritten); the daemon writes it, so it must be a path the daemon can create.
    Start {
        /// The recording to create.
        file: PathBuf,
    },
    /// End the recording; prints the message count of every channel.
    Stop,
    /// Write the readable records of IN (a recording cut short: the daemon killed, the disk full) to OUT, a new, complete MCAP file (summary, indexes, footer) that every MCAP reader opens.
    Recover {
        /// The recording cut short (it is only read).
        input: PathBuf,
        /// The complete MCAP file to create (never overwritten).
        output: PathBuf,
    },
}

/// `reblend record …`: a verb and `--instance`, which is accepted before the verb or after
/// it (`reblend record --instance X start F` = `reblend record start F --instance X`).
pub struct RecordCommand {
    verb: RecordVerb,
    instance: String,
}

const INSTANCE: &str = "instance";

fn instance_arg() -> clap::Arg {
    clap::Arg::new(INSTANCE)
        .long(INSTANCE)
        .value_name("INSTANCE")
        .help("reblendd instance to talk to")
        .default_value("default")
        .global(true)
}

impl FromArgMatches for RecordCommand {
    fn from_arg_matches(m: &ArgMatches) -> std::result::Result<Self, clap::Error> {
        let verb = RecordVerb::from_arg_matches(m)?;
        // A global argument's value is propagated to the verb's matches too: read it there.
        let instance = m
            .subcommand()
            .and_then(|(_, sub)| sub.get_one::<String>(INSTANCE))
            .or_else(|| m.get_one::<String>(INSTANCE))
            .cloned()
            .unwrap_or_else(|| "default".into());
        Ok(Self { verb, instance })
    }
    fn update_from_arg_matches(&mut self, m: &ArgMatches) -> std::result::Result<(), clap::Error> {
        *self = Self::from_arg_matches(m)?;
        Ok(())
    }
}

impl Subcommand for RecordCommand {
    fn augment_subcommands(cmd: clap::Command) -> clap::Command {
        RecordVerb::augment_subcommands(cmd.arg(instance_arg()))
    }
    fn augment_subcommands_for_update(cmd: clap::Command) -> clap::Command {
        RecordVerb::augment_subcommands_for_update(cmd.arg(instance_arg()))
    }
    fn has_subcommand(name: &str) -> bool {
        RecordVerb::has_subcommand(name)
    }
}

/// True if `a` and `b` are the same file (the same device and inode: the same path, a
/// symbolic link to it or a hard link of it).
fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

pub fn record(c: RecordCommand) -> Result<()> {
    let instance = c.instance;
    match c.verb {
        RecordVerb::Start { file } => {
            // The daemon resolves nothing: it gets an absolute path.
            let file = if file.is_absolute() {
                file
            } else {
                std::env::current_dir().context("the current directory")?.join(file)
            };
            if file.exists() {
                bail!("{} exists: a recording never overwrites a file", file.display());
            }
            println!("{}", Daemon::connect(&instance)?.record_start(&file)?);
        }
        RecordVerb::Stop => println!("{}", Daemon::connect(&instance)?.record_stop()?),
        RecordVerb::Recover { input, output } => recover(&input, &output)?,
    }
    Ok(())
}

fn recover(input: &Path, output: &Path) -> Result<()> {
    if same_file(input, output) || output.exists() {
        bail!("{} exists: recover writes a new file, it never overwrites one", output.display());
    }
    let bytes = reblend_record::read_file_bytes(input).map_err(|e| anyhow!("{e}"))?;
    // Checked before the output is made: a file that is no recording leaves nothing behind.
    reblend_record::read(&bytes).map_err(|e| anyhow!("{}: {e}", input.display()))?;
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(output)
        .with_context(|| format!("creating {}", output.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let done = reblend_record::recover(&bytes, &mut w).and_then(|r| {
        w.flush().map_err(|e| format!("{}: {e}", output.display()))?;
        w.get_ref().sync_all().map_err(|e| format!("{}: {e}", output.display()))?;
        Ok(r)
    });
    match done {
        Ok(r) => {
            println!("{} → {}: {}", input.display(), output.display(), r.counts);
            match &r.cut_short {
                Some(why) => println!("  recovered what the cut file holds ({why})"),
                None => println!("  the input was complete: the output holds the same records"),
            }
            Ok(())
        }
        Err(e) => {
            let _ = std::fs::remove_file(output);
            bail!("{}: {e}", output.display())
        }
    }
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
    // The same path, a symbolic link or a hard link: the same inode is the recording.
    if let Some(csv) = &a.csv
        && same_file(csv, &a.file)
    {
        bail!("--csv {} is the recording itself (the same file): give another file", csv.display());
    }
    let bytes = reblend_record::read_file_bytes(&a.file).map_err(|e| anyhow!("{e}"))?;
    let rec = reblend_record::read(&bytes).map_err(|e| anyhow!("{}: {e}", a.file.display()))?;
    let out = reblend_record::replay(&rec).map_err(|e| anyhow!("{}: {e}", a.file.display()))?;
    println!("{}: {}; replayed {} ticks", a.file.display(), rec.counts, out.ticks.len());
    if let Some(why) = &rec.cut_short {
        println!(
            "  the recording is cut short (the daemon did not finish it: killed, or the disk full?): read up to its last whole record, the rest is lost ({why}); `reblend record recover` makes it a complete MCAP file"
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
