//! The simulated robot's answers to outcome requests (`robot/outcome`): its pose by forward
//! kinematics, the reaching error, and the pouring world's scene, start and readings.

use reblend_ipc::{Outcome, OutcomeRequest, OutcomeTask, PourReading, ReplyCode, SCHEMA, Text};

use crate::tasks::pour::{PourWorld, Scene};

/// The outcome of measured `joints` after `cycles` of `sample_time` \[s\] for `req`, acting
/// on the pouring `world` if the robot has one; a request that fails validation (the
/// contract's checks, then a pouring scene's) gets a refusal naming why.
pub fn answer(
    req: &OutcomeRequest,
    joints: &[f64; 7],
    cycles: u64,
    sample_time: f64,
    world: Option<&mut PourWorld>,
) -> Outcome {
    let mut o = Outcome {
        schema: SCHEMA,
        code: ReplyCode::Ok as u32,
        cycles,
        sim_time_s: cycles as f64 * sample_time,
        joints: *joints,
        flange_position: [f64::NAN; 3],
        flange_rotation: [f64::NAN; 9],
        target: [f64::NAN; 3],
        error_m: f64::NAN,
        pour: PourReading::NONE,
        message: Text::new(""),
    };
    let pose = reblend_lwr::kinematics::forward(joints);
    o.flange_position = pose.translation.to_array();
    let m = pose.matrix3;
    for (r, row) in o.flange_rotation.chunks_exact_mut(3).enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m.col(c)[r];
        }
    }
    let decoded = req.decode().and_then(|(task, q)| match task {
        OutcomeTask::PourScene => Scene::decode(q).map(|_| (task, q)),
        _ => Ok((task, q)),
    });
    match decoded {
        Err(e) => {
            o.code = ReplyCode::BadRequest as u32;
            o.message = Text::new(&e);
        }
        Ok((OutcomeTask::Pose, _)) => {}
        Ok((OutcomeTask::Reach, q)) => {
            let t = crate::tasks::reach::target(q);
            o.target = t.to_array();
            o.error_m = (pose.translation - t).length();
        }
        Ok((OutcomeTask::ReachPath, _)) => {
            o.code = ReplyCode::BadRequest as u32;
            o.message = Text::new("this robot has no moving target (start lwr-sim with --world reach-target)");
        }
        Ok((task, q)) => match world {
            None => {
                o.code = ReplyCode::BadRequest as u32;
                o.message =
                    Text::new("this robot has no pouring world (start lwr-sim with --world pour or pour-physics)");
            }
            Some(w) => {
                match task {
                    OutcomeTask::PourScene => {
                        if let Ok(scene) = Scene::decode(q) {
                            w.set_scene(scene);
                        }
                    }
                    OutcomeTask::PourGo => match q {
                        // Validated by `OutcomeRequest::decode`: a whole number in [1, 2^53].
                        [k] => w.go_numbered(*k as u64),
                        _ => w.go(),
                    },
                    _ => {}
                }
                let m = w.masses();
                o.pour = PourReading {
                    // Only a reading draws the balance's noise (see World::go).
                    balance: if task == OutcomeTask::Pour { w.read_balance() } else { w.balance_rounded() },
                    caught: m.caught,
                    spilled: m.spilled,
                    left: m.left,
                    time_s: w.time(),
                    cup_b_x: w.cup_b_x(),
                };
            }
        },
    }
    o
}

/// [`answer`] for a robot with the moving table target (`--world reach-target`): a
/// [`OutcomeTask::ReachPath`] request sets the target's path (validated first; a refused
/// one changes nothing) and its answer holds the path's start as `target`; every other
/// request is answered as [`answer`] does without a pouring world.
pub fn answer_target(
    req: &OutcomeRequest,
    joints: &[f64; 7],
    cycles: u64,
    sample_time: f64,
    host: &mut crate::stream::TargetHost,
) -> Outcome {
    let path = match req.decode() {
        Ok((OutcomeTask::ReachPath, q)) => crate::tasks::reach_target::TargetPath::decode(q),
        _ => return answer(req, joints, cycles, sample_time, None),
    };
    let pose = OutcomeRequest::new(OutcomeTask::Pose, &[]);
    let mut o = answer(&pose, joints, cycles, sample_time, None);
    match path {
        Ok(p) => {
            host.set_path(p);
            o.target = crate::tasks::reach::target(&p.from).to_array();
        }
        Err(e) => {
            o.code = ReplyCode::BadRequest as u32;
            o.message = Text::new(&e);
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_outcome_names_what_was_wrong_with_its_request_and_scores_the_pose_it_was_given() {
        let home = reblend_lwr::HOME_DEG.map(f64::to_radians);
        let pose = reblend_lwr::kinematics::forward(&home);
        let ok = answer(&OutcomeRequest::new(OutcomeTask::Reach, &[0.8, 0.6]), &home, 2000, 1e-3, None);
        assert_eq!(ok.code, ReplyCode::Ok as u32);
        assert_eq!(ok.sim_time_s, 2.0);
        let t = crate::tasks::reach::target(&[0.8, 0.6]);
        assert_eq!(ok.target, t.to_array());
        assert!((ok.error_m - (pose.translation - t).length()).abs() < 1e-15);
        assert_eq!(ok.flange_position, pose.translation.to_array());
        let only_pose = answer(&OutcomeRequest::new(OutcomeTask::Pose, &[]), &home, 1, 1e-3, None);
        assert_eq!(only_pose.code, ReplyCode::Ok as u32);
        assert!(only_pose.error_m.is_nan() && only_pose.flange_position[0].is_finite());
        let refused = |r: OutcomeRequest, says: &str| {
            let o = answer(&r, &home, 1, 1e-3, None);
            assert_eq!(o.code, ReplyCode::BadRequest as u32);
            let msg = o.message.get().unwrap();
            assert!(msg.contains(says), "{msg}");
        };
        refused(OutcomeRequest::new(OutcomeTask::Reach, &[0.8, 0.6, 0.1]), "2-D table position");
        refused(OutcomeRequest::new(OutcomeTask::Reach, &[f64::NAN, 0.6]), "non-finite");
        refused(OutcomeRequest { task: 9, ..OutcomeRequest::new(OutcomeTask::Pose, &[]) }, "unknown outcome task 9");
        refused(OutcomeRequest { q_dim: 1000, ..OutcomeRequest::new(OutcomeTask::Pose, &[]) }, "at most");
        refused(OutcomeRequest { schema: 1, ..OutcomeRequest::new(OutcomeTask::Pose, &[]) }, "schema version 1");
    }

    #[test]
    fn pouring_outcomes_set_the_scene_start_the_pour_and_read_the_balance() {
        use crate::tasks::pour::{INITIAL_MASS, PourWorld, Scene, World};
        let home = crate::tasks::pour::start_pose().unwrap();
        let scene = Scene::moving(0.2, 0.9, 1.3, 2.0, 0.05);
        let req = |t, q: &[f64]| OutcomeRequest::new(t, q);
        // No world: refused, naming how to get one.
        let o = answer(&req(OutcomeTask::PourGo, &[]), &home, 1, 1e-3, None);
        assert!(o.message.get().unwrap().contains("--world pour"));
        let mut w = PourWorld::Surrogate(World::new(Scene::still(0.1, 1.1), 7));
        for (bad, says) in [
            (vec![0.2, 0.9], "8 values"),
            (vec![0.9, 0.9, 1.3, 2.0, 0.05, -1.0, 0.2, 1.0], "m = 0.9"),
            (vec![0.2, 0.9, 3.0, 2.0, 0.05, -1.0, 0.2, 1.0], "x1 = 3"),
            (vec![0.2, 0.9, 1.3, 2.0, 9.0, -1.0, 0.2, 1.0], "speed = 9"),
            (vec![0.2, 0.9, 1.3, 2.0, 0.05, -1.0, 0.2, 0.5], "stream = 0.5"),
        ] {
            let o = answer(&req(OutcomeTask::PourScene, &bad), &home, 1, 1e-3, Some(&mut w));
            assert_eq!(o.code, ReplyCode::BadRequest as u32);
            assert!(o.message.get().unwrap().contains(says), "{:?}", o.message.get());
        }
        assert_eq!(w.scene(), &Scene::still(0.1, 1.1), "a refused scene changes nothing");
        let o = answer(&req(OutcomeTask::PourScene, &scene.encode()), &home, 1, 1e-3, Some(&mut w));
        assert_eq!(o.code, ReplyCode::Ok as u32);
        assert_eq!((o.pour.left, o.pour.caught, o.pour.time_s, o.pour.cup_b_x), (INITIAL_MASS, 0.0, 0.0, 0.9));
        assert_eq!(w.scene(), &scene);
        assert!(!w.running());
        w.step(1.0, &home);
        assert_eq!(w.time(), 0.0, "paused until go");
        answer(&req(OutcomeTask::PourGo, &[]), &home, 1, 1e-3, Some(&mut w));
        assert!(w.running());
        for _ in 0..3000 {
            w.step(1e-3, &home);
        }
        let o = answer(&req(OutcomeTask::Pour, &[]), &home, 1, 1e-3, Some(&mut w));
        assert!((o.pour.time_s - 3.0).abs() < 1e-9 && (o.pour.cup_b_x - 0.95).abs() < 1e-9, "{:?}", o.pour);
        assert_eq!(o.pour.left, INITIAL_MASS, "the start pose holds cup A upright");
    }

    #[test]
    fn a_target_path_is_set_only_on_a_robot_with_the_moving_target_and_only_if_valid() {
        use crate::stream::TargetHost;
        use crate::tasks::reach_target::TargetPath;
        let home = reblend_lwr::HOME_DEG.map(f64::to_radians);
        let path = TargetPath { from: [0.7, 0.55], to: [0.9, 0.65], move_s: 5.0 };
        let req = OutcomeRequest::new(OutcomeTask::ReachPath, &path.encode());
        let o = answer(&req, &home, 1, 1e-3, None);
        assert_eq!(o.code, ReplyCode::BadRequest as u32);
        assert!(o.message.get().unwrap().contains("--world reach-target"));
        let mut host = TargetHost::new("unit", None);
        let bad = OutcomeRequest::new(OutcomeTask::ReachPath, &[0.7, 0.55, 1.5, 0.65, 5.0]);
        let o = answer_target(&bad, &home, 1, 1e-3, &mut host);
        assert!(o.code == ReplyCode::BadRequest as u32 && o.message.get().unwrap().contains("x1 = 1.5"));
        assert!(!host.world.armed(), "a refused path changes nothing");
        let o = answer_target(&req, &home, 1, 1e-3, &mut host);
        assert_eq!(o.code, ReplyCode::Ok as u32);
        assert_eq!(o.target, crate::tasks::reach::target(&[0.7, 0.55]).to_array());
        assert_eq!((host.world.path(), host.world.armed()), (&path, true));
        // The clock stands until the arm moves, then runs; a reaching outcome still scores.
        host.step(1e-3, false);
        assert_eq!(host.world.time(), 0.0);
        for _ in 0..100 {
            host.step(1e-3, true);
        }
        assert!((host.world.time() - 0.1).abs() < 1e-9);
        let reach = answer_target(&OutcomeRequest::new(OutcomeTask::Reach, &[0.8, 0.6]), &home, 1, 1e-3, &mut host);
        assert!(reach.code == ReplyCode::Ok as u32 && reach.error_m.is_finite());
    }

    /// A go may carry the pour's number: the balance's noise is drawn from it, so a pour
    /// executed again under its number reads what its first attempt (and the `k`-th pour of
    /// a fresh world) read, whatever was poured in between.
    #[test]
    fn a_numbered_go_draws_the_balance_noise_of_its_number() {
        use crate::tasks::pour::{PourWorld, Scene, World};
        let home = crate::tasks::pour::start_pose().unwrap();
        let go = |w: &mut PourWorld, q: &[f64]| {
            answer(&OutcomeRequest::new(OutcomeTask::PourGo, q), &home, 1, 1e-3, Some(w))
        };
        let readings = |w: &mut PourWorld| -> Vec<f64> {
            (0..200)
                .map(|_| {
                    answer(&OutcomeRequest::new(OutcomeTask::Pour, &[]), &home, 1, 1e-3, Some(&mut *w)).pour.balance
                })
                .collect()
        };
        let scene = Scene::still(0.2, 1.1);
        let mut w = PourWorld::Surrogate(World::new(scene, 7));
        for (bad, says) in [
            (vec![0.0], "pour number 0"),
            (vec![2.5], "pour number 2.5"),
            (vec![-3.0], "pour number -3"),
            (vec![2f64.powi(54)], "from 1 to 2^53"),
            (vec![1.0, 2.0], "at most its number, got 2"),
        ] {
            let o = go(&mut w, &bad);
            assert_eq!(o.code, ReplyCode::BadRequest as u32, "{bad:?}");
            assert!(o.message.get().unwrap().contains(says), "{bad:?}: {:?}", o.message.get());
        }
        assert_eq!(w.pours(), 0, "a refused go starts nothing");
        // The third pour of a fresh world, unnumbered...
        let mut fresh = PourWorld::Surrogate(World::new(scene, 7));
        for _ in 0..3 {
            go(&mut fresh, &[]);
        }
        assert_eq!(fresh.pours(), 3);
        let third = readings(&mut fresh);
        // ...reads the noise of pour number 3 after five others, and not that of number 2.
        for _ in 0..5 {
            go(&mut w, &[]);
        }
        assert_eq!(go(&mut w, &[3.0]).code, ReplyCode::Ok as u32);
        assert_eq!(w.pours(), 3);
        assert_eq!(readings(&mut w), third);
        go(&mut w, &[2.0]);
        assert_ne!(readings(&mut w), third);
        go(&mut w, &[]);
        assert_eq!(w.pours(), 3, "an unnumbered go follows the last number");
    }
}
