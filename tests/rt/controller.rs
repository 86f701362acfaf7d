//! rt::Controller in-process: faults, reset, bumpless start, limits, allocation-free
//! ticks and commands — driven by a test robot link.

use reblend_ipc::{ControllerState, EnvUpdate, FaultCause, FaultCode};
use reblend_lwr::limits::JointLimits;
use reblend_maths::blend::WeightFilter;
use reblend_maths::metric::Metric;
use reblend_rt::{Controller, ControllerParams, EnvSource, LinkError, PreparedPolicy, RobotLink, RtCommand};
use reblend_sim::tasks::reach_standin;

/// A robot that tracks its setpoint exactly and can be made to fail, or to leave command
/// mode (FRI monitor mode: it holds its own pose, which the controller mirrors).
struct TestRobot {
    q: [f64; 7],
    lost: bool,
    monitor: bool,
    sent: Vec<[f64; 7]>,
    record: bool,
}

impl RobotLink for TestRobot {
    fn dofs(&self) -> usize {
        7
    }
    fn try_measure(&mut self, q: &mut [f64]) -> Result<(), LinkError> {
        if self.lost {
            return Err(LinkError::Lost);
        }
        q.copy_from_slice(&self.q);
        Ok(())
    }
    fn try_send(&mut self, s: &[f64], _now: u64) -> Result<(), LinkError> {
        if self.lost {
            return Err(LinkError::Lost);
        }
        if !self.monitor {
            self.q.copy_from_slice(s);
        }
        if self.record {
            self.sent.push(s.try_into().unwrap());
        }
        Ok(())
    }
    fn is_commanding(&self) -> bool {
        !self.monitor
    }
}

/// A queue of updates (preallocated).
struct Updates {
    queue: Vec<EnvUpdate>,
}
impl EnvSource for Updates {
    fn try_next(&mut self) -> Option<EnvUpdate> {
        self.queue.pop()
    }
}

fn limits() -> JointLimits {
    let mut l = JointLimits::lwr4(300f64.to_radians());
    for a in &mut l.acc_max[..7] {
        *a = 300f64.to_radians();
    }
    l
}

fn setup(home: [f64; 7]) -> (Controller, TestRobot, Updates) {
    let mut c = crate::standin_controller(limits());
    let mut robot = TestRobot { q: home, lost: false, monitor: false, sent: Vec::with_capacity(100_000), record: true };
    let mut env = Updates { queue: Vec::with_capacity(64) };
    c.tick(1e-3, 0, &mut env, &mut robot);
    (c, robot, env)
}

/// Ticks until Done (the blend settled at its goal), at most 30 s.
fn run_to_done(c: &mut Controller, robot: &mut TestRobot, env: &mut Updates) -> u64 {
    for k in 0..30_000 {
        c.tick(1e-3, k, env, robot);
        if c.state() == ControllerState::Done {
            return k + 1;
        }
    }
    panic!("not Done after 30 s: {:?}", c.state());
}

fn max_step(sent: &[[f64; 7]]) -> f64 {
    sent.windows(2).flat_map(|w| (0..7).map(move |j| (w[1][j] - w[0][j]).abs())).fold(0.0, f64::max)
}

#[allow(clippy::needless_range_loop)] // j indexes three setpoints and three limit arrays in parallel
fn check_limits(sent: &[[f64; 7]]) {
    let l = limits();
    for w in sent.windows(3) {
        for j in 0..7 {
            let (v1, v2) = ((w[1][j] - w[0][j]) / 1e-3, (w[2][j] - w[1][j]) / 1e-3);
            assert!(w[2][j].is_finite());
            assert!(v2.abs() <= l.vel_max[j] + 1e-9, "joint {j}: {v2} rad/s");
            assert!((v2 - v1).abs() <= l.acc_max[j] * 1e-3 + 1e-9, "joint {j}: {} rad/s²", (v2 - v1) / 1e-3);
            assert!(w[2][j] >= l.pos_min[j] - 1e-12 && w[2][j] <= l.pos_max[j] + 1e-12);
        }
    }
}

#[test]
fn start_is_bumpless_from_a_pose_far_from_the_blend_start() {
    let home: [f64; 7] = std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians() + 0.3);
    let (mut c, mut robot, mut env) = setup(home);
    env.queue.push(EnvUpdate::new(0, 1, &[0.8, 0.6]));
    c.tick(1e-3, 1, &mut env, &mut robot);
    robot.sent.clear();
    assert_eq!(c.command(RtCommand::Start).0, Ok("running"));
    let ticks = run_to_done(&mut c, &mut robot, &mut env);
    println!("Done after {ticks} ticks");
    let first = robot.sent[0];
    for j in 0..7 {
        assert!((first[j] - home[j]).abs() < 1e-5, "first setpoint jumped on joint {j}: {} vs {}", first[j], home[j]);
    }
    check_limits(&robot.sent);
    println!("largest per-tick change over a start 0.3 rad off the blend: {:.2e} rad", max_step(&robot.sent));
}

#[test]
fn link_loss_faults_and_holds_without_a_jump_and_reset_resumes_from_the_measured_pose() {
    let (mut c, mut robot, mut env) = setup(std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians()));
    env.queue.push(EnvUpdate::new(0, 1, &[0.9, 0.55]));
    c.tick(1e-3, 1, &mut env, &mut robot);
    c.command(RtCommand::Start).0.unwrap();
    for k in 0..1500 {
        c.tick(1e-3, k, &mut env, &mut robot);
    }
    let before = robot.q;
    robot.lost = true;
    let report = c.tick(1e-3, 0, &mut env, &mut robot);
    assert_eq!(c.state(), ControllerState::Fault);
    assert_eq!(c.telemetry().faults, 1);
    // The cause: which check, and the tick (the 1503rd: one in setup, one before the start).
    let cause = FaultCause::new(FaultCode::RobotLost, None, 1503);
    assert_eq!((report.faulted, report.cause), (true, Some(cause)));
    assert_eq!(c.telemetry().last_fault, cause);
    assert_eq!(cause.describe(), "robot link lost: no measurement within robot.timeout (tick 1503)");
    // While lost, the command stays the last one sent (the brake advances one step per
    // measurement): no jump from the last good one.
    for k in 0..500 {
        c.tick(1e-3, k, &mut env, &mut robot);
        assert_eq!(c.state(), ControllerState::Fault);
    }
    for (j, (s, b)) in c.setpoint().iter().zip(&before).enumerate() {
        assert!((s - b).abs() < 0.05, "held setpoint drifted on joint {j}");
    }
    assert_eq!(c.command(RtCommand::Start).0, Err(reblend_rt::Refusal::InFault));
    // The robot comes back somewhere else (moved by hand in monitor mode), then grants command
    // mode again: reset holds *that* pose.
    robot.lost = false;
    robot.monitor = true;
    robot.q[0] += 0.2;
    let measured = robot.q;
    c.tick(1e-3, 0, &mut env, &mut robot); // measures, mirrors
    robot.monitor = false;
    c.tick(1e-3, 0, &mut env, &mut robot);
    robot.sent.clear();
    assert!(c.command(RtCommand::Reset).0.is_ok());
    c.tick(1e-3, 0, &mut env, &mut robot);
    assert_eq!(c.state(), ControllerState::Ready);
    for (j, (s, m)) in robot.sent[0].iter().zip(&measured).enumerate() {
        assert!((s - m).abs() < 1e-9, "reset replayed an old setpoint on joint {j}");
    }
    c.command(RtCommand::Start).0.unwrap();
    let ticks = run_to_done(&mut c, &mut robot, &mut env);
    println!("Done after {ticks} ticks");
    check_limits(&robot.sent);
    assert_eq!(c.telemetry().last_fault, cause, "the last fault's cause stays until the next fault");
}

#[test]
fn a_non_finite_measurement_faults_naming_the_joint() {
    let (mut c, mut robot, mut env) = setup(std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians()));
    env.queue.push(EnvUpdate::new(0, 1, &[0.9, 0.55]));
    c.tick(1e-3, 1, &mut env, &mut robot);
    c.command(RtCommand::Start).0.unwrap();
    c.tick(1e-3, 2, &mut env, &mut robot);
    robot.q[4] = f64::NAN;
    let report = c.tick(1e-3, 3, &mut env, &mut robot);
    assert_eq!(c.state(), ControllerState::Fault);
    let cause = report.cause.expect("a cause");
    assert_eq!((cause.code, cause.index, cause.tick), (FaultCode::NonFiniteMeasurement as u32, 4, 4));
    assert!(cause.describe().contains("joint 4"), "{}", cause.describe());
}

#[test]
fn stop_decelerates_to_a_hold_within_the_limits() {
    let (mut c, mut robot, mut env) = setup(std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians()));
    env.queue.push(EnvUpdate::new(0, 1, &[1.0, 0.7]));
    c.tick(1e-3, 1, &mut env, &mut robot);
    c.command(RtCommand::Start).0.unwrap();
    for k in 0..1800 {
        c.tick(1e-3, k, &mut env, &mut robot);
    }
    assert!(c.command(RtCommand::Stop).0.is_ok());
    let mut k = 0;
    while c.state() == ControllerState::Stopping {
        c.tick(1e-3, k, &mut env, &mut robot);
        k += 1;
        assert!(k < 5000, "never came to rest");
    }
    assert_eq!(c.state(), ControllerState::Ready);
    let n = robot.sent.len();
    assert!(max_step(&robot.sent[n - 2..]) < 1e-12, "not at rest");
    check_limits(&robot.sent);
}

#[test]
fn ticks_and_commands_do_not_allocate() {
    let (mut c, mut robot, mut env) = setup(std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians()));
    robot.record = false;
    let metric = Box::new(Metric::from_m_rows(&[vec![0.3, 0.0], vec![0.0, 0.2]]).unwrap());
    let mut metric = Some(metric);
    let mut garbage = Vec::with_capacity(4);
    let n = reblend_rt::alloc::count_in(|| {
        for k in 0..10_000u64 {
            if k % 100 == 0 {
                let x = 0.6 + 0.4 * ((k / 100) % 5) as f64 / 4.0;
                env.queue.push(EnvUpdate::new(k, k, &[x, 0.6]));
                env.queue.push(EnvUpdate::new(k, k, &[f64::NAN, 0.6]));
            }
            let cmd = match k % 1000 {
                10 => Some(RtCommand::Start),
                500 => Some(RtCommand::SetAlphaS(0.8)),
                700 => Some(RtCommand::Stop),
                850 => Some(RtCommand::Home),
                900 => Some(RtCommand::Status),
                950 => metric.take().map(RtCommand::SetMetric),
                _ => None,
            };
            if let Some(cmd) = cmd {
                let (_r, g) = c.command(cmd);
                if let Some(g) = g {
                    garbage.push(g); // capacity reserved: no allocation
                }
            }
            if k == 5000 {
                robot.lost = true;
            }
            if k == 5100 {
                robot.lost = false;
                let _ = c.command(RtCommand::Reset);
            }
            c.tick(1e-3, k, &mut env, &mut robot);
        }
    });
    drop(garbage);
    let t = c.telemetry();
    assert_eq!(t.env_received, t.env_applied + t.env_rejected + t.env_superseded);
    assert!(t.faults >= 1 && t.env_rejected >= 100);
    assert_eq!(n, 0, "{n} allocations in 10,000 ticks with commands, a fault and a reset");
}

/// Fault scenario 8 (RELIABILITY.md): adversarial environment states every tick — jumps
/// across the whole state space, values at and beyond the bounds, NaN and ±inf mixed in —
/// while running. Every setpoint the robot receives stays finite and within the position,
/// velocity and acceleration limits; bad updates are rejected and counted, none lost.
#[test]
fn adversarial_states_every_tick_keep_every_setpoint_within_the_limits() {
    let home: [f64; 7] = std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians());
    let (mut c, mut robot, mut env) = setup(home);
    env.queue.push(EnvUpdate::new(0, 1, &[0.8, 0.6]));
    c.tick(1e-3, 1, &mut env, &mut robot);
    assert_eq!(c.command(RtCommand::Start).0, Ok("running"));
    robot.sent.clear();
    let mut rng = reblend_maths::rng::Rng::new(7);
    let specials = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, f64::MAX, -f64::MAX, 0.0, -0.0, 1e-308];
    let (mut sent, mut runs) = (1u64, 0); // the first update, before the start
    for k in 0..20_000u64 {
        // 1–3 updates per tick, each of one adversarial kind.
        for _ in 0..1 + (rng.uniform() * 3.0) as usize {
            let mut q = [0.0f64; 2];
            for v in &mut q {
                *v = match (rng.uniform() * 5.0) as u32 {
                    0 => specials[(rng.uniform() * specials.len() as f64) as usize % specials.len()],
                    1 => rng.uniform() * 4.0 - 2.0, // across and beyond the state bounds
                    2 => 0.5 + rng.uniform() * 0.6,
                    3 => (rng.uniform() - 0.5) * 1e6,
                    _ => 0.7 + 0.3 * (rng.uniform() - 0.5),
                };
            }
            env.queue.insert(0, EnvUpdate::new(k, k + 2, &q));
            sent += 1;
        }
        c.tick(1e-3, k + 2, &mut env, &mut robot);
        if c.state() == ControllerState::Done {
            // Run again: restarts happen under the same storm.
            runs += 1;
            assert!(c.command(RtCommand::Start).0.is_ok(), "restart after done");
        }
        assert!(c.state() != ControllerState::Fault, "bad env input must be rejected, never fault the robot");
    }
    check_limits(&robot.sent);
    let t = c.telemetry();
    assert_eq!(t.env_received, sent, "every update reached the controller");
    assert_eq!(t.env_received, t.env_applied + t.env_rejected + t.env_superseded);
    assert!(t.env_rejected > 1000 && t.env_applied > 1000, "{} rejected, {} applied", t.env_rejected, t.env_applied);
    println!(
        "adversarial q: {} ticks, {runs} restarts, {sent} updates = {} applied + {} rejected + {} superseded; largest per-tick change {:.2e} rad",
        robot.sent.len(),
        t.env_applied,
        t.env_rejected,
        t.env_superseded,
        max_step(&robot.sent)
    );
}

/// Telemetry shows the glide: the strongest entries by weight or target, each with the
/// weight it has now and the one it goes to (`reblend status`, `monitor`, the Python client).
#[test]
fn telemetry_shows_the_weights_now_and_their_targets_during_a_glide() {
    let (mut c, mut robot, mut env) = setup(std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians()));
    let (q1, q2) = ([0.65, 0.52], [0.95, 0.68]);
    env.queue.push(EnvUpdate::new(0, 1, &q1));
    c.tick(1e-3, 1, &mut env, &mut robot);
    c.command(RtCommand::Start).0.unwrap();
    for k in 0..1000 {
        c.tick(1e-3, k, &mut env, &mut robot);
    }
    // The entry q2 weights most, from an offline policy of the same model.
    let mut offline = crate::standin_model().policy(None, WeightFilter::First).unwrap();
    offline.restart(&q2).unwrap();
    let targets = offline.target_weights().to_vec();
    let best = (0..targets.len()).max_by(|&a, &b| targets[a].total_cmp(&targets[b])).unwrap();
    env.queue.push(EnvUpdate::new(1, 2, &q2));
    c.tick(1e-3, 1001, &mut env, &mut robot);
    c.tick(1e-3, 1002, &mut env, &mut robot);
    let t = *c.telemetry();
    let slot = t.top_index.iter().position(|&i| i as usize == best).expect("the entry the glide goes to is shown");
    assert!((t.top_target[slot] - targets[best]).abs() < 1e-12, "its target weight");
    assert!(
        t.top_weight[slot] < 0.5 * t.top_target[slot],
        "still gliding: {} → {}",
        t.top_weight[slot],
        t.top_target[slot]
    );
    assert!(t.top_weight.iter().zip(&t.top_target).any(|(w, g)| w > g), "an entry the glide leaves is shown too");
    let gap = (t.top_target[slot] - t.top_weight[slot]).abs();
    for k in 0..1500 {
        c.tick(1e-3, 1003 + k, &mut env, &mut robot);
    }
    let later = *c.telemetry();
    assert_eq!(later.state, ControllerState::Running as u32);
    let slot = later.top_index.iter().position(|&i| i as usize == best).expect("still shown");
    let closer = (later.top_target[slot] - later.top_weight[slot]).abs();
    assert!(closer < 0.5 * gap, "the gap shrinks as the weights glide: {gap} → {closer}");
}

/// `home` (#14): from the end of a movement back to the blend's start pose, a minimum-jerk
/// move that never needs the limiter; Ready on arrival, so the next start begins where the
/// demonstrations did (no start fade to speak of); refused where it makes no sense.
#[test]
#[allow(clippy::needless_range_loop)] // j indexes the measured, the sent and the home poses in parallel
fn home_returns_to_the_start_pose_within_the_limits_and_the_next_start_is_from_there() {
    let home = reach_standin::HOME_DEG.map(f64::to_radians);
    let (mut c, mut robot, mut env) = setup(home);
    assert_eq!(c.command(RtCommand::Home).0, Err(reblend_rt::Refusal::NoEnvState));
    env.queue.push(EnvUpdate::new(0, 1, &[1.0, 0.7]));
    c.tick(1e-3, 1, &mut env, &mut robot);
    assert_eq!(c.command(RtCommand::Start).0, Ok("running"));
    assert_eq!(c.command(RtCommand::Home).0, Err(reblend_rt::Refusal::RunningStopFirst));
    run_to_done(&mut c, &mut robot, &mut env);
    let end = robot.q;
    let away = end.iter().zip(&home).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(away > 0.1, "the movement should end far from home: {away} rad");
    robot.sent.clear();
    let limited = c.telemetry().limited_ticks;
    assert_eq!(c.command(RtCommand::Home).0, Ok("homing"));
    assert_eq!(c.state(), ControllerState::Homing);
    // The reply's telemetry (and a status read before the next tick) shows the new state,
    // never the Done the command just left: a client waiting for Ready must not see it.
    assert_eq!(c.telemetry().state, ControllerState::Homing as u32);
    assert!(c.command(RtCommand::Status).1.is_none());
    assert_eq!(c.telemetry().state, ControllerState::Homing as u32);
    assert_eq!(c.command(RtCommand::Start).0, Err(reblend_rt::Refusal::Homing));
    let mut ticks = 0;
    while c.state() == ControllerState::Homing {
        c.tick(1e-3, 100_000 + ticks, &mut env, &mut robot);
        ticks += 1;
        assert!(ticks < 30_000, "homing did not end");
    }
    assert_eq!(c.state(), ControllerState::Ready);
    println!("homing {away:.3} rad took {ticks} ticks");
    for j in 0..7 {
        assert!((robot.q[j] - home[j]).abs() < 1e-9, "joint {j} at {} instead of {}", robot.q[j], home[j]);
    }
    assert_eq!(c.telemetry().limited_ticks, limited, "homing needed the limiter");
    check_limits(&robot.sent);
    let first = robot.sent[0];
    for j in 0..7 {
        assert!((first[j] - end[j]).abs() < 1e-4, "homing jumped on joint {j}");
    }
    // The next start: from home, where the blend starts, so its setpoints begin there.
    robot.sent.clear();
    assert_eq!(c.command(RtCommand::Start).0, Ok("running"));
    c.tick(1e-3, 200_000, &mut env, &mut robot);
    for j in 0..7 {
        assert!((robot.sent[0][j] - home[j]).abs() < 1e-5);
    }
    // Stop while homing decelerates to a hold.
    run_to_done(&mut c, &mut robot, &mut env);
    assert_eq!(c.command(RtCommand::Home).0, Ok("homing"));
    for k in 0..200 {
        c.tick(1e-3, 300_000 + k, &mut env, &mut robot);
    }
    assert_eq!(c.command(RtCommand::Stop).0, Ok("stopping: decelerating to a hold"));
    while c.state() == ControllerState::Stopping {
        c.tick(1e-3, 400_000, &mut env, &mut robot);
    }
    assert_eq!(c.state(), ControllerState::Ready);
}

#[test]
fn home_duration_peaks_at_the_home_margin_of_the_limits() {
    use reblend_rt::controller::{HOME_MARGIN, home_duration};
    let l = limits();
    let mut delta = [0.0; 7];
    delta[1] = 1.0;
    let t = home_duration(&l, &delta);
    // Peak velocity 15/8 Δ/T and acceleration 10/√3 Δ/T²: neither above the margin, one at it.
    let (v, a) = (1.875 / t, 10.0 / 3f64.sqrt() / (t * t));
    assert!(v <= HOME_MARGIN * l.vel_max[1] + 1e-12 && a <= HOME_MARGIN * l.acc_max[1] + 1e-12);
    assert!(
        (v - HOME_MARGIN * l.vel_max[1]).abs() < 1e-9 || (a - HOME_MARGIN * l.acc_max[1]).abs() < 1e-9,
        "v {v}, a {a}"
    );
    assert_eq!(home_duration(&l, &[0.0; 7]), 0.1);
}

/// A model of another state dimension makes the q in use meaningless: it is forgotten, so
/// status shows none (it showed the old q) and a start asks for a new one; a model of the
/// same dimension keeps it.
#[test]
fn a_model_of_another_state_dimension_forgets_the_q_and_status_shows_none() {
    let (mut c, mut robot, mut env) = setup(std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians()));
    env.queue.push(EnvUpdate::new(0, 1, &[0.8, 0.6]));
    c.tick(1e-3, 1, &mut env, &mut robot);
    assert_eq!((c.telemetry().q_dim, &c.telemetry().q[..2]), (2, &[0.8, 0.6][..]));
    let same = PreparedPolicy::from_model(&reach_standin::model().unwrap(), WeightFilter::First).unwrap();
    assert!(c.command(RtCommand::Swap(Box::new(same))).0.is_ok());
    c.tick(1e-3, 2, &mut env, &mut robot);
    assert_eq!(c.telemetry().q_dim, 2, "same dimension: the q stays");
    let m3 = reblend_maths::model::Model::new(reblend_sim::tasks::generated::database(5, 7, 10, 3, 1).unwrap(), None);
    let other = PreparedPolicy::from_model(&m3, WeightFilter::First).unwrap();
    assert!(c.command(RtCommand::Swap(Box::new(other))).0.is_ok());
    c.tick(1e-3, 3, &mut env, &mut robot);
    assert_eq!(c.telemetry().q_dim, 0);
    assert_eq!(c.command(RtCommand::Start).0, Err(reblend_rt::Refusal::NoEnvState));
}

/// A robot whose joints track the command through a critically damped 20 Hz loop (as
/// lwr-sim's do): in motion the measured pose lags the command by about 16 ms of travel.
struct LaggingRobot {
    q: [f64; 7],
    dq: [f64; 7],
    cmd: [f64; 7],
    nan_at: Option<u64>,
    stalled: bool,
    /// Sends to fail with an I/O error (the measurement still arrives).
    failing_sends: u32,
    measurements: u64,
    sent: Vec<[f64; 7]>,
}

impl LaggingRobot {
    fn step(&mut self, dt: f64) {
        let w = std::f64::consts::TAU * 20.0;
        for j in 0..7 {
            let a = w * w * (self.cmd[j] - self.q[j]) - 2.0 * w * self.dq[j];
            self.dq[j] += a * dt;
            self.q[j] += self.dq[j] * dt;
        }
    }
}

impl RobotLink for LaggingRobot {
    fn dofs(&self) -> usize {
        7
    }
    fn try_measure(&mut self, q: &mut [f64]) -> Result<(), LinkError> {
        if self.stalled {
            return Err(LinkError::Lost);
        }
        self.measurements += 1;
        q.copy_from_slice(&self.q);
        if self.nan_at == Some(self.measurements) {
            q[2] = f64::NAN;
        }
        Ok(())
    }
    fn try_send(&mut self, s: &[f64], _now: u64) -> Result<(), LinkError> {
        if self.stalled {
            return Err(LinkError::Lost);
        }
        if self.failing_sends > 0 {
            self.failing_sends -= 1;
            return Err(LinkError::Io);
        }
        self.cmd.copy_from_slice(s);
        self.sent.push(self.cmd);
        Ok(())
    }
}

/// The reaching stand-in 2.8 s into its movement on a [`LaggingRobot`], where the robot lags
/// its command most (4.5 mrad).
fn lagging_in_motion() -> (Controller, LaggingRobot, Updates) {
    let home = std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians());
    let (mut c, _, mut env) = setup(home);
    let mut robot = LaggingRobot {
        q: home,
        dq: [0.0; 7],
        cmd: home,
        nan_at: None,
        stalled: false,
        failing_sends: 0,
        measurements: 0,
        sent: Vec::with_capacity(20_000),
    };
    env.queue.push(EnvUpdate::new(0, 1, &[0.8, 0.6]));
    for k in 0..20 {
        c.tick(1e-3, k, &mut env, &mut robot);
        robot.step(1e-3);
    }
    c.command(RtCommand::Start).0.unwrap();
    for k in 0..2800 {
        c.tick(1e-3, k, &mut env, &mut robot);
        robot.step(1e-3);
    }
    assert_eq!(c.state(), ControllerState::Running);
    let lag = (0..7).map(|j| (robot.cmd[j] - robot.q[j]).abs()).fold(0.0, f64::max);
    assert!(lag > 3e-3, "the robot lags its command by {lag} rad: the test needs a visible lag");
    (c, robot, env)
}

/// A fault in mid-motion while the robot still executes commands (here a non-finite
/// measurement; a failed send or a non-finite blend alike) brakes the command it was
/// tracking at the acceleration limit; a reset holds where the brake ends, and a homing
/// starts from there. It used to command the measured pose at once: a step back by the
/// robot's tracking lag, which lwr-sim answers by dropping to monitor mode for breaking its
/// limits.
#[test]
fn a_fault_in_motion_brakes_the_tracked_command_instead_of_jumping_to_the_lagging_measurement() {
    let (mut c, mut robot, mut env) = lagging_in_motion();
    let from = robot.sent.len() - 2;
    robot.nan_at = Some(robot.measurements + 1);
    let limited = c.telemetry().limited_ticks;
    for k in 0..12 {
        c.tick(1e-3, k, &mut env, &mut robot);
        robot.step(1e-3);
        assert_eq!(c.state(), ControllerState::Fault);
    }
    // An operator (or a retrying client) resets and homes at once, mid-brake: the homing
    // path starts where the brake ends (from a moving command the limiter chased a
    // rest-to-rest path for seconds: 2614 limited ticks in the pouring demo's retry).
    assert_eq!(c.command(RtCommand::Reset).0, Ok("ready, holding the commanded pose"));
    c.tick(1e-3, 12, &mut env, &mut robot);
    robot.step(1e-3);
    assert_eq!(c.command(RtCommand::Home).0, Ok("homing: braking to a hold first"));
    for k in 0..20_000 {
        c.tick(1e-3, k, &mut env, &mut robot);
        robot.step(1e-3);
        if c.state() == ControllerState::Ready {
            break;
        }
    }
    assert_eq!(c.state(), ControllerState::Ready, "homed");
    assert_eq!(c.telemetry().last_fault.code, FaultCode::NonFiniteMeasurement as u32);
    assert_eq!(c.telemetry().limited_ticks, limited, "the limiter never acted");
    // Within the limits through the fault, the brake, the reset and the homing.
    check_limits(&robot.sent[from..]);
}

/// A robot that stalls in command mode (lwr-sim stopped by a signal: its clock stops too)
/// faults the link; when it resumes, the brake starts from the command it last received,
/// not from one the controller braked on while nothing reached the robot.
#[test]
fn a_robot_that_stalls_in_motion_resumes_from_the_command_it_last_received() {
    let (mut c, mut robot, mut env) = lagging_in_motion();
    let from = robot.sent.len() - 2;
    robot.stalled = true;
    for k in 0..200 {
        c.tick(1e-3, k, &mut env, &mut robot); // no robot time passes
    }
    assert_eq!(c.state(), ControllerState::Fault);
    assert_eq!(c.telemetry().last_fault.code, FaultCode::RobotLost as u32);
    robot.stalled = false;
    for k in 0..2000 {
        c.tick(1e-3, k, &mut env, &mut robot);
        robot.step(1e-3);
    }
    check_limits(&robot.sent[from..]);
    // The brake resumed and ended: holding, still in Fault.
    assert_eq!(c.state(), ControllerState::Fault);
    let last = &robot.sent[robot.sent.len() - 2..];
    assert!((0..7).all(|j| last[1][j] == last[0][j]), "still moving after the brake");
}

/// A send that fails in mid-motion (an I/O error; the measurement arrived) faults, and the
/// brake starts from the command the robot last received: the step the failed send carried
/// never reached it. Braking on from that step sent the robot, at its next command, two
/// steps at once (far past the acceleration limit).
#[test]
fn a_failed_send_in_motion_brakes_from_the_command_the_robot_received() {
    let (mut c, mut robot, mut env) = lagging_in_motion();
    let from = robot.sent.len() - 2;
    robot.failing_sends = 1;
    let limited = c.telemetry().limited_ticks;
    c.tick(1e-3, 0, &mut env, &mut robot);
    robot.step(1e-3);
    assert_eq!(c.state(), ControllerState::Fault);
    assert_eq!(c.telemetry().last_fault.code, FaultCode::LinkIo as u32);
    assert_eq!(robot.failing_sends, 0, "the send failed");
    // The command and what the daemon reports as sent are what the robot received.
    assert_eq!(c.setpoint(), &robot.cmd[..]);
    assert_eq!(c.telemetry().setpoint[..7], robot.cmd[..]);
    // A second send fails mid-brake: undone as well.
    for k in 1..10 {
        c.tick(1e-3, k, &mut env, &mut robot);
        robot.step(1e-3);
    }
    robot.failing_sends = 1;
    c.tick(1e-3, 10, &mut env, &mut robot);
    robot.step(1e-3);
    assert_eq!(c.setpoint(), &robot.cmd[..]);
    for k in 11..2000 {
        c.tick(1e-3, k, &mut env, &mut robot);
        robot.step(1e-3);
    }
    check_limits(&robot.sent[from..]);
    assert_eq!(c.telemetry().limited_ticks, limited, "the limiter never acted");
    let last = &robot.sent[robot.sent.len() - 2..];
    assert!((0..7).all(|j| last[1][j] == last[0][j]), "still moving after the brake");
}

/// A robot measured outside the configured position limits (a narrower `limits.position_deg`
/// than where the arm stands) is held where it is, with no model and with one: the hold
/// used to clamp the command into the limits, a step of the whole excess in one cycle
/// (5° in the hostile test; lwr-sim dropped to monitor mode for it at every grant). A
/// homing then brings it inside within the velocity and acceleration limits.
#[test]
#[allow(clippy::needless_range_loop)] // j indexes three setpoints and the limit arrays in parallel
fn a_robot_outside_the_position_limits_is_held_where_it_stands_and_homed_inside_smoothly() {
    let l = limits();
    let mut outside: [f64; 7] = std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians());
    outside[1] = l.pos_max[1] + 5f64.to_radians();
    // No model: the idle daemon's hold.
    let mut c = Controller::new(7, ControllerParams { limits: l, start_blend: 1.0, filter: WeightFilter::First });
    let mut robot =
        TestRobot { q: outside, lost: false, monitor: false, sent: Vec::with_capacity(100_000), record: true };
    let mut env = Updates { queue: Vec::with_capacity(64) };
    for k in 0..50 {
        c.tick(1e-3, k, &mut env, &mut robot);
    }
    assert_eq!(c.state(), ControllerState::Idle);
    assert!(robot.sent.iter().all(|s| *s == outside), "the hold moved the robot: {:?}", robot.sent.last());
    // With a model: held too, then homed inside without a step past the limits.
    let (mut c, mut robot, mut env) = setup(outside);
    for k in 0..50 {
        c.tick(1e-3, k, &mut env, &mut robot);
    }
    assert!(robot.sent.iter().all(|s| *s == outside), "the hold moved the robot: {:?}", robot.sent.last());
    // The status says which joint stands outside (bit 1: joint 1).
    assert_eq!(c.telemetry().outside_limits, 1 << 1);
    env.queue.push(EnvUpdate::new(0, 1, &[0.8, 0.6]));
    c.tick(1e-3, 50, &mut env, &mut robot);
    assert!(c.command(RtCommand::Home).0.is_ok());
    for k in 0..20_000 {
        c.tick(1e-3, k, &mut env, &mut robot);
        if c.state() == ControllerState::Ready {
            break;
        }
    }
    assert_eq!(c.state(), ControllerState::Ready, "homed");
    assert_eq!(c.telemetry().outside_limits, 0, "inside after the homing");
    let last = robot.sent.last().unwrap();
    assert!(last[1] <= l.pos_max[1], "joint 1 ends at {} rad, past {}", last[1], l.pos_max[1]);
    // Within the velocity and acceleration limits all the way, never further out.
    for w in robot.sent.windows(3) {
        for j in 0..7 {
            let (v1, v2) = ((w[1][j] - w[0][j]) / 1e-3, (w[2][j] - w[1][j]) / 1e-3);
            assert!(v2.abs() <= l.vel_max[j] + 1e-9, "joint {j}: {v2} rad/s");
            assert!((v2 - v1).abs() <= l.acc_max[j] * 1e-3 + 1e-9, "joint {j}: {} rad/s²", (v2 - v1) / 1e-3);
        }
        assert!(w[2][1] <= outside[1]);
    }
    let inside = robot.sent.iter().position(|s| s[1] <= l.pos_max[1]).unwrap();
    check_limits(&robot.sent[inside..]);
}
