//! Test helpers: a private temporary directory per test and child processes with a
//! deadline on every wait (killed and reaped on timeout).

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use reblend_client as client;
use reblend_ipc::{CommandCode, EnvUpdate, Reply, Request, Telemetry};
use reblend_maths::learn::init::{InitMethod, initial_metric};
use reblend_sim::tasks::reach_standin;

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
        // REBLEND_TEST_KEEP=1 keeps a failed test's files (logs, configs) to read.
        if std::env::var_os("REBLEND_TEST_KEEP").is_none() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Runs `reblend` with `args` in `dir`, waiting at most `deadline`; a child still
/// running then is killed and reaped, and the test fails. Its temporary files (a
/// reproduce's work directory, a demo's default `--dir`) go under `dir` too (`TMPDIR`),
/// so what a failed or interrupted run keeps goes with the test's directory.
pub fn reblend(dir: &Path, args: &[&str], deadline: Duration) -> Output {
    let mut c = Command::new(reblend_tests::bin("reblend"));
    c.args(args).current_dir(dir).env("TMPDIR", dir).stdin(Stdio::null());
    output_within(c, deadline)
}

/// Runs `command` to its end, waiting at most `deadline`; a child still running then is
/// killed and reaped, and the test fails.
pub fn output_within(mut command: Command, deadline: Duration) -> Output {
    let what = format!("{command:?}");
    let child = command.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn");
    wait_output(child, &what, deadline)
}

/// [`output_within`] for a child already spawned (e.g. one whose stdout the test closed).
pub fn output_within_child(child: std::process::Child, deadline: Duration) -> Output {
    let what = format!("child {}", child.id());
    wait_output(child, &what, deadline)
}

fn wait_output(mut child: std::process::Child, what: &str, deadline: Duration) -> Output {
    let start = Instant::now();
    loop {
        match child.try_wait().expect("try_wait") {
            Some(_) => return child.wait_with_output().expect("collect output"),
            None if start.elapsed() > deadline => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("{what} still running after {deadline:?}");
            }
            None => std::thread::sleep(Duration::from_millis(10)),
        }
    }
}

/// A child process killed and reaped on drop unless it has exited already.
pub struct ChildGuard(pub std::process::Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if !matches!(self.0.try_wait(), Ok(Some(_))) {
            let _ = self.0.kill();
            let _ = self.0.wait();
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
    env: Vec<(String, String)>,
    /// A command the daemon runs under (`ip netns exec NS`), empty for none.
    wrap: Vec<String>,
}

impl Daemon {
    /// Starts reblendd with `config` (TOML text, written to the daemon's directory) and waits
    /// (at most 20 s) until it answers `status`.
    pub fn start(tag: &str, config: &str, extra: &[&str]) -> Self {
        Self::start_env(tag, config, extra, &[])
    }

    /// As [`Daemon::start`], with extra environment variables for the daemon.
    pub fn start_env(tag: &str, config: &str, extra: &[&str], env: &[(&str, &str)]) -> Self {
        let dir = TempDir::new(tag);
        let instance = unique_instance(tag);
        dir.write("reblendd.toml", config);
        let mut d = Self {
            child: None,
            instance,
            dir,
            env: env.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect(),
            wrap: Vec::new(),
        };
        d.spawn(extra);
        d
    }

    /// As [`Daemon::start`], the daemon run under `wrap` (e.g. `ip netns exec NS`, which
    /// execs it: the child is the daemon itself).
    pub fn start_wrapped(tag: &str, config: &str, extra: &[&str], wrap: &[&str]) -> Self {
        let dir = TempDir::new(tag);
        let instance = unique_instance(tag);
        dir.write("reblendd.toml", config);
        let wrap = wrap.iter().map(|s| s.to_string()).collect();
        let mut d = Self { child: None, instance, dir, env: Vec::new(), wrap };
        d.spawn(extra);
        d
    }

    /// The daemon's process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("running").id()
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
        let mut cmd = match self.wrap.split_first() {
            Some((first, rest)) => {
                let mut c = Command::new(first);
                c.args(rest).arg(reblend_tests::bin("reblendd"));
                c
            }
            None => Command::new(reblend_tests::bin("reblendd")),
        };
        cmd.arg("--config").arg(&cfg).args(["--instance", instance.as_str()]);
        if !extra.contains(&"--stats-dir") {
            cmd.arg("--stats-dir").arg(dir.join("stats"));
        }
        let child = cmd
            .args(extra)
            .envs(self.env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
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

/// The reaching stand-in with the demo's α_m, saved in `dir`.
pub fn model_file(dir: &TempDir) -> PathBuf {
    let mut m = reach_standin::model().unwrap();
    m.metric = initial_metric(&m.db, InitMethod::Mds, 1001).unwrap();
    m.alpha_m = 1.0 / m.metric.dist_sq(&[0.1, 0.0], &[0.0, 0.0]);
    let p = dir.join("model.json");
    m.save(&p).unwrap();
    p
}

/// Collects every telemetry sample of `instance` on its own thread until stopped.
pub struct Collector {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Vec<Telemetry>>>,
}

impl Collector {
    pub fn start(instance: &str) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (s, instance) = (stop.clone(), instance.to_string());
        let ready = Arc::new(AtomicBool::new(false));
        let r = ready.clone();
        let handle = std::thread::spawn(move || {
            let d = client::Daemon::connect(&instance).unwrap();
            let sub = d.telemetry().unwrap();
            r.store(true, Ordering::SeqCst);
            let mut out = Vec::new();
            let deadline = Instant::now() + Duration::from_secs(120);
            while !s.load(Ordering::SeqCst) && Instant::now() < deadline {
                while let Ok(Some(t)) = sub.try_next() {
                    out.push(t);
                }
                std::thread::sleep(Duration::from_micros(300));
            }
            out
        });
        let t0 = Instant::now();
        while !ready.load(Ordering::SeqCst) {
            assert!(t0.elapsed() < Duration::from_secs(10), "collector did not start");
            std::thread::sleep(Duration::from_millis(5));
        }
        Self { stop, handle: Some(handle) }
    }

    pub fn finish(mut self) -> Vec<Telemetry> {
        self.stop.store(true, Ordering::SeqCst);
        self.handle.take().unwrap().join().unwrap()
    }
}

/// Requests and updates as they are, for payloads the CLI refuses to send: each call
/// connects a fresh client (`reblend_client`), as a new CLI process would.
pub struct Raw {
    instance: String,
}

impl Raw {
    pub fn new(instance: &str) -> Self {
        Self { instance: instance.into() }
    }

    fn connect(&self) -> client::Daemon {
        client::Daemon::connect(&self.instance).unwrap_or_else(|e| panic!("{e}"))
    }

    pub fn send_env(&self, updates: &[EnvUpdate]) {
        let d = self.connect();
        let mut p = d.env_publisher().unwrap();
        for u in updates {
            p.send_update(*u).unwrap();
        }
        std::thread::sleep(Duration::from_millis(100)); // keep the publisher until drained
    }

    /// Sends `req` with a fresh id and waits for the reply (resending the same request
    /// after 500 ms without one, as every client does: `reblend_client`).
    pub fn request(&self, mut req: Request) -> Reply {
        req.id = client::next_request_id();
        self.request_as(req)
    }

    /// As [`Raw::request`], keeping the id `req` carries (to send the same request twice).
    pub fn request_as(&self, req: Request) -> Reply {
        self.connect().request_raw(req).unwrap_or_else(|e| panic!("no reply: {e}"))
    }
}

pub fn status(d: &Daemon) -> Telemetry {
    Raw::new(&d.instance).request(Request::new(CommandCode::Status)).status
}

pub fn wait_for(d: &Daemon, what: &str, deadline: Duration, f: impl Fn(&Telemetry) -> bool) -> Telemetry {
    let t0 = Instant::now();
    loop {
        let s = status(d);
        if f(&s) {
            return s;
        }
        assert!(t0.elapsed() < deadline, "timed out waiting for {what}; last state {}\n{}", s.state, d.log());
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn counters_add_up(t: &Telemetry) {
    assert_eq!(
        t.env_received,
        t.env_applied + t.env_rejected + t.env_superseded,
        "received = applied + rejected + superseded"
    );
}

/// `reblend state --from CSV --rate RATE --repeat REPEAT` against the daemon's instance.
pub fn streaming_client(d: &Daemon, csv: &Path, rate: &str, repeat: &str) -> std::process::Child {
    Command::new(reblend_tests::bin("reblend"))
        .args(["state", "--from", csv.to_str().unwrap(), "--rate", rate, "--repeat", repeat])
        .args(["--instance", &d.instance])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn reblend state")
}

/// What each open descriptor of `pid` refers to (for a failure message).
pub fn descriptors(pid: u32) -> Vec<String> {
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/fd")) else { return Vec::new() };
    dir.flatten().filter_map(|e| std::fs::read_link(e.path()).ok()).map(|p| p.display().to_string()).collect()
}

/// A process's resident set size \[KiB\] and open file descriptors, from /proc.
pub fn resources(pid: u32) -> (u64, usize) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("/proc/PID/status");
    let rss = status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .expect("VmRSS");
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).expect("/proc/PID/fd").count();
    (rss, fds)
}
