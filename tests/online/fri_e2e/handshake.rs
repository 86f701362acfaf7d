//! The command-mode handshake end to end (decision 52): reblendd and lwr-sim set to the
//! same preset reach command mode, home and execute a movement, and on the daemon's
//! shutdown the emulated KRL program sees that preset's stop value and drops to monitor
//! mode; set to different presets, the daemon never commands the robot. In lockstep over
//! the blackboard, so what is tested is the protocol, whatever the machine's load.

use std::time::{Duration, Instant};

use super::{Link, Sim, field, fri_config, model, one_robot_at_a_time, until_commanding, wait_state};
use crate::util::{Daemon, TempDir, stderr};
use reblend_ipc::ControllerState;
use reblend_lwr::fri::Preset;

/// lwr-sim in lockstep, its emulated KRL program following `preset`.
fn sim(d: &Daemon, preset: Preset) -> Sim {
    Sim::start_with(
        d,
        Link::Board,
        1e9,
        "min_quality = \"unacceptable\"\npacing = \"lockstep\"\nlockstep_timeout = \"1s\"\n",
        &format!("[fri.handshake]\npreset = \"{}\"\n", preset.name()),
    )
}

/// reblendd on the blackboard in lockstep, speaking `preset`.
fn daemon(tag: &str, preset: Preset, models: &TempDir) -> Daemon {
    let config = format!("{}[robot.handshake]\npreset = \"{}\"\n", fri_config(Link::Board), preset.name());
    Daemon::start(tag, &config, &["--model", &model(models)])
}

fn sim_log(d: &Daemon) -> String {
    std::fs::read_to_string(d.dir.join("sim.log")).unwrap_or_default()
}

fn same_preset_commands_and_stops_with_its_own_values(preset: Preset) {
    let _one = one_robot_at_a_time();
    let models = TempDir::new("fri-models");
    let mut d = daemon(&format!("hs-{}", preset.name()), preset, &models);
    let mut sim = sim(&d, preset);
    d.ok(&["state", "0.85,0.62"]);
    // A homing is refused until the robot grants command mode.
    until_commanding(&d, "home", Duration::from_secs(15), || format!("never in command mode:\n{}", sim_log(&d)));
    wait_state(&d, ControllerState::Ready, Duration::from_secs(30));
    d.ok(&["start"]);
    wait_state(&d, ControllerState::Done, Duration::from_secs(60));
    d.ok(&["shutdown"]);
    assert!(d.signal_and_wait("-0", Duration::from_secs(15)).success());
    let summary = sim.stop(&d.dir);
    let h = preset.handshake();
    let (i, log) = (h.krl_index(), sim_log(&d));
    println!("{}: lwr-sim: {summary}", preset.name());
    assert!(log.contains(&format!("KRL: friStart on $FRI_FRM_INT[{i}] = {}", h.cmd)), "{log}");
    assert!(log.contains(&format!("KRL: friStop on $FRI_FRM_INT[{i}] = {}", h.mon)), "{log}");
    if h.ack.is_some() {
        assert!(log.contains(&format!("$FRI_TO_INT[{i}] = {}", h.mon)), "the stop acknowledged:\n{log}");
    }
    assert_eq!((field(&summary, "state"), field(&summary, "reason")), ("Mon", "Requested"), "{summary}");
    assert_eq!(field(&summary, "rejected"), "0");
    let step: f64 = field(&summary, "max_cmd_step_rad").parse().unwrap();
    assert!(step > 0.0 && step < 3.2e-3, "largest command step {step} rad");
}

#[test]
fn the_reblend_preset_commands_lwr_sim_and_stops_it_with_2_in_fri_frm_int_1() {
    same_preset_commands_and_stops_with_its_own_values(Preset::Reblend);
}

#[test]
fn the_kuka_first_app_preset_commands_lwr_sim_and_stops_it_with_1_in_fri_frm_int_1() {
    same_preset_commands_and_stops_with_its_own_values(Preset::KukaFirstApp);
}

#[test]
fn the_centro_piaggio_preset_commands_lwr_sim_and_stops_it_with_0_in_fri_frm_int_2() {
    same_preset_commands_and_stops_with_its_own_values(Preset::CentroPiaggio);
}

/// A daemon and a robot of different conventions: a homing is refused for 5 s of lockstep
/// (thousands of cycles, against the 50 good ones that grant command mode). reblendd's
/// "reblend" against Piaggio's program: the interface never leaves MON. Piaggio's against
/// KUKA's: Piaggio's strategy value is KUKA's start request, so the interface enters CMD,
/// but without Piaggio's acknowledgement reblendd only mirrors the robot's own command.
#[test]
fn mismatched_presets_never_reach_command_mode() {
    let _one = one_robot_at_a_time();
    let models = TempDir::new("fri-models");
    for (daemon_preset, robot_preset, robot_cmd) in
        [(Preset::Reblend, Preset::CentroPiaggio, false), (Preset::CentroPiaggio, Preset::KukaFirstApp, true)]
    {
        let pair = format!("reblendd {} / lwr-sim {}", daemon_preset.name(), robot_preset.name());
        let mut d = daemon("hs-mismatch", daemon_preset, &models);
        let mut sim = sim(&d, robot_preset);
        d.ok(&["state", "0.85,0.62"]);
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            let o = d.cli(&["home"]);
            assert!(!o.status.success(), "{pair}: a homing was accepted");
            assert!(stderr(&o).contains("command mode"), "{pair}: {}", stderr(&o));
            std::thread::sleep(Duration::from_millis(250));
        }
        d.ok(&["shutdown"]);
        assert!(d.signal_and_wait("-0", Duration::from_secs(15)).success());
        let summary = sim.stop(&d.dir);
        let log = sim_log(&d);
        println!("{pair}: lwr-sim: {summary}");
        let cycles: u64 = field(&summary, "cycles").parse().unwrap();
        assert!(cycles > 500, "{pair}: only {cycles} cycles ran");
        assert_eq!(log.contains("Mon → Cmd"), robot_cmd, "{pair}:\n{log}");
        // Never commanded: every command the robot took was its own pose mirrored back, so
        // the arm stands where it started. (Not max_cmd_step_rad: entering CMD it compares
        // the first command with the noisy measured pose.)
        let joints: Vec<f64> = field(&summary, "joints").split(',').map(|v| v.parse().unwrap()).collect();
        for (j, (q, h)) in joints.iter().zip(reblend_lwr::HOME_DEG).enumerate() {
            assert!((q - h.to_radians()).abs() < 1e-6, "{pair}: joint {j} moved to {q} rad");
        }
    }
}
