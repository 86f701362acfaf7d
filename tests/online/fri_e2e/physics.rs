//! The physics pouring world end to end: reblendd pours on `lwr-sim --world pour-physics`
//! (a few hundred DEM kernels, in lockstep over the blackboard), the roll-outs of
//! `reblend learn --online` executed there: the kernels leave cup A and land in cup B, the
//! balance reads what rests there, and the daemon's tick allocates nothing.

use std::time::Duration;

use super::{Learned, Link, fri_config, learn_online_then_offline, one_robot_at_a_time, pour_model, pouring_sim};
use crate::util::{Daemon, TempDir};

/// The kernels in cup A: 84 g of maize, a short pour.
const KERNELS: &str = "300";

#[test]
fn physics_pours_executed_through_reblendd_move_kernels_into_cup_b_and_the_balance_reads_them() {
    let _one = one_robot_at_a_time();
    let dir = TempDir::new("pour-physics");
    let model = pour_model(&dir);
    let traces = dir.join("traces");
    let d = Daemon::start("pour-physics", &fri_config(Link::Board), &["--model", &model]);
    let args =
        ["--world", "pour-physics", "--kernels", KERNELS, "--pour-seed", "1", "--pour-trace", traces.to_str().unwrap()];
    let mut sim = pouring_sim(&d, &args);
    // The deepest pour the model knows (its peak tilt past 100°: 84 g of kernels lie on
    // the wall of a level cup, as the surrogate's 0.17 kg at 90° would), so that most leaves.
    let base: Vec<String> =
        ["learn", "--model", &model, "--task", "pour", "--q-rl", "0.38,1.1", "--updates", "1", "--rollouts", "1"]
            .map(String::from)
            .to_vec();
    let Learned { on, after, .. } =
        learn_online_then_offline(&dir, &d, &mut sim, &base, Duration::from_secs(600), Duration::from_secs(120));
    assert_eq!(on.len(), 1 + 2, "the initial evaluation, a roll-out and the mean");
    assert_eq!(after.rt_allocations, 0);
    let log = std::fs::read_to_string(d.dir.join("sim.log")).unwrap_or_default();
    assert!(log.contains("pouring world (300 maize kernels (DEM))"), "{log}");
    let mut pours = 0;
    for entry in std::fs::read_dir(&traces).unwrap() {
        let text = std::fs::read_to_string(entry.unwrap().path()).unwrap();
        let last: Vec<f64> = text.lines().last().unwrap().split(", ").map(|v| v.trim().parse().unwrap()).collect();
        // t, cup_b_x, spout_x, tilt_deg, caught, spilled, balance
        let (caught, spilled, balance) = (last[4], last[5], last[6]);
        assert!(caught > 0.005, "physics caught {caught} kg:\n{text}");
        assert!(caught + spilled <= 0.09, "more corn than cup A held: {caught} + {spilled}");
        // The balance (1 g, settling through its lag) reads what rests in cup B.
        assert!((balance - caught).abs() <= 0.004, "the balance read {balance} for {caught} caught");
        pours += 1;
    }
    assert!(pours >= 3, "{pours} traces for 3 executed pours");
}
