//! Fault scenarios of RELIABILITY.md against the real daemon: every client killed at once,
//! overload, a command storm, clients connecting and leaving in a loop, statistics to a
//! directory that cannot take them, and a resent request. (A panic in the command worker is
//! `daemon/commands.rs`'s unit test: no test hook is compiled into the daemon.) Each scenario has a
//! deadline on every wait; the long variants are `#[ignore]`d (RELIABILITY.md has the
//! command) and run the same code for longer.

use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crate::util::{
    Daemon, Raw, TempDir, counters_add_up, descriptors, model_file, resources, status, streaming_client, wait_for,
};
use reblend_ipc::{self as ipc, CommandCode, ControllerState, EnvUpdate, ReplyCode, Request, ServiceNames, Telemetry};
use reblend_sys::monotonic_ns;

/// Telemetry at 100 Hz is plenty here; statistics on.
const CONFIG: &str = "[telemetry]\nrate_hz = 100\n";
/// The same with the RT thread at SCHED_FIFO, for the load scenarios: the test's own
/// client threads then cannot take its CPU, so missed periods are the daemon's own.
const CONFIG_FIFO: &str = "[telemetry]\nrate_hz = 100\n[realtime]\nfifo_priority = 60\n";

struct Children(Vec<Child>);
impl Drop for Children {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Scenario 1: kill -9 of every client at once (four streaming, one monitor).
#[test]
fn killing_every_client_at_once_leaves_the_daemon_running_and_serving() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("kill-all", CONFIG, &["--model", model.to_str().unwrap()]);
    let rows: String = (0..500).map(|k| format!("{:.4},0.6\n", 0.7 + 0.1 * (k as f64 * 0.02).sin())).collect();
    let csv = d.dir.write("q.csv", &rows);
    d.ok(&["state", "0.7,0.6"]);
    d.ok(&["start"]);
    let mut clients = Children((0..4).map(|_| streaming_client(&d, &csv, "500", "100")).collect());
    clients.0.push(
        Command::new(reblend_tests::bin("reblend"))
            .args(["monitor", "--instance", &d.instance])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let before = wait_for(&d, "four clients streaming", Duration::from_secs(20), |s| s.env_received > 400);
    for c in &mut clients.0 {
        c.kill().unwrap(); // SIGKILL, all within microseconds
    }
    for c in &mut clients.0 {
        let _ = c.wait();
    }
    let after = wait_for(&d, "ticks after the kill", Duration::from_secs(10), |s| s.tick > before.tick + 1000);
    assert_ne!(after.state, ControllerState::Fault as u32);
    counters_add_up(&after);
    assert_eq!(after.rt_allocations, 0);
    // New clients connect where the dead ones were.
    d.ok(&["state", "0.8,0.6"]);
    let again = wait_for(&d, "the new update", Duration::from_secs(5), |s| s.env_received > after.env_received);
    counters_add_up(&again);
}

/// Publishes env updates at `rate_hz` from `threads` threads for `secs`; returns how many.
fn flood(instance: &str, threads: usize, rate_hz: f64, secs: f64, bad_every: u64) -> u64 {
    let sent = Arc::new(AtomicU64::new(0));
    let handles: Vec<_> = (0..threads)
        .map(|t| {
            let (sent, names) = (sent.clone(), ServiceNames::new(instance));
            std::thread::spawn(move || {
                let node = ipc::node(&format!("test-flood-{}-{t}", std::process::id())).unwrap();
                let svc = ipc::env_service(&node, &names, ipc::Open::Existing).unwrap();
                let p = svc.publisher_builder().create().unwrap();
                let period = Duration::from_secs_f64(1.0 / rate_hz);
                let (t0, mut next, mut k) = (Instant::now(), Instant::now(), 0u64);
                while t0.elapsed().as_secs_f64() < secs {
                    let x = 0.7 + 0.2 * ((k as f64) * 1e-3 + t as f64).sin();
                    let q = if bad_every > 0 && k % bad_every == 0 { [f64::NAN, 0.6] } else { [x, 0.6] };
                    p.send_copy(EnvUpdate::new(k, monotonic_ns(), &q)).unwrap();
                    sent.fetch_add(1, Ordering::Relaxed);
                    k += 1;
                    next += period;
                    if let Some(w) = next.checked_duration_since(Instant::now()) {
                        std::thread::sleep(w);
                    }
                }
                std::thread::sleep(Duration::from_millis(200)); // keep the publisher until drained
            })
        })
        .collect();
    for h in handles {
        h.join().unwrap();
    }
    sent.load(Ordering::Relaxed)
}

/// Scenario 4: four clients at 10 kHz each. Every update is accounted for, exactly; the
/// loop keeps ticking; the daemon's memory does not grow.
fn overload(secs: f64) {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("overload", CONFIG_FIFO, &["--model", model.to_str().unwrap()]);
    d.ok(&["state", "0.7,0.6"]);
    d.ok(&["start"]);
    // Warm up (the first connection maps its segments), then measure.
    flood(&d.instance, 4, 10_000.0, 0.5, 0);
    let t0 = status(&d);
    let (rss0, fds0) = resources(d.pid());
    let sent = flood(&d.instance, 4, 10_000.0, secs, 97);
    // Every update is received, or counted as dropped unread (a subscriber buffer that
    // overflowed while the ingest thread was starved): nothing goes unaccounted.
    let accounted = |s: &Telemetry| (s.env_received - t0.env_received) + (s.env_dropped - t0.env_dropped);
    let t1 = wait_for(&d, "every update accounted for", Duration::from_secs(10), |s| accounted(s) >= sent);
    // The daemon lets go of a departed client's segments on its next receive: give the
    // last flood's (and the status calls') ports a moment to go; a leak never settles.
    let settle = Instant::now();
    let (rss1, fds1) = loop {
        let (rss, fds) = resources(d.pid());
        if fds <= fds0 + 2 || settle.elapsed() > Duration::from_secs(3) {
            break (rss, fds);
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    counters_add_up(&t1);
    let dropped = t1.env_dropped - t0.env_dropped;
    assert_eq!(accounted(&t1), sent, "received + dropped = sent: nothing unaccounted");
    // Every NaN update that was not dropped unread was rejected.
    let rejected = t1.env_rejected - t0.env_rejected;
    assert!(
        rejected + dropped >= sent / 97 - 4,
        "the NaN updates were rejected: {rejected} rejected, {dropped} dropped"
    );
    let ticks = t1.tick - t0.tick;
    let elapsed_periods = ticks + (t1.missed_periods - t0.missed_periods);
    assert!(ticks > (secs * 500.0) as u64, "the loop kept ticking: {ticks} ticks in {secs} s");
    assert_eq!(t1.rt_allocations, 0);
    assert!(rss1 <= rss0 + 256, "RSS grew from {rss0} to {rss1} KiB");
    assert!(fds1 <= fds0 + 2, "open descriptors grew from {fds0} to {fds1}: {:?}", descriptors(d.pid()));
    println!(
        "overload {secs} s: {sent} updates sent ({:.0}/s) = {} applied + {} rejected + {} superseded + {dropped} dropped unread; {ticks} ticks, {} missed periods of {elapsed_periods}; RSS {rss0} → {rss1} KiB, fds {fds0} → {fds1}",
        sent as f64 / secs,
        t1.env_applied - t0.env_applied,
        t1.env_rejected - t0.env_rejected,
        t1.env_superseded - t0.env_superseded,
        t1.missed_periods - t0.missed_periods,
    );
}

/// An update lost before the daemon read it is counted: each publisher's numbers 0, 1, 2, …
/// arrive with a gap when its subscriber buffer overflowed (here: sent with the gap).
#[test]
fn updates_missing_from_a_publishers_sequence_are_counted_as_dropped() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("dropped", CONFIG, &["--model", model.to_str().unwrap()]);
    let before = status(&d);
    let q = [0.8, 0.6];
    let ups: Vec<EnvUpdate> = [0u64, 1, 2, 6, 7, 9].iter().map(|&k| EnvUpdate::new(k, monotonic_ns(), &q)).collect();
    Raw::new(&d.instance).send_env(&ups);
    let t = wait_for(&d, "the updates", Duration::from_secs(5), |s| s.env_received >= before.env_received + 6);
    assert_eq!(t.env_dropped - before.env_dropped, 4, "3, 4, 5 and 8 never arrived");
    counters_add_up(&t);
    assert!(d.ok(&["status"]).contains("4 dropped unread"));
}

#[test]
fn overload_four_clients_at_10_khz_accounts_for_every_update_and_grows_nothing() {
    overload(3.0);
}

#[test]
#[ignore = "long variant (30 s): cargo test --release --test online faults -- --ignored"]
fn overload_four_clients_at_10_khz_for_30_s() {
    overload(30.0);
}

/// Scenario 5: a storm of valid and invalid requests from four clients while running;
/// every request gets its own reply with the right code.
fn command_storm(secs: f64) {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("storm", CONFIG_FIFO, &["--model", model.to_str().unwrap()]);
    d.ok(&["state", "0.7,0.6"]);
    d.ok(&["start"]);
    let before = status(&d);
    let stop = Arc::new(AtomicBool::new(false));
    let handles: Vec<_> = (0..4)
        .map(|c| {
            let (names, stop) = (ServiceNames::new(&d.instance), stop.clone());
            std::thread::spawn(move || {
                let node = ipc::node(&format!("test-storm-{}-{c}", std::process::id())).unwrap();
                let svc = ipc::command_service(&node, &names, ipc::Open::Existing).unwrap();
                let client = svc.client_builder().create().unwrap();
                let wake = ipc::Waker::open(&node, &names.command_ready); // as the CLI does
                let (mut sent, mut ok, mut bad, mut resent) = (0u64, 0u64, 0u64, 0u64);
                let mut lost = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    let (mut req, want) = match sent % 4 {
                        0 => (Request::new(CommandCode::Status), ReplyCode::Ok),
                        1 => (Request { code: 99, ..Request::new(CommandCode::Status) }, ReplyCode::BadRequest),
                        2 => {
                            (Request { value: f64::NAN, ..Request::new(CommandCode::SetAlphaS) }, ReplyCode::BadRequest)
                        }
                        _ => (Request { schema: 77, ..Request::new(CommandCode::Status) }, ReplyCode::BadRequest),
                    };
                    sent += 1;
                    req.id = ((c as u64 + 1) << 48) | sent;
                    // As the CLI: resend the same request (same id) after 500 ms without a reply.
                    let t0 = Instant::now();
                    let reply = 'reply: loop {
                        let pending = client.send_copy(req).unwrap();
                        wake.wake();
                        let at = Instant::now();
                        while at.elapsed() < Duration::from_millis(500) {
                            if let Some(r) = pending.receive().unwrap() {
                                break 'reply Some(*r.payload());
                            }
                            if t0.elapsed() > Duration::from_secs(5) {
                                lost.push(format!("client {c}: request {sent} (code {})", req.code));
                                break 'reply None;
                            }
                            std::thread::yield_now();
                        }
                        resent += 1;
                    };
                    let Some(reply) = reply else { continue };
                    if ReplyCode::from_code(reply.code) != Some(want) {
                        return Err(format!("client {c}: request {sent}: reply {} instead of {want:?}", reply.code));
                    }
                    if want == ReplyCode::Ok { ok += 1 } else { bad += 1 }
                }
                Ok::<_, String>((sent, ok, bad, resent, lost))
            })
        })
        .collect();
    std::thread::sleep(Duration::from_secs_f64(secs));
    stop.store(true, Ordering::SeqCst);
    let (mut sent, mut ok, mut bad, mut resent, mut lost, mut per_client) = (0, 0, 0, 0, Vec::new(), Vec::new());
    for h in handles {
        let (s, o, b, r, l) = h.join().unwrap().unwrap_or_else(|e| panic!("{e}\n--- daemon:\n{}", d.log()));
        sent += s;
        ok += o;
        bad += b;
        resent += r;
        lost.extend(l);
        per_client.push(s);
    }
    let after = status(&d);
    println!("lost (no reply within 5 s despite resends): {lost:?}");
    assert_eq!(sent, ok + bad + lost.len() as u64);
    assert!(lost.is_empty(), "{} requests got no reply: {lost:?}\n--- daemon:\n{}", lost.len(), d.log());
    // Served in turn: every client gets a share (near a quarter; a client answered last in
    // a batch can miss the next); a starved client, served only when the others happen to
    // be idle, got 1 of 2000 (RELIABILITY.md).
    let fewest = *per_client.iter().min().unwrap();
    assert!(fewest * 20 >= sent, "a client was starved: requests per client {per_client:?}");
    assert!(sent > 100, "only {sent} requests in {secs} s");
    assert_ne!(after.state, ControllerState::Fault as u32);
    assert_eq!(after.rt_allocations, 0);
    println!(
        "command storm {secs} s: {sent} requests ({:.0}/s; per client {per_client:?}), {ok} ok + {bad} refused as bad, {resent} resent after 500 ms without a reply, {} lost; {} ticks, {} missed periods",
        sent as f64 / secs,
        lost.len(),
        after.tick - before.tick,
        after.missed_periods - before.missed_periods
    );
}

/// No request may go unanswered, and no client may be starved by the others (iceoryx2
/// 0.10's server receives from its clients in a fixed order: RELIABILITY.md).
#[test]
fn a_command_storm_gets_every_request_answered() {
    command_storm(2.0);
}

#[test]
#[ignore = "long variant (30 s): cargo test --release --test online faults -- --ignored"]
fn a_command_storm_for_30_s() {
    command_storm(30.0);
}

/// Scenario 6: 200 clients connect, send, and leave, one after the other, with both
/// messaging patterns; no "exceeds max publishers/clients", no growth.
#[test]
fn clients_connecting_and_leaving_200_times_leave_no_trace() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("churn", CONFIG, &["--model", model.to_str().unwrap()]);
    let names = ServiceNames::new(&d.instance);
    let raw = Raw::new(&d.instance);
    raw.request(Request::new(CommandCode::Status)); // warm up: first mappings
    let (rss0, fds0) = resources(d.pid());
    let t0 = status(&d);
    let node = ipc::node(&format!("test-churn-{}", std::process::id())).unwrap();
    for k in 0..200u64 {
        // A new env publisher and a new command client every round (the 17th would fail
        // if the departed ones were not released: qos allows 16 of each).
        let env = ipc::env_service(&node, &names, ipc::Open::Existing).unwrap();
        let p = env.publisher_builder().create().unwrap_or_else(|e| panic!("round {k}: env publisher: {e:?}"));
        p.send_copy(EnvUpdate::new(k, monotonic_ns(), &[0.7 + (k % 10) as f64 * 0.01, 0.6])).unwrap();
        let reply = raw.request(Request::new(CommandCode::Status)); // a fresh client each call
        assert_eq!(ReplyCode::from_code(reply.code), Some(ReplyCode::Ok), "round {k}");
        // Hold the publisher until the daemon took the sample, then leave.
        let want = t0.env_received + k + 1;
        wait_for(&d, "the round's update", Duration::from_secs(5), |s| s.env_received >= want);
        drop(p);
    }
    let t1 = status(&d);
    counters_add_up(&t1);
    assert_eq!(t1.env_received - t0.env_received, 200);
    std::thread::sleep(Duration::from_millis(300));
    let (rss1, fds1) = resources(d.pid());
    assert!(rss1 <= rss0 + 512, "RSS grew from {rss0} to {rss1} KiB over 200 connections");
    assert!(fds1 <= fds0 + 4, "open descriptors grew from {fds0} to {fds1} over 200 connections");
    assert!(!d.log().contains("exceeds"), "{}", d.log());
    println!("200 connect/leave rounds: RSS {rss0} → {rss1} KiB, fds {fds0} → {fds1}");
}

fn write_stats(d: &Daemon) -> (ReplyCode, String) {
    let r = Raw::new(&d.instance).request(Request::new(CommandCode::WriteStats));
    (ReplyCode::from_code(r.code).unwrap(), r.message.get().unwrap().to_string())
}

fn ticks_on(d: &Daemon, from: &Telemetry) {
    let t = wait_for(d, "the loop ticking on", Duration::from_secs(5), |s| s.tick > from.tick + 200);
    assert_ne!(t.state, ControllerState::Fault as u32);
    assert_eq!(t.rt_allocations, 0);
}

/// Scenario 7a: the statistics directory is replaced by a file (unwritable) → `write-stats`
/// reports the error; the loop is unaffected; a later write to a good directory works.
#[test]
fn statistics_to_an_unwritable_directory_report_an_error_and_the_loop_goes_on() {
    let d = Daemon::start("stats-ro", CONFIG, &[]);
    let stats = d.dir.join("stats");
    std::fs::remove_dir_all(&stats).unwrap();
    std::fs::write(&stats, "in the way").unwrap();
    let before = status(&d);
    let (code, msg) = write_stats(&d);
    assert_eq!(code, ReplyCode::Failed, "{msg}");
    assert!(msg.contains("stats"), "the error names the path: {msg}");
    ticks_on(&d, &before);
    std::fs::remove_file(&stats).unwrap();
    let (code, msg) = write_stats(&d);
    assert_eq!(code, ReplyCode::Ok, "{msg}");
}

/// Scenario 7b: a full file system (a small tmpfs mounted over the statistics directory,
/// then filled) → the error is reported, the old files stay intact (each is written to a
/// temporary name, then renamed), the loop goes on. Needs root for the mount; CI runs as
/// root (a non-root run says so and skips).
#[test]
fn statistics_to_a_full_file_system_report_an_error_and_the_loop_goes_on() {
    if unsafe { libc::geteuid() } != 0 {
        println!("SKIPPED: mounting a tmpfs needs root");
        return;
    }
    let mut d = Daemon::start("stats-full", CONFIG, &[]);
    let mnt = d.dir.join("stats");
    let ok = Command::new("mount").args(["-t", "tmpfs", "-o", "size=256k", "tmpfs"]).arg(&mnt).status().unwrap();
    assert!(ok.success(), "mount tmpfs");
    struct Unmount(std::path::PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(&self.0).status();
        }
    }
    let _guard = Unmount(mnt.clone());
    let before = status(&d);
    let (code, msg) = write_stats(&d);
    assert_eq!(code, ReplyCode::Ok, "an empty tmpfs takes one set: {msg}");
    let good = std::fs::read_to_string(mnt.join("compute.hgrm")).unwrap();
    // Fill it up.
    let _ = std::fs::write(mnt.join("filler"), vec![0u8; 1024 * 1024]);
    let (code, msg) = write_stats(&d);
    assert_eq!(code, ReplyCode::Failed, "{msg}");
    assert!(msg.contains("No space left"), "{msg}");
    assert_eq!(std::fs::read_to_string(mnt.join("compute.hgrm")).unwrap(), good, "the old file is intact");
    ticks_on(&d, &before);
    // The daemon first, then the unmount, then its directory (dropping `d` removes it;
    // a directory with a file system mounted on it is not removed, and stayed behind).
    d.signal_and_wait("-KILL", Duration::from_secs(10));
    drop(_guard);
    drop(d);
}

#[test]
fn a_resent_request_is_answered_once_and_executed_once() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("resend", CONFIG, &["--model", model.to_str().unwrap()]);
    d.ok(&["state", "0.7,0.6"]);
    // One client port, as a client that resends uses.
    let client = reblend_client::Daemon::connect(&d.instance).unwrap();
    let ask = |req: Request| client.request_raw(req).unwrap();
    let start = Request { id: 4242, ..Request::new(CommandCode::Start) };
    let first = ask(start);
    assert_eq!(ReplyCode::from_code(first.code), Some(ReplyCode::Ok), "{:?}", first.message.get());
    let again = ask(start);
    assert_eq!(again.message.get(), first.message.get(), "the cached reply");
    assert_eq!(ReplyCode::from_code(again.code), Some(ReplyCode::Ok));
    // A new id executes: now it is already running.
    let other = ask(Request { id: 4243, ..Request::new(CommandCode::Start) });
    assert_eq!(ReplyCode::from_code(other.code), Some(ReplyCode::Refused), "{:?}", other.message.get());
}
