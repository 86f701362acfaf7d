//! Record and replay (#17): a daemon on loopback records a run with a random q walk
//! streamed to it; the recording read back replays bit for bit through the controller,
//! and a replay that applies one update a tick late differs.

use std::time::Duration;

use crate::util::{Daemon, TempDir, model_file, status, wait_for};
use reblend_client as client;
use reblend_ipc::ControllerState;
use reblend_maths::rng::Rng;

#[test]
fn a_recorded_run_replays_bit_for_bit_and_an_update_moved_by_one_tick_does_not() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("record", "", &["--model", model.to_str().unwrap()]);
    let file = d.dir.join("run.mcap");
    let c = client::Daemon::connect(&d.instance).unwrap();
    let mut env = c.env_publisher().unwrap();
    env.send(&[0.7, 0.55]).unwrap();
    wait_for(&d, "q", Duration::from_secs(5), |s| s.env_applied >= 1);
    let started = c.record_start(&file).unwrap();
    assert!(started.contains("recording to"), "{started}");
    let again = c.record_start(d.dir.join("second.mcap")).unwrap_err().to_string();
    assert!(again.contains("already recording"), "{again}");
    assert!(!d.dir.join("second.mcap").exists(), "a refused recording leaves no file");
    c.start().unwrap();
    // A random walk at about 100 Hz for 2 s, inside the model's bounds.
    let mut rng = Rng::new(17);
    let mut q = [0.7, 0.55];
    for _ in 0..200 {
        q[0] = (q[0] + 0.01 * rng.normal()).clamp(0.62, 0.98);
        q[1] = (q[1] + 0.005 * rng.normal()).clamp(0.52, 0.68);
        env.send(&q).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    c.set_alpha_s(1.5).unwrap();
    wait_for(&d, "done", Duration::from_secs(60), |s| s.state == ControllerState::Done as u32);
    assert_eq!(status(&d).recording, 1);
    let stopped = c.record_stop().unwrap();
    println!("{stopped}");
    assert!(stopped.contains("0 events lost"), "{stopped}");
    assert_eq!(status(&d).recording, 0);
    assert!(c.record_stop().unwrap_err().to_string().contains("not recording"));

    let bytes = std::fs::read(&file).unwrap();
    let rec = reblend_record::read(&bytes).unwrap();
    // The daemon's counts are the file's.
    assert!(stopped.contains(&rec.counts.to_string()), "the reply {stopped:?} vs the file's {}", rec.counts);
    let s = status(&d);
    assert_eq!(rec.counts.0[3], s.env_applied - 1, "every update applied while recording, recorded");
    assert_eq!(rec.counts.0[2], 2, "start and set-alpha-s");
    let out = reblend_record::replay(&rec).unwrap();
    assert!(!out.began_moving);
    assert_eq!(out.ticks.len() as u64, rec.counts.ticks());
    let (worst, first) = out.compare();
    println!("replay of {} ticks: largest difference {worst:e} rad, first at {first:?}", out.ticks.len());
    assert_eq!(first, None, "the replay differs from the recording (largest {worst:e} rad)");

    // Sensitivity: an update applied one tick later than recorded changes the setpoints.
    let mut late = rec.clone();
    let (&tick, _) = late.env.iter().min_by_key(|(t, _)| **t).unwrap();
    let u = late.env.remove(&tick).unwrap();
    late.env.insert(tick + 1, u);
    let (worst, first) = reblend_record::replay(&late).unwrap().compare();
    println!("with the first update one tick late: largest difference {worst:e} rad from tick {first:?}");
    assert!(
        first.is_some_and(|f| f >= tick),
        "moving the update at tick {tick} by a tick must show, from that tick on"
    );

    // `reblend replay --compare` says the same, and writes the setpoints.
    let csv = d.dir.join("replay.csv");
    let o = crate::util::reblend(
        d.dir.path(),
        &["replay", file.to_str().unwrap(), "--csv", csv.to_str().unwrap(), "--compare"],
        Duration::from_secs(60),
    );
    let text = crate::util::stdout(&o);
    assert!(o.status.success() && text.contains("bit for bit"), "{text}{}", crate::util::stderr(&o));
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count();
    assert_eq!(rows as u64, rec.counts.ticks() + 1);
}

/// A daemon killed (kill -9) while recording leaves a file without its end; the daemon
/// ends a chunk every second, so `reblend replay` reads the run up to the last one and
/// replays it bit for bit, saying that the file is cut short. Before: "Chunk ended in the
/// middle of a record", nothing replayable.
#[test]
fn a_recording_cut_short_by_kill_9_replays_what_it_holds() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let mut d = Daemon::start("record-kill", "", &["--model", model.to_str().unwrap()]);
    let file = d.dir.join("run.mcap");
    let c = client::Daemon::connect(&d.instance).unwrap();
    let mut env = c.env_publisher().unwrap();
    env.send(&[0.7, 0.55]).unwrap();
    wait_for(&d, "q", Duration::from_secs(5), |s| s.env_applied >= 1);
    let before = status(&d).tick;
    c.record_start(&file).unwrap();
    c.start().unwrap();
    std::thread::sleep(Duration::from_millis(2500));
    let ran = status(&d).tick - before;
    drop((env, c));
    let st = d.signal_and_wait("-KILL", Duration::from_secs(10));
    assert!(!st.success(), "{st}");
    let o =
        crate::util::reblend(d.dir.path(), &["replay", file.to_str().unwrap(), "--compare"], Duration::from_secs(60));
    let text = crate::util::stdout(&o);
    assert!(o.status.success(), "{text}{}", crate::util::stderr(&o));
    assert!(text.contains("cut short") && text.contains("bit for bit"), "{text}");
    let replayed: u64 = text
        .split("replayed ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{text}"));
    println!("{ran} ticks ran while recording, {replayed} replayed from the file cut short");
    // Lost: what came after the last chunk's end, at most a second of 1 kHz ticks and those
    // still in the recorder's ring (a slow machine ticks fewer, never more).
    assert!(replayed > 0 && replayed + 1500 >= ran, "{replayed} of {ran} ticks kept");
    assert!(replayed <= ran + 10, "{replayed} of {ran} ticks");
}
