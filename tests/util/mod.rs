//! Test helpers: a private temporary directory per test and child processes with a
//! deadline on every wait (killed and reaped on timeout).

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A directory under the system temp dir, unique to this process and call, removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let p = std::env::temp_dir().join(format!("reblend-test-{}-{tag}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).expect("create temp dir");
        Self(p)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.join(name);
        std::fs::write(&p, text).expect("write test file");
        p
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs `reblend` with `args` in `dir`, waiting at most `deadline`; a child still
/// running then is killed and reaped, and the test fails.
pub fn reblend(dir: &Path, args: &[&str], deadline: Duration) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_reblend"))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn reblend");
    let start = Instant::now();
    loop {
        match child.try_wait().expect("try_wait") {
            Some(_) => return child.wait_with_output().expect("collect output"),
            None if start.elapsed() > deadline => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("reblend {args:?} still running after {deadline:?}");
            }
            None => std::thread::sleep(Duration::from_millis(10)),
        }
    }
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A unique instance name for this process and call.
pub fn unique_instance(tag: &str) -> String {
    static N: AtomicU64 = AtomicU64::new(0);
    format!("t{}-{tag}-{}", std::process::id(), N.fetch_add(1, Ordering::Relaxed))
}

/// A running reblendd with its own instance and directory; killed and reaped on drop.
pub struct Daemon {
    pub child: Option<std::process::Child>,
    pub instance: String,
    pub dir: TempDir,
}

impl Daemon {
    /// Starts reblendd with `config` (TOML text, written to the daemon's directory) and waits
    /// (at most 20 s) until it answers `status`.
    pub fn start(tag: &str, config: &str, extra: &[&str]) -> Self {
        let dir = TempDir::new(tag);
        let instance = unique_instance(tag);
        dir.write("reblendd.toml", config);
        let mut d = Self { child: None, instance, dir };
        d.spawn(extra);
        d
    }

    /// Starts the daemon again on the same instance, directory and configuration (after
    /// it exited or was killed); its log is appended to the same file.
    pub fn restart(&mut self, extra: &[&str]) {
        assert!(self.child.is_none(), "restart of a running daemon");
        self.spawn(extra);
    }

    fn spawn(&mut self, extra: &[&str]) {
        let (dir, instance) = (&self.dir, &self.instance);
        let cfg = dir.join("reblendd.toml");
        let log =
            std::fs::OpenOptions::new().create(true).append(true).open(dir.join("reblendd.log")).expect("log file");
        let child = Command::new(env!("CARGO_BIN_EXE_reblendd"))
            .arg("--config")
            .arg(&cfg)
            .args(["--instance", instance.as_str()])
            .arg("--stats-dir")
            .arg(dir.join("stats"))
            .args(extra)
            .current_dir(dir.path())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("spawn reblendd");
        self.child = Some(child);
        let start = Instant::now();
        loop {
            let o = self.cli(&["status"]);
            if o.status.success() {
                return;
            }
            if let Some(Ok(Some(st))) = self.child.as_mut().map(|c| c.try_wait()) {
                panic!("reblendd exited at start with {st}: {}", self.log());
            }
            assert!(start.elapsed() < Duration::from_secs(20), "reblendd did not answer: {}", self.log());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Runs `reblend <args> --instance <this>` (60 s deadline).
    pub fn cli(&self, args: &[&str]) -> Output {
        let mut a: Vec<&str> = args.to_vec();
        a.extend(["--instance", &self.instance]);
        reblend(self.dir.path(), &a, Duration::from_secs(60))
    }

    /// Runs a CLI command that must succeed; returns stdout.
    pub fn ok(&self, args: &[&str]) -> String {
        let o = self.cli(args);
        assert!(o.status.success(), "reblend {args:?} failed: {}\n--- daemon log:\n{}", stderr(&o), self.log());
        stdout(&o)
    }

    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.join("reblendd.log")).unwrap_or_default()
    }

    /// Sends a signal and waits (at most `deadline`) for the exit status.
    pub fn signal_and_wait(&mut self, sig: &str, deadline: Duration) -> std::process::ExitStatus {
        let child = self.child.as_mut().expect("running");
        let pid = child.id().to_string();
        let _ = Command::new("kill").args([sig, &pid]).status();
        let start = Instant::now();
        loop {
            if let Ok(Some(st)) = child.try_wait() {
                self.child = None;
                return st;
            }
            if start.elapsed() > deadline {
                let _ = child.kill();
                let _ = child.wait();
                self.child = None;
                panic!("reblendd did not exit within {deadline:?} of {sig}: {}", self.log());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}
