//! The service against a hostile local user and a loaded host (issue "Hardening, third
//! pass"): an iceoryx2 root of another user is refused, so is (as root) an FRI port any
//! user could take first, and the FRI socket is taken at start; and on systemd's notify
//! socket STOPPING=1 comes at once on a shutdown while the watchdog pings go on, on time,
//! until the process exits, with and without load.

use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::util::{ChildGuard, Daemon, TempDir, model_file, output_within, stderr, unique_instance};
use reblend_ipc::ControllerState;

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// Runs reblendd to its exit (30 s at most) with `config` and `env`; (exit code, stderr).
fn run_to_exit(dir: &TempDir, config: &str, env: &[(&str, &std::path::Path)]) -> (Option<i32>, String) {
    let cfg = dir.write("reblendd.toml", config);
    let mut c = Command::new(reblend_tests::bin("reblendd"));
    c.arg("--config").arg(&cfg).args(["--instance", &unique_instance("harden")]);
    c.arg("--stats-dir").arg(dir.join("stats")).current_dir(dir.path()).stdin(Stdio::null());
    for (k, v) in env {
        c.env(k, v);
    }
    let o = output_within(c, Duration::from_secs(30));
    (o.status.code(), stderr(&o))
}

/// A root directory of another user (uid 65534) is refused with the path, its owner and
/// mode and what to do; so is one of ours that every user may write.
#[test]
fn an_iceoryx2_root_of_another_user_or_writable_by_all_is_refused() {
    use std::os::unix::fs::PermissionsExt as _;
    let dir = TempDir::new("ioxroot");
    let root = dir.join("iox");
    std::fs::create_dir(&root).unwrap();
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
    let (code, err) = run_to_exit(&dir, "", &[("REBLEND_IPC_ROOT", &root)]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains(&root.display().to_string()) && err.contains("mode 0777") && err.contains("every user"),
        "{err}"
    );
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o755)).unwrap();
    if !is_root() {
        eprintln!("skip: chowning the root to uid 65534 needs root (tests run as root in CI)");
        return;
    }
    std::os::unix::fs::chown(&root, Some(65534), Some(65534)).unwrap();
    let (code, err) = run_to_exit(&dir, "", &[("REBLEND_IPC_ROOT", &root)]);
    assert_eq!(code, Some(1), "{err}");
    for want in [root.display().to_string().as_str(), "uid 65534", "mode 0755", "another user", "REBLEND_IPC_ROOT"] {
        assert!(err.contains(want), "{want:?} missing: {err}");
    }
    assert!(!root.join("reblend").exists(), "nothing was created under the foreign root");
}

/// A free UDP port on 127.0.0.1 in `range` (the kernel's choice for `None`).
fn free_port(range: Option<std::ops::Range<u16>>) -> Option<u16> {
    match range {
        None => Some(UdpSocket::bind("127.0.0.1:0").ok()?.local_addr().ok()?.port()),
        Some(r) => r.into_iter().find(|p| UdpSocket::bind(("127.0.0.1", *p)).is_ok()),
    }
}

fn fri_config(port: u16, krc: u16, allow: bool) -> String {
    format!(
        "[loop]\npacing = \"robot\"\n[robot]\nlink = \"fri-udp\"\nfri_address = \"127.0.0.1:{port}\"\n\
         krc_address = \"127.0.0.1:{krc}\"\nallow_unprivileged_port = {allow}\n"
    )
}

/// As root, reblendd refuses an unprivileged FRI port unless the config allows it; a port
/// in use is refused naming its holder; a privileged port is taken; and the socket is bound
/// while the daemon runs, so nobody can take it from under it.
#[test]
fn as_root_an_unprivileged_fri_port_is_refused_unless_allowed() {
    if !is_root() {
        eprintln!("skip: the FRI port policy applies to a daemon that may bind privileged ports (root)");
        return;
    }
    let dir = TempDir::new("friport");
    let (port, krc) = (free_port(None).unwrap(), free_port(None).unwrap());
    let (code, err) = run_to_exit(&dir, &fri_config(port, krc, false), &[]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains(&format!("port {port} is unprivileged")) && err.contains("robot.allow_unprivileged_port = true"),
        "{err}"
    );
    // Allowed, but held by someone else (this test): refused, naming the holder.
    let holder = UdpSocket::bind(("127.0.0.1", port)).unwrap();
    let (code, err) = run_to_exit(&dir, &fri_config(port, krc, true), &[]);
    assert_eq!(code, Some(1), "{err}");
    let me = format!("pid {}", std::process::id());
    assert!(err.contains("held by uid 0") && err.contains(&me) && err.contains("ss -ulpn"), "{err}");
    drop(holder);
    // Allowed and free: the daemon runs and holds the port from its start.
    let mut d = Daemon::start("friport-ok", &fri_config(port, krc, true), &[]);
    assert!(UdpSocket::bind(("127.0.0.1", port)).is_err(), "reblendd does not hold its FRI port");
    assert!(d.signal_and_wait("-TERM", Duration::from_secs(15)).success(), "{}", d.log());
    // A privileged port needs no override.
    if let Some(low) = free_port(Some(900..1000)) {
        let mut d = Daemon::start("friport-low", &fri_config(low, krc, false), &[]);
        assert!(UdpSocket::bind(("127.0.0.1", low)).is_err());
        assert!(d.signal_and_wait("-TERM", Duration::from_secs(15)).success(), "{}", d.log());
    }
}

/// Every notification received, with when it came.
struct Notifications {
    stop: Arc<AtomicBool>,
    seen: Arc<Mutex<Vec<(Instant, String)>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Notifications {
    fn listen(sock: UnixDatagram) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let seen = Arc::new(Mutex::new(Vec::new()));
        let (s, v) = (stop.clone(), seen.clone());
        let thread = std::thread::spawn(move || {
            sock.set_read_timeout(Some(Duration::from_millis(5))).unwrap();
            let mut buf = [0u8; 4096];
            while !s.load(Ordering::Relaxed) {
                if let Ok(n) = sock.recv(&mut buf) {
                    let at = Instant::now();
                    v.lock().unwrap().push((at, String::from_utf8_lossy(&buf[..n]).into_owned()));
                }
            }
        });
        Self { stop, seen, thread: Some(thread) }
    }

    fn wait_for(&self, within: Duration, want: impl Fn(&str) -> bool) -> Option<Instant> {
        let end = Instant::now() + within;
        while Instant::now() < end {
            if let Some((t, _)) = self.seen.lock().unwrap().iter().find(|(_, m)| want(m)) {
                return Some(*t);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }

    fn finish(mut self) -> Vec<(Instant, String)> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        std::mem::take(&mut *self.seen.lock().unwrap())
    }
}

/// How a running movement is shut down.
#[derive(Clone, Copy, Debug)]
enum Shutdown {
    Sigterm,
    Command,
}

/// Runs a movement on reblendd with a notify socket and a 300 ms watchdog, shuts it down
/// `how`, and checks: STOPPING=1 within 100 ms of the shutdown, and no gap between pings —
/// from a second before the shutdown to the exit — longer than half the interval.
fn shutdown_keeps_the_watchdog_fed(tag: &str, how: Shutdown) {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let sockdir = TempDir::new("ntf");
    let socket = sockdir.join("n.sock");
    let notes = Notifications::listen(UnixDatagram::bind(&socket).unwrap());
    let socket_text = socket.to_str().unwrap().to_string();
    let mut d = Daemon::start_env(
        tag,
        "[telemetry]\nrate_hz = 100\n",
        &["--model", model.to_str().unwrap()],
        &[("NOTIFY_SOCKET", &socket_text), ("WATCHDOG_USEC", "300000")],
    );
    assert!(notes.wait_for(Duration::from_secs(10), |m| m.contains("READY=1")).is_some(), "{}", d.log());
    d.ok(&["state", "0.75,0.55"]);
    d.ok(&["start"]);
    std::thread::sleep(Duration::from_millis(1200));
    let running = crate::util::status(&d);
    assert_eq!(running.state, ControllerState::Running as u32, "the movement ended before the shutdown");
    let (begun, said) = match how {
        Shutdown::Sigterm => {
            let t = Instant::now();
            assert!(Command::new("kill").args(["-TERM", &d.pid().to_string()]).status().unwrap().success());
            (t, t)
        }
        Shutdown::Command => {
            let t = Instant::now();
            let o = d.cli(&["shutdown"]);
            assert!(o.status.success(), "{}", stderr(&o));
            (t, Instant::now())
        }
    };
    let child = d.child.take().unwrap();
    let mut child = ChildGuard(child);
    let status = loop {
        if let Some(st) = child.0.try_wait().unwrap() {
            break st;
        }
        assert!(begun.elapsed() < Duration::from_secs(20), "reblendd did not exit: {}", d.log());
        std::thread::sleep(Duration::from_millis(2));
    };
    let exited = Instant::now();
    assert!(status.success(), "{}", d.log());
    std::thread::sleep(Duration::from_millis(20));
    let seen = notes.finish();
    let stopping = seen.iter().find(|(_, m)| m.contains("STOPPING=1")).map(|(t, _)| *t);
    let stopping = stopping.unwrap_or_else(|| panic!("no STOPPING=1: {seen:?}\n{}", d.log()));
    // From the signal; for the command, from its reply (the daemon begins the shutdown
    // before it answers; the client's start and connection take the rest).
    let late = stopping.saturating_duration_since(said);
    assert!(late <= Duration::from_millis(100), "{how:?}: STOPPING=1 {late:?} after the shutdown began: {}", d.log());
    // And long before the command thread's 1.2 s of answers after a shutdown end.
    let since_begun = stopping.saturating_duration_since(begun);
    assert!(since_begun < Duration::from_millis(1000), "{how:?}: STOPPING=1 {since_begun:?} after the request");
    let from = begun - Duration::from_secs(1);
    let mut pings: Vec<Instant> =
        seen.iter().filter(|(t, m)| m == "WATCHDOG=1" && *t >= from).map(|(t, _)| *t).collect();
    pings.push(exited);
    let gaps: Vec<Duration> = pings.windows(2).map(|w| w[1] - w[0]).collect();
    let worst = gaps.iter().max().copied().unwrap_or_default();
    eprintln!(
        "{how:?}: STOPPING=1 {late:?} after the shutdown ({since_begun:?} after the request), exit {:?} after it, \
         {} pings, longest gap {worst:?}",
        exited - begun,
        pings.len() - 1
    );
    assert!(pings.len() > 3, "{how:?}: too few pings: {seen:?}");
    assert!(worst <= Duration::from_millis(150), "{how:?}: a {worst:?} gap between pings (max 150 ms): {gaps:?}");
}

#[test]
fn sigterm_says_stopping_at_once_and_pings_until_exit() {
    shutdown_keeps_the_watchdog_fed("ntf-term", Shutdown::Sigterm);
}

#[test]
fn the_shutdown_command_says_stopping_at_once_and_pings_until_exit() {
    shutdown_keeps_the_watchdog_fed("ntf-cmd", Shutdown::Command);
}

#[test]
fn under_load_a_shutdown_still_pings_on_time() {
    let Ok(load) = Command::new("stress-ng")
        .args(["--cpu", "2", "--timeout", "30s", "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
    else {
        eprintln!("skip: stress-ng is not installed");
        return;
    };
    // SIGTERM, not ChildGuard's SIGKILL: stress-ng then stops its workers too.
    struct Load(std::process::Child);
    impl Drop for Load {
        fn drop(&mut self) {
            let _ = Command::new("kill").args(["-TERM", &self.0.id().to_string()]).status();
            let _ = self.0.wait();
        }
    }
    let _load = Load(load);
    std::thread::sleep(Duration::from_millis(300));
    shutdown_keeps_the_watchdog_fed("ntf-load-term", Shutdown::Sigterm);
    shutdown_keeps_the_watchdog_fed("ntf-load-cmd", Shutdown::Command);
}
