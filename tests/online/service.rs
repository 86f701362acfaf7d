//! The systemd service as documented (RELIABILITY.md, "service install"): the unit and the
//! sysusers file check with systemd's own tools, and the daemon speaks sd_notify — ready
//! once its RT thread runs, watchdog pings only while the loop ticks, stopping on SIGTERM —
//! to a notify socket of the test's, with iceoryx2's files under a root of its own.

use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{TempDir, stderr, stdout, unique_instance};

fn tool(name: &str) -> std::path::PathBuf {
    ["/usr/bin", "/bin", "/usr/sbin", "/sbin"]
        .iter()
        .map(|d| Path::new(d).join(name))
        .find(|p| p.exists())
        .unwrap_or_else(|| panic!("{name} not found: .ci/run installs Debian's systemd package for it"))
}

fn repo(path: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

#[test]
fn the_unit_verifies_and_the_sysusers_file_creates_the_service_user() {
    let dir = TempDir::new("unit");
    // The unit as installed, with ExecStart at this build's binary (verify checks it exists).
    let unit = std::fs::read_to_string(repo("config/reblendd.service")).unwrap();
    assert!(unit.contains("Type=notify") && unit.contains("WatchdogSec=") && unit.contains("StateDirectory=reblend"));
    let unit = unit.replace("/usr/local/bin/reblendd", reblend_tests::bin("reblendd").to_str().expect("a UTF-8 path"));
    let path = dir.write("reblendd.service", &unit);
    let o = Command::new(tool("systemd-analyze")).arg("verify").arg(&path).output().unwrap();
    // systemd-analyze exits 0 on unknown keys and bad values too; it says so on stderr.
    assert!(o.status.success() && stderr(&o).trim().is_empty(), "systemd-analyze verify: {}", stderr(&o));
    // The sysusers file creates the user in a root of the test's own.
    for f in ["passwd", "group", "shadow", "gshadow"] {
        std::fs::create_dir_all(dir.join("root/etc")).unwrap();
        std::fs::write(dir.join(&format!("root/etc/{f}")), "").unwrap();
    }
    let o = Command::new(tool("systemd-sysusers"))
        .arg(format!("--root={}", dir.join("root").display()))
        .arg(repo("config/reblend.sysusers.conf"))
        .output()
        .unwrap();
    assert!(o.status.success(), "systemd-sysusers: {}", stderr(&o));
    let passwd = std::fs::read_to_string(dir.join("root/etc/passwd")).unwrap();
    assert!(passwd.starts_with("reblend:x:") && passwd.contains(":/var/lib/reblend:"), "{passwd}");
}

/// Waits for the next notification that `want` accepts, at most `within`.
fn next_message(sock: &UnixDatagram, within: Duration, want: impl Fn(&str) -> bool) -> Option<String> {
    let end = Instant::now() + within;
    let mut buf = [0u8; 4096];
    while Instant::now() < end {
        sock.set_read_timeout(Some(end.saturating_duration_since(Instant::now()).max(Duration::from_millis(1))))
            .unwrap();
        if let Ok(n) = sock.recv(&mut buf) {
            let m = String::from_utf8_lossy(&buf[..n]).into_owned();
            if want(&m) {
                return Some(m);
            }
        }
    }
    None
}

#[test]
fn readiness_watchdog_and_stopping_are_notified_and_ipc_lives_under_its_root() {
    let dir = TempDir::new("notify");
    let socket = dir.join("notify.sock");
    let sock = UnixDatagram::bind(&socket).unwrap();
    let root = dir.join("iox");
    let instance = unique_instance("notify");
    let child = Command::new(reblend_tests::bin("reblendd"))
        .args(["--instance", &instance])
        .arg("--stats-dir")
        .arg(dir.join("stats"))
        .env("NOTIFY_SOCKET", &socket)
        .env("WATCHDOG_USEC", "300000")
        .env("REBLEND_IPC_ROOT", &root)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("reblendd.log")).unwrap())
        .spawn()
        .unwrap();
    let pid = child.id().to_string();
    let mut child = crate::util::ChildGuard(child);
    let log = || std::fs::read_to_string(dir.join("reblendd.log")).unwrap_or_default();
    let ready = next_message(&sock, Duration::from_secs(20), |m| m.contains("READY=1"));
    assert!(ready.is_some(), "no READY=1: {}", log());
    for k in 0..3 {
        assert!(next_message(&sock, Duration::from_secs(5), |m| m == "WATCHDOG=1").is_some(), "ping {k}: {}", log());
    }
    // iceoryx2's files are under the root; a client with the same root finds the daemon,
    // one without does not.
    assert!(std::fs::read_dir(&root).unwrap().next().is_some(), "nothing under {}", root.display());
    let cli = |with_root: bool| {
        let mut c = Command::new(reblend_tests::bin("reblend"));
        c.args(["status", "--instance", &instance]).current_dir(dir.path()).stdin(Stdio::null());
        if with_root {
            c.env("REBLEND_IPC_ROOT", &root);
        }
        crate::util::output_within(c, Duration::from_secs(30))
    };
    let o = cli(true);
    assert!(o.status.success() && stdout(&o).contains("state idle"), "{}", stderr(&o));
    let o = cli(false);
    assert!(!o.status.success() && stderr(&o).contains("is running"), "{}", stderr(&o));
    // A stopped process pings no more; continued, it pings again.
    let signal = |s: &str| assert!(Command::new("kill").args([s, &pid]).status().unwrap().success());
    signal("-STOP");
    std::thread::sleep(Duration::from_millis(200));
    while next_message(&sock, Duration::from_millis(10), |_| true).is_some() {} // in flight before the stop
    assert!(next_message(&sock, Duration::from_millis(600), |m| m == "WATCHDOG=1").is_none(), "pinged while stopped");
    signal("-CONT");
    assert!(next_message(&sock, Duration::from_secs(5), |m| m == "WATCHDOG=1").is_some(), "no ping after SIGCONT");
    signal("-TERM");
    assert!(next_message(&sock, Duration::from_secs(10), |m| m.contains("STOPPING=1")).is_some(), "{}", log());
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.0.try_wait().unwrap() {
            break st;
        }
        assert!(t0.elapsed() < Duration::from_secs(15), "reblendd did not exit: {}", log());
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{}", log());
}
