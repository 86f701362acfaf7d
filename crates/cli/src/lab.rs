//! `reblend <research verb>` runs `reblend-lab <research verb>`: the research bench is a
//! binary of its own (crates/lab), so the operator's CLI and the daemon build without it,
//! and its commands keep their one familiar entry point. The tools that bring large
//! dependencies of their own (a WebSocket server, a DDS stack) are binaries of their own in
//! the same way: `reblend <tool> …` runs `reblend-<tool> …` ([`TOOLS`]).

use std::ffi::OsString;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::ExitCode;

/// The verbs `reblend-lab` answers.
pub const VERBS: [&str; 9] =
    ["reproduce", "bench", "bench-step", "bench-grains", "demo", "fit", "blend", "learn", "eval"];

/// The verbs run by a binary of their own, `reblend-<verb>`.
pub const TOOLS: [&str; 2] = ["view", "ros2"];

/// The help text's last paragraph: the research verbs.
pub const AFTER_HELP: &str =
    "Research commands (run by the reblend-lab binary beside this one; `reblend <verb> --help`):
  reproduce  reproduce an experiment (synthetic, reaching, pouring) or the camera trial
  bench      the latency harness: reblendd, lwr-sim and a client against cyclictest's floor
  bench-step what one blend step costs, dense and pruned, for generated databases of any size
  bench-grains the physics pouring world's kernels: angle of repose, Beverloo, pours, step cost
  demo       run the whole system once: reblendd driving lwr-sim, a moving target
  fit        fit a model (DMPs + metric) from a built-in task or demonstrations
  blend      blend the database at a state q and write the trajectory
  learn      refine a model's metric by PoWER at one state
  eval       score blending methods at states

Tools (each a binary of its own beside this one: `reblend <tool> --help`):
  view       a live Foxglove view of the arm, the scene and the blend (WebSocket, 127.0.0.1)
  ros2       a ROS 2 bridge over DDS: /joint_states, /diagnostics, ~/env, Trigger services";

/// Where a binary `name` is: beside the running `reblend`.
pub fn sibling_binary(name: &str) -> std::io::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    Ok(exe.with_file_name(name))
}

/// Replaces this process with `reblend-lab args…` when `args[0]` is a research verb, or
/// with `reblend-<tool> args[1..]…` when it is one of [`TOOLS`] (the exit status and
/// signals are then that binary's own); otherwise, or when the binary is missing, prints
/// why and returns the usage-error status.
pub fn forward(args: &[OsString]) -> ExitCode {
    let verb = args.first().map(|v| v.to_string_lossy().into_owned()).unwrap_or_default();
    let (binary, rest) = if VERBS.contains(&verb.as_str()) {
        ("reblend-lab".to_string(), args)
    } else if TOOLS.contains(&verb.as_str()) {
        (format!("reblend-{verb}"), &args[1..])
    } else {
        eprintln!("error: unrecognized subcommand '{verb}'\n\nFor more information, try 'reblend --help'.");
        return ExitCode::from(2);
    };
    let path = match sibling_binary(&binary) {
        Ok(p) if p.is_file() => p,
        Ok(p) => {
            eprintln!(
                "error: `reblend {verb}` is run by {binary}, which is not installed beside this binary ({} is missing; `cargo build --release` at the workspace root builds it)",
                p.display()
            );
            return ExitCode::FAILURE;
        }
        Err(e) => {
            eprintln!("error: finding {binary} beside this binary: {e}");
            return ExitCode::FAILURE;
        }
    };
    let err = std::process::Command::new(&path).args(rest).exec();
    eprintln!("error: running {}: {err}", path.display());
    ExitCode::FAILURE
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_help_lists_every_verb_the_lab_answers() {
        for verb in VERBS {
            assert!(AFTER_HELP.lines().any(|l| l.trim_start().starts_with(&format!("{verb} "))), "{verb}");
        }
        for tool in TOOLS {
            assert!(AFTER_HELP.lines().any(|l| l.trim_start().starts_with(&format!("{tool} "))), "{tool}");
        }
        assert_eq!(AFTER_HELP.lines().count(), VERBS.len() + TOOLS.len() + 3);
    }
}
