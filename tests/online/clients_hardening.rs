//! Clients that harm other clients (issue "Hardening, third pass"; RELIABILITY.md rows
//! 47–50): a process holding every command connection, another client's results read as
//! one's own, forged update numbers, abandoned loads. Each test failed on the build before.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::util::{ChildGuard, Daemon, Raw, TempDir, model_file, status, stderr, stdout, streaming_client, wait_for};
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
