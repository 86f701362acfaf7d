//! Clients that harm other clients (issue "Hardening, third pass"; RELIABILITY.md rows
//! 47–50): a process holding every command connection, another client's results read as
//! one's own, forged update numbers, abandoned loads. Each test failed on the build before.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::util::{
    ChildGuard, Daemon, Raw, TempDir, model_file, output_within, status, stderr, stdout, streaming_client,
    unique_instance, wait_for,
};
use reblend_ipc::{Command, ControllerState, EnvUpdate, Reply, ReplyCode};
use reblend_maths::model::Model;
use reblend_sim::tasks::generated;
use reblend_sys::monotonic_ns;

const CONFIG: &str = "[telemetry]\nrate_hz = 100\n";

fn message(r: &Reply) -> String {
    r.message.get().unwrap_or("?").to_string()
}

/// Every command connection held by one process (16 idle `Daemon`s) made `reblend stop`
/// fail with ExceedsMaxSupportedClients; only SIGTERM still stopped the arm. A stop now
/// goes over the stop service and gets through.
#[test]
fn stop_gets_through_while_one_process_holds_every_command_connection() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("hold-all", CONFIG, &["--model", model.to_str().unwrap()]);
    d.ok(&["state", "0.7,0.6"]);
    d.ok(&["start"]);
    let first = reblend_client::Daemon::connect(&d.instance).unwrap();
    let telemetry = first.telemetry().unwrap();
    let mut held = vec![first];
    let refused = loop {
        match reblend_client::Daemon::connect(&d.instance) {
            Ok(c) => held.push(c),
            Err(e) => break e.to_string(),
        }
        assert!(held.len() <= 256, "no limit on the command service's connections?");
    };
    println!("{} connections held; the next: {refused}", held.len());
    assert!(refused.contains("ExceedsMaxSupportedClients"), "{refused}");
    assert_eq!(held.len(), reblend_ipc::qos::COMMAND_MAX_CLIENTS);
    // Neither status nor state gets through (the command service is full)…
    assert!(!d.cli(&["status"]).status.success());
    // …but a stop does, and the arm brakes to a hold.
    let t0 = Instant::now();
    let o = d.cli(&["stop"]);
    assert!(o.status.success(), "reblend stop: {}\n{}", stderr(&o), d.log());
    println!("reblend stop took {:?}: {}", t0.elapsed(), stdout(&o).trim());
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut last = None;
    while Instant::now() < deadline {
        if let Some(t) = telemetry.latest().unwrap() {
            last = Some(t.state);
            if t.state == ControllerState::Ready as u32 {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(last, Some(ControllerState::Ready as u32), "held after the stop");
    drop(held);
    assert_eq!(status(&d).state, ControllerState::Ready as u32);
}

/// One process holding every stop-service connection (64) as well as every command
/// connection (16) made `reblend stop` fail (ExceedsMaxSupportedClients on the stop
/// service): iceoryx2 cannot drop an idle connection from the server's side. A stop now
/// goes as a datagram to the daemon's stop socket, which has no connections to hold; and a
/// flood of junk datagrams on that socket neither stops the command service answering nor
/// a later stop getting through.
#[test]
fn stop_gets_through_while_one_process_holds_every_stop_and_command_connection() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("hold-stops", CONFIG, &["--model", model.to_str().unwrap()]);
    d.ok(&["state", "0.7,0.6"]);
    d.ok(&["start"]);
    let first = reblend_client::Daemon::connect(&d.instance).unwrap();
    let telemetry = first.telemetry().unwrap();
    let mut held = vec![first];
    while let Ok(c) = reblend_client::Daemon::connect(&d.instance) {
        held.push(c);
        assert!(held.len() <= 256, "no limit on the command service's connections?");
    }
    assert_eq!(held.len(), reblend_ipc::qos::COMMAND_MAX_CLIENTS);
    let node = reblend_ipc::node(&reblend_client::node_name("hold-stops")).unwrap();
    let names = reblend_ipc::ServiceNames::new(&d.instance);
    let service = reblend_ipc::stop_service(&node, &names, reblend_ipc::Open::Existing).unwrap();
    let mut stops_held = Vec::new();
    let refused = loop {
        match service.client_builder().create() {
            Ok(c) => stops_held.push(c),
            Err(e) => break format!("{e:?}"),
        }
        assert!(stops_held.len() <= 256, "no limit on the stop service's connections?");
    };
    println!("{} command and {} stop connections held; the next stop one: {refused}", held.len(), stops_held.len());
    assert_eq!(stops_held.len(), reblend_ipc::qos::STOP_MAX_CLIENTS);
    assert!(!d.cli(&["status"]).status.success(), "the command service is full");
    let t0 = Instant::now();
    let o = d.cli(&["stop"]);
    assert!(o.status.success(), "reblend stop: {}\n{}", stderr(&o), d.log());
    println!("reblend stop took {:?}: {}", t0.elapsed(), stdout(&o).trim());
    assert_eq!(stdout(&o).trim(), "stopping: decelerating to a hold");
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut last = None;
    while Instant::now() < deadline && last != Some(ControllerState::Ready as u32) {
        if let Some(t) = telemetry.latest().unwrap() {
            last = Some(t.state);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(last, Some(ControllerState::Ready as u32), "held after the stop");
    drop((held, stops_held, telemetry));

    // 10,000 junk datagrams on the stop socket while clients ask for status.
    let path = reblend_ipc::stop_socket_path(&d.instance).unwrap();
    let flood = std::thread::spawn(move || {
        let s = std::os::unix::net::UnixDatagram::unbound().unwrap();
        s.set_write_timeout(Some(Duration::from_secs(10))).unwrap();
        (0..10_000u32).filter(|k| s.send_to(format!("junk {k}").as_bytes(), &path).is_ok()).count()
    });
    let t0 = Instant::now();
    let mut answered = 0;
    while !flood.is_finished() || answered < 3 {
        let o = d.cli(&["status"]);
        assert!(o.status.success(), "status during the flood: {}\n{}", stderr(&o), d.log());
        answered += 1;
    }
    let sent = flood.join().unwrap();
    println!("{sent} junk datagrams in {:?}; {answered} status answered meanwhile", t0.elapsed());
    assert_eq!(sent, 10_000);
    assert_eq!(status(&d).state, ControllerState::Ready as u32, "junk stops nothing");
    assert!(d.log().contains("were not `stop` (ignored)"), "{}", d.log());
    // A stop sent while another process floods the socket without pause gets through.
    d.ok(&["start"]);
    let path = reblend_ipc::stop_socket_path(&d.instance).unwrap();
    let flooding = Arc::new(AtomicBool::new(true));
    let flood = {
        let flooding = flooding.clone();
        std::thread::spawn(move || {
            let s = std::os::unix::net::UnixDatagram::unbound().unwrap();
            s.set_nonblocking(true).unwrap();
            let mut sent = 0u64;
            while flooding.load(Ordering::Relaxed) {
                sent += u64::from(s.send_to(b"junk", &path).is_ok());
            }
            sent
        })
    };
    std::thread::sleep(Duration::from_millis(100));
    let t0 = Instant::now();
    let o = d.cli(&["stop"]);
    let took = t0.elapsed();
    flooding.store(false, Ordering::Relaxed);
    let sent = flood.join().unwrap();
    assert!(o.status.success(), "reblend stop during a flood of {sent}: {}\n{}", stderr(&o), d.log());
    assert_eq!(stdout(&o).trim(), "stopping: decelerating to a hold");
    println!("reblend stop got through a flood of {sent} datagrams in {took:?}");
    assert!(took < reblend_client::ANSWER_TIMEOUT, "over the socket, not after its timeout: {took:?}");
    wait_for(&d, "Ready after the stop", Duration::from_secs(10), |s| s.state == ControllerState::Ready as u32);
    // A stop of a daemon at rest is refused as over the command service, word for word.
    let o = d.cli(&["stop"]);
    let direct = reblend_client::Daemon::connect(&d.instance).unwrap().stop().unwrap_err().to_string();
    assert!(!o.status.success());
    assert_eq!(stderr(&o).trim(), format!("error: {direct}"));
}

/// A regular file planted at the stop socket's path is refused at start, named, and left
/// as it is (the daemon removes only a socket there, a killed predecessor's).
#[test]
fn a_file_planted_at_the_stop_socket_path_is_refused_at_start() {
    let dir = TempDir::new("stop-plant");
    let root = dir.join("iox");
    std::fs::create_dir(&root).unwrap();
    let instance = unique_instance("plant");
    let planted = root.join(format!("reblend-{instance}.stop"));
    std::fs::write(&planted, "not a socket").unwrap();
    let cfg = dir.write("reblendd.toml", CONFIG);
    let mut c = std::process::Command::new(reblend_tests::bin("reblendd"));
    c.arg("--config").arg(&cfg).args(["--instance", &instance, "--stats-dir", ""]);
    c.env("REBLEND_IPC_ROOT", &root).current_dir(dir.path()).stdin(std::process::Stdio::null());
    let o = output_within(c, Duration::from_secs(30));
    let err = stderr(&o);
    println!("{err}");
    assert_eq!(o.status.code(), Some(1), "{err}");
    for want in [planted.display().to_string().as_str(), "a regular file", "not a socket", "refuses to start"] {
        assert!(err.contains(want), "{want:?} missing: {err}");
    }
    assert_eq!(std::fs::read_to_string(&planted).unwrap(), "not a socket", "left as it was");
}

/// `reblend state 5,5` (rejected) exited 0 with "0 rejected" 12 of 12 times while another
/// client streamed: it read the daemon's counters, every client's together. Now each
/// client reads its own updates' account.
#[test]
fn a_rejected_state_is_reported_while_another_client_streams() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("own-reject", CONFIG, &["--model", model.to_str().unwrap()]);
    let rows: String = (0..4000).map(|k| format!("{:.4},0.6\n", 0.7 + 0.1 * (k as f64 * 0.01).sin())).collect();
    let csv = d.dir.write("q.csv", &rows);
    let _streamer = ChildGuard(streaming_client(&d, &csv, "500", "3"));
    wait_for(&d, "the stream", Duration::from_secs(10), |s| s.env_received > 50);
    for k in 0..10 {
        let o = d.cli(&["state", "5,5"]);
        assert!(!o.status.success(), "try {k}: exit 0: {}", stdout(&o));
        assert!(
            stderr(&o).contains("1 update(s) rejected: outside the model's state bounds"),
            "try {k}: {}",
            stderr(&o)
        );
    }
}

/// And the other way round: a valid state is not blamed for another client's rejected
/// ones (the streaming client's rejections were reported as this one's).
#[test]
fn a_valid_state_is_not_blamed_for_another_clients_rejections() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("own-valid", CONFIG, &["--model", model.to_str().unwrap()]);
    let rows: String = (0..4000).map(|k| format!("{:.4},0.6\n", 50.0 + (k as f64 * 0.01).sin())).collect();
    let csv = d.dir.write("q.csv", &rows);
    let _streamer = ChildGuard(streaming_client(&d, &csv, "500", "3"));
    wait_for(&d, "the rejected stream", Duration::from_secs(10), |s| s.env_rejected > 50);
    for k in 0..10 {
        let o = d.cli(&["state", "0.8,0.6"]);
        assert!(o.status.success(), "try {k}: {}", stderr(&o));
        assert!(stdout(&o).contains("1 valid"), "try {k}: {}", stdout(&o));
    }
    assert!(status(&d).env_rejected > 100, "the stream was rejected all along");
}

/// A client jumping its update numbers by just under the old limit (a million) made
/// hundreds of millions "dropped unread", and every other client's `reblend state` then
/// failed with "starved of CPU". A jump beyond what the buffer could have lost is not
/// counted as dropped, and a client reads only its own updates' gaps.
#[test]
fn forged_update_numbers_neither_count_as_dropped_nor_fail_another_clients_state() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("forged-seq", CONFIG, &["--model", model.to_str().unwrap()]);
    let before = status(&d);
    let stop = Arc::new(AtomicBool::new(false));
    let forger = {
        let (stop, instance) = (stop.clone(), d.instance.clone());
        std::thread::spawn(move || {
            let c = reblend_client::Daemon::connect(&instance).unwrap();
            let mut p = c.env_publisher().unwrap();
            let mut k = 0u64;
            while !stop.load(Ordering::SeqCst) {
                p.send_update(EnvUpdate::new(k * 999_999, monotonic_ns(), &[0.8, 0.6])).unwrap();
                k += 1;
                std::thread::sleep(Duration::from_micros(50));
            }
            k
        })
    };
    wait_for(&d, "the forged stream", Duration::from_secs(10), |s| s.env_received > before.env_received + 1000);
    let mut failed = Vec::new();
    for k in 0..5 {
        let o = d.cli(&["state", "0.75,0.6"]);
        if !o.status.success() {
            failed.push(format!("try {k}: {}", stderr(&o)));
        }
    }
    stop.store(true, Ordering::SeqCst);
    let forged = forger.join().unwrap();
    let after = status(&d);
    let dropped = after.env_dropped - before.env_dropped;
    println!("{forged} forged updates; {dropped} counted dropped; {}", failed.join("; "));
    assert!(failed.is_empty(), "reblend state failed: {failed:?}");
    assert_eq!(dropped, 0, "{forged} forged updates made {dropped} dropped");
    assert!(d.log().contains("jumped its update numbers"), "{}", d.log());
}

/// Four loads abandoned at models.load_timeout disabled `load` until a restart, even after
/// they had finished, saying "earlier loads never finished". Now a worker whose load ends
/// late frees its slot, and the refusal meanwhile says what is true.
#[test]
fn loads_work_again_once_abandoned_loads_have_finished() {
    let dir = TempDir::new("abandoned");
    // Tens of MB of JSON: reading, building and timing it takes far longer than 100 ms.
    let big = dir.join("large.json");
    Model::new(generated::database(600, 7, 500, 2, 3).unwrap(), Some("generated".into())).save(&big).unwrap();
    let small = model_file(&dir);
    let config = format!("{CONFIG}[models]\nmax_file_mib = 256\nmax_entries = 1000\nload_timeout = \"100ms\"\n");
    let d = Daemon::start("abandoned", &config, &[]);
    let raw = Raw::new(&d.instance);
    let load = |p: &std::path::Path| raw.request(Command::LoadModel(p.to_path_buf()).encode(0).unwrap());
    for k in 0..4 {
        let r = load(&big);
        assert_eq!(ReplyCode::from_code(r.code), Some(ReplyCode::Failed), "load {k}: {}", message(&r));
        assert!(message(&r).contains("longer than models.load_timeout"), "load {k}: {}", message(&r));
    }
    // Four stuck workers: refused, saying why.
    let r = load(&small);
    println!("with four abandoned loads running: {}", message(&r));
    let t0 = Instant::now();
    let loaded = loop {
        let r = load(&small);
        if ReplyCode::from_code(r.code) == Some(ReplyCode::Ok) {
            break r;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "load refused {:?} after the abandoned ones: {}\n{}",
            t0.elapsed(),
            message(&r),
            d.log()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    println!("loaded {:?} later: {}", t0.elapsed(), message(&loaded));
    if ReplyCode::from_code(r.code) != Some(ReplyCode::Ok) {
        assert!(message(&r).contains("are still running"), "{}", message(&r));
        assert!(!message(&r).contains("never finished"), "{}", message(&r));
    }
    assert!(status(&d).model_generation >= 1);
}
