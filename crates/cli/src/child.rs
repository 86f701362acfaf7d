//! Child processes of the client tools (the demo, the latency harness): killed and reaped
//! on every exit path, signalled only while they are still our unreaped children.

use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};

/// Starts `cmd` with stdin closed, stdout into the file `out` (discarded if `None`) and
/// stderr into the file `log`, and takes charge of the child. The child gets SIGTERM when
/// this thread ends, however it ends (`PR_SET_PDEATHSIG`): a tool killed by a signal it
/// does not handle (SIGTERM, SIGPIPE) does not leave a reblendd or an lwr-sim running.
/// Call it from the thread that outlives the child (the main thread).
pub fn spawn_logged(cmd: &mut Command, out: Option<&Path>, log: &Path) -> Result<Proc> {
    use std::os::unix::process::CommandExt;
    let create = |p: &Path| std::fs::File::create(p).with_context(|| format!("creating {}", p.display()));
    let stdout = match out {
        Some(p) => Stdio::from(create(p)?),
        None => Stdio::null(),
    };
    // SAFETY: the closure runs in the forked child before exec and calls only prctl(2),
    // which is async-signal-safe.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let child = cmd
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(create(log)?)
        .spawn()
        .with_context(|| format!("starting {}", cmd.get_program().to_string_lossy()))?;
    Ok(Proc::new(child))
}

/// Kills and reaps a child on every exit path.
pub struct Proc {
    child: Option<Child>,
}

impl Proc {
    /// Takes charge of `child`.
    pub fn new(child: Child) -> Self {
        Self { child: Some(child) }
    }

    /// Sends `sig` if the child has not been reaped (else its pid may be another's now).
    pub fn signal(&mut self, sig: i32) {
        if let Some(c) = self.child.as_mut()
            && matches!(c.try_wait(), Ok(None))
        {
            // SAFETY: kill(2) on our own child, not yet reaped.
            unsafe { libc::kill(c.id() as i32, sig) };
        }
    }

    /// Sends `sig`, waits up to `within`, then kills; the exit status if it exited by itself.
    pub fn stop(&mut self, sig: i32, within: Duration) -> Option<ExitStatus> {
        let mut c = self.child.take()?;
        if let Ok(Some(st)) = c.try_wait() {
            return Some(st); // reaped already: its pid may belong to another process now
        }
        // SAFETY: kill(2) on our own child, not yet reaped, so the pid is still its own.
        unsafe { libc::kill(c.id() as i32, sig) };
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if let Ok(Some(st)) = c.try_wait() {
                return Some(st);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = c.kill();
        let _ = c.wait();
        None
    }

    /// The exit status, if the child has ended (it is reaped then).
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.as_mut().and_then(|c| c.try_wait().ok().flatten())
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}
