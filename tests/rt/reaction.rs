//! Reactions within the joint limits (#17): with the daemon's default blend settings (the
//! second-order filter, `α_s` derived at load from the model's trajectories and the
//! robot's limits), no sequence of environment updates — random walks and jumps across the
//! whole state space, streamed at 10 Hz, 100 Hz and 1 kHz — makes the joint limiter step
//! in; and the hard switch does. Driven through `rt::Controller` with a robot that tracks
//! its setpoint exactly, on the reaching model and a pouring-sized 12 × 7 × 74 model.

use reblend_config::daemon::Config;
use reblend_ipc::{ControllerState, EnvUpdate};
use reblend_maths::blend::{BlendParams, WeightFilter};
use reblend_maths::learn::init::{InitMethod, initial_metric};
use reblend_maths::model::Model;
use reblend_maths::rng::Rng;
use reblend_rt::{Controller, ControllerParams, EnvSource, LinkError, PreparedPolicy, RobotLink, RtCommand};
use reblend_sim::tasks::{generated, reach};

/// Tracks its setpoint exactly and measures what a limit check needs, tick by tick.
struct Tracker {
    q: [f64; 7],
    v: [f64; 7],
    ticks: u64,
    /// Largest |v|/v_max and |a|/a_max over the run.
    v_ratio: f64,
    a_ratio: f64,
    vel_max: [f64; 7],
    acc_max: [f64; 7],
}

impl RobotLink for Tracker {
    fn dofs(&self) -> usize {
        7
    }
    fn try_measure(&mut self, q: &mut [f64]) -> Result<(), LinkError> {
        q.copy_from_slice(&self.q);
        Ok(())
    }
    #[allow(clippy::needless_range_loop)] // j indexes the setpoint, the state and two limit arrays
    fn try_send(&mut self, s: &[f64], _now: u64) -> Result<(), LinkError> {
        for j in 0..7 {
            let v = (s[j] - self.q[j]) / 1e-3;
            if self.ticks > 1 {
                self.v_ratio = self.v_ratio.max(v.abs() / self.vel_max[j]);
                self.a_ratio = self.a_ratio.max(((v - self.v[j]) / 1e-3).abs() / self.acc_max[j]);
            }
            self.v[j] = v;
            self.q[j] = s[j];
        }
        self.ticks += 1;
        Ok(())
    }
}

struct One(Option<EnvUpdate>);
impl EnvSource for One {
    fn try_next(&mut self) -> Option<EnvUpdate> {
        self.0.take()
    }
}

#[derive(Debug, Clone, Copy)]
enum Walk {
    /// Gaussian steps of 3 % of the state range per update, reflected at the bounds.
    Random,
    /// A fresh uniform state in the whole bounds at every update.
    Jumps,
}

struct Outcome {
    limited: u64,
    v_ratio: f64,
    a_ratio: f64,
    updates: u64,
    state: ControllerState,
}

/// Runs `model` at 1 kHz for `seconds` from the start at a random state, with `q` updated
/// `rate_hz` times a second, the daemon's default configuration otherwise.
fn run(model: &Model, params: BlendParams, rate_hz: u64, walk: Walk, seed: u64, seconds: f64) -> Outcome {
    let cfg = Config::defaults().unwrap();
    let prepared = PreparedPolicy::with_params(model, params).unwrap();
    let mut c = Controller::new(
        7,
        ControllerParams { limits: cfg.limits, start_blend: cfg.start_blend.as_secs_f64(), filter: params.filter },
    );
    let y0 = model.db.entries()[0].dmp.y0();
    let mut robot = Tracker {
        q: std::array::from_fn(|j| y0[j]),
        v: [0.0; 7],
        ticks: 0,
        v_ratio: 0.0,
        a_ratio: 0.0,
        vel_max: std::array::from_fn(|j| cfg.limits.vel_max[j]),
        acc_max: std::array::from_fn(|j| cfg.limits.acc_max[j]),
    };
    let (lo, hi) = (model.q_bounds.lo.clone(), model.q_bounds.hi.clone());
    let mut rng = Rng::new(seed);
    let mut q: Vec<f64> = lo.iter().zip(&hi).map(|(l, h)| rng.range(*l, *h)).collect();
    let mut env = One(Some(EnvUpdate::new(0, 0, &q)));
    assert!(c.command(RtCommand::Swap(Box::new(prepared))).0.is_ok());
    c.tick(1e-3, 0, &mut env, &mut robot);
    assert_eq!(c.command(RtCommand::Start).0, Ok("running"));
    let every = 1000 / rate_hz;
    let ticks = (seconds * 1000.0) as u64;
    let mut updates = 1;
    for k in 1..=ticks {
        if k % every == 0 {
            for n in 0..q.len() {
                let range = hi[n] - lo[n];
                q[n] = match walk {
                    Walk::Random => {
                        let mut x = q[n] + 0.03 * range * rng.normal();
                        if x < lo[n] {
                            x = 2.0 * lo[n] - x;
                        }
                        if x > hi[n] {
                            x = 2.0 * hi[n] - x;
                        }
                        x.clamp(lo[n], hi[n])
                    }
                    Walk::Jumps => rng.range(lo[n], hi[n]),
                };
            }
            env.0 = Some(EnvUpdate::new(k, k, &q));
            updates += 1;
        }
        c.tick(1e-3, k, &mut env, &mut robot);
    }
    Outcome {
        limited: c.telemetry().limited_ticks,
        v_ratio: robot.v_ratio,
        a_ratio: robot.a_ratio,
        updates,
        state: c.state(),
    }
}

fn reaching_model() -> Model {
    let demos: Vec<(Vec<f64>, _)> =
        reach::demo_states().iter().map(|q| (q.to_vec(), reach::demonstration(q).unwrap())).collect();
    let mut m = Model::new(reblend_maths::db::TrajectoryDb::fit(&demos, 30).unwrap(), Some("reach".into()));
    m.metric = initial_metric(&m.db, InitMethod::Mds, 1001).unwrap();
    // Sharper than the demo's (1 / m(0.1 m)²): the weights swing harder per update.
    m.alpha_m = 4.0 / m.metric.dist_sq(&[0.1, 0.0], &[0.0, 0.0]);
    m
}

/// The daemon's default blend parameters for `model` (what `reblendd` loads it with).
fn defaults(model: &Model) -> BlendParams {
    let cfg = Config::defaults().unwrap();
    let bounds = model.policy(None, cfg.filter).unwrap().glide_bounds();
    let (alpha_s, how) = cfg.alpha_s_for(model, &bounds);
    println!("  {how}");
    assert!(how.contains("auto"), "the default is the derived α_s: {how}");
    BlendParams { alpha_s, ..model.blend_params(cfg.filter) }
}

fn sweep(name: &str, model: &Model, seconds: f64) {
    let params = defaults(model);
    assert_eq!(params.filter, WeightFilter::Second, "the default filter");
    let (mut v_worst, mut a_worst) = (0.0f64, 0.0f64);
    for rate in [10, 100, 1000] {
        for walk in [Walk::Random, Walk::Jumps] {
            for seed in 1..=2 {
                let o = run(model, params, rate, walk, seed, seconds);
                println!(
                    "  {name} {rate:>4} Hz {walk:?} seed {seed}: {} updates, limited ticks {}, |v|/v_max {:.3}, |a|/a_max {:.3}",
                    o.updates, o.limited, o.v_ratio, o.a_ratio
                );
                assert_eq!(o.limited, 0, "{name} at {rate} Hz, {walk:?}, seed {seed}: the limiter stepped in");
                assert_eq!(o.state, ControllerState::Running, "a walk that never stops never converges");
                v_worst = v_worst.max(o.v_ratio);
                a_worst = a_worst.max(o.a_ratio);
            }
        }
    }
    let margin = reblend_config::daemon::DEFAULT_LIMIT_MARGIN;
    println!("{name}: largest |v|/v_max {v_worst:.3}, |a|/a_max {a_worst:.3} (bound: {margin})");
    assert!(v_worst <= margin && a_worst <= margin, "the motion left the derived bound");
}

#[test]
fn reaching_model_reacts_to_any_walk_or_jump_without_the_limiter() {
    let m = reaching_model();
    let tau = m.db.entries().iter().map(|e| e.dmp.tau()).fold(0.0, f64::max);
    sweep("reaching", &m, tau + 3.0);
}

#[test]
fn pouring_sized_model_reacts_to_any_walk_or_jump_without_the_limiter() {
    let m = generated::pouring_sized().unwrap();
    sweep("pouring-sized", &m, 38.0);
}

#[test]
fn a_hard_switch_needs_the_limiter_and_eq_12_at_the_same_rate_does_too() {
    // The property above is not vacuous: the same jumps with no filter, or with eq. 12's
    // first-order filter at the derived α_s, drive the motion into the limits.
    let m = reaching_model();
    let derived = defaults(&m);
    for filter in [WeightFilter::None, WeightFilter::First] {
        let o = run(&m, BlendParams { filter, ..derived }, 10, Walk::Jumps, 1, 6.0);
        println!(
            "  {filter:?} at α_s {:.3}: limited ticks {}, |v|/v_max {:.3}, |a|/a_max {:.3}",
            derived.alpha_s, o.limited, o.v_ratio, o.a_ratio
        );
        assert!(o.limited > 0, "{filter:?}: a hard switch must hit the limits");
    }
}

/// The telemetry carries what the plots of a viewer need each tick: the measurement the tick
/// read (here the last setpoint, since the loopback robot tracks exactly), the command's
/// velocity and its change per second, all consistent with the setpoints sent.
#[test]
fn telemetry_carries_the_measurement_and_the_commands_velocity_and_acceleration() {
    let home: [f64; 7] = std::array::from_fn(|j| reblend_sim::tasks::reach_standin::HOME_DEG[j].to_radians());
    let mut c = crate::standin_controller(reblend_lwr::limits::JointLimits::lwr4(1.0));
    let mut robot = reblend_rt::LoopbackLink::new(&home);
    let mut env = One(Some(EnvUpdate::new(0, 1, &[0.8, 0.6])));
    c.tick(1e-3, 0, &mut env, &mut robot);
    c.command(RtCommand::Start).0.unwrap();
    let (mut last_sp, mut last_v) = (c.telemetry().setpoint, [0.0; 7]);
    let mut moved = 0.0f64;
    for k in 1..1500 {
        c.tick(1e-3, k, &mut env, &mut robot);
        let t = c.telemetry();
        assert_eq!(t.measured[..7], last_sp[..7], "tick {k}: the measurement read is the last command");
        for j in 0..7 {
            let v = (t.setpoint[j] - last_sp[j]) / 1e-3;
            assert!((t.velocity[j] - v).abs() < 1e-6, "tick {k} joint {j}: velocity {} vs {v}", t.velocity[j]);
            if k > 1 {
                let a = (t.velocity[j] - last_v[j]) / 1e-3;
                assert!((t.acceleration[j] - a).abs() < 1e-6 * a.abs().max(1.0), "tick {k} joint {j}");
            }
            last_v[j] = t.velocity[j];
            moved = moved.max(v.abs());
        }
        last_sp = t.setpoint;
    }
    assert_eq!(c.state(), ControllerState::Running);
    assert!(moved > 1e-3, "the arm must move for the test to mean anything ({moved} rad/s)");
}
