//! The drives switched off for 1 s mid-movement (issue 36, decision 0053), end to end on
//! both robot links: lwr-sim's scheduled window (`faults.drives_off_*`, counted in the
//! robot's cycles from the first answer that says a movement runs) with reblendd driving it.
//! What the robot saw is lwr-sim's own summary: every answer to a `power = 0` measurement
//! against the held pose, the largest command step in CMD, and why it last left CMD; what
//! the daemon did is its recording of the run, which also replays bit for bit.

use std::time::{Duration, Instant};

use crate::fri_e2e::{
    Link, Sim, field, fri_config, fri_config_rt, model, one_robot_at_a_time, reset_and_start, wait_sim_log, wait_state,
};
use crate::util::{Daemon, TempDir, status};
use reblend_ipc::ControllerState;

/// Off 2 s into the movement (of about 12 s), for 1 s.
const WINDOW: &str = "[faults]\ndrives_off_from = \"moving\"\ndrives_off_at = \"2s\"\ndrives_off_for = \"1s\"\n";

#[test]
fn drives_off_for_a_second_mid_movement_over_fri_udp_mirror_fault_and_resume_without_a_jump() {
    let _one = one_robot_at_a_time();
    drives_off_mid_movement(Link::udp(), false);
}

/// In lockstep (the robot's time simulated): the same window in the same cycles.
#[test]
fn drives_off_for_a_second_mid_movement_over_the_blackboard_mirror_fault_and_resume_without_a_jump() {
    let _one = one_robot_at_a_time();
    drives_off_mid_movement(Link::Board, true);
}

fn drives_off_mid_movement(link: Link, lockstep: bool) {
    let models = TempDir::new("drives-models");
    let config = if lockstep { fri_config(link) } else { fri_config_rt(link) };
    let mut d = Daemon::start("drives", &config, &["--model", &model(&models)]);
    let fri = if lockstep {
        "min_quality = \"unacceptable\"\npacing = \"lockstep\"\nlockstep_timeout = \"1s\"\n"
    } else {
        "min_quality = \"unacceptable\"\nstart_quality = \"bad\"\nmisses_to_mon = 1000\n"
    };
    let mut sim = Sim::start_with(&d, link, if lockstep { 1e9 } else { 120.0 }, fri, WINDOW);
    d.ok(&["state", "0.85,0.62"]);
    // The daemon's own record of the run, read back below.
    let file = d.dir.join("run.mcap");
    let c = reblend_client::Daemon::connect(&d.instance).unwrap();
    c.record_start(&file).unwrap();
    let t0 = Instant::now();
    while !d.cli(&["start"]).status.success() {
        assert!(t0.elapsed() < Duration::from_secs(15), "the robot never granted command mode:\n{}", d.log());
        std::thread::sleep(Duration::from_millis(100));
    }
    let off = wait_sim_log(&d, 0, "drives off (injected)");
    wait_sim_log(&d, off, "drives on (injected)");
    // The movement faulted with the drives as its cause, and stays in Fault after they
    // came back: the operator resets.
    wait_state(&d, ControllerState::Fault, Duration::from_secs(10));
    let text = d.ok(&["status"]);
    assert!(text.contains("last fault: the robot's drives went off while moving"), "{text}");
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(status(&d).state, ControllerState::Fault as u32, "{}", d.ok(&["status"]));
    // Reset and a new start run a movement to its end.
    reset_and_start(&d);
    wait_state(&d, ControllerState::Done, Duration::from_secs(40));
    let stopped = c.record_stop().unwrap();
    assert!(stopped.contains("0 events lost"), "{stopped}");
    drop(c);
    d.ok(&["shutdown"]);
    assert!(d.signal_and_wait("-0", Duration::from_secs(15)).success());
    let summary = sim.stop(&d.dir);
    println!("lwr-sim: {summary}");
    let log = std::fs::read_to_string(d.dir.join("sim.log")).unwrap_or_default();
    // The robot's view: 1 s of power = 0, and every answer then the held pose (f32 sums).
    assert_eq!(field(&summary, "drives_off_cycles"), "1000", "{summary}");
    let answers: u64 = field(&summary, "drives_off_answers").parse().unwrap();
    assert!(answers >= 100, "{answers} answers while the drives were off: {summary}");
    let dev: f64 = field(&summary, "drives_off_answer_dev_rad").parse().unwrap();
    assert!(dev < 1e-5, "an answer with the drives off was {dev} rad from the held pose");
    // Never a jump: CMD was left only by reblendd's shutdown, never for the step limit, and
    // every command in CMD stepped within the velocity limit (≤ 3.2 rad/s · 1 ms).
    assert!(!log.contains("reason Limits"), "lwr-sim left CMD for the step limit:\n{log}");
    assert_eq!(field(&summary, "reason"), "Requested", "{summary}\n{log}");
    let step: f64 = field(&summary, "max_cmd_step_rad").parse().unwrap();
    assert!(step > 0.0 && step < 3.2e-3, "largest command step {step} rad");

    // The daemon's view: every tick with the drives off sent the measured pose, and the
    // recording replays bit for bit (the fault included: it carries `drives_on`).
    let rec = reblend_record::read_file(&file).unwrap();
    let mut off = 0;
    for e in &rec.events {
        if let reblend_record::Recorded::Tick { tick, drives_on: false, measured, setpoint, .. } = e {
            off += 1;
            assert_eq!(measured, setpoint, "tick {tick}: with the drives off the setpoint is the measured pose");
        }
    }
    assert!(off >= 100, "{off} recorded ticks with the drives off");
    let out = reblend_record::replay(&rec).unwrap();
    let (worst, first) = out.compare();
    println!(
        "{off} recorded ticks with the drives off; {} replayed, largest difference {worst:e} rad",
        out.ticks.len()
    );
    assert_eq!(first, None, "the replay differs from the recording (largest {worst:e} rad)");
}
