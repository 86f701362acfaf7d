//! What the `reblend` and `reblend-lab` processes share around their commands: a closed
//! stdout ends them quietly, and a command's error is printed once with its causes.

use std::process::ExitCode;

/// A closed stdout (`reblend status --json | head -1`) ends the process quietly, as it does
/// any Unix filter, instead of panicking in `println!`. Call first in `main`.
pub fn quiet_sigpipe() {
    // SAFETY: signal() with SIG_DFL installs no handler code; nothing else is running yet.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// The exit status of a command's result, printing its error (with causes) if it failed.
pub fn exit_code(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
