//! The pruned blend against the dense one on random walks of `q` with switches: every
//! position within the bound the pruned policy reports, for each filter, with the bound
//! small enough to mean something and the pruning real.

use reblend_maths::blend::{BlendParams, BlendedPolicy, WeightFilter};
use reblend_maths::db::TrajectoryDb;
use reblend_maths::metric::Metric;
use reblend_maths::prune::PrunedPolicy;
use reblend_maths::rng::Rng;
use reblend_sim::tasks::generated;

/// Round-off between stepping every DMP and combining the shared responses \[rad\].
const ROUND_OFF: f64 = 1e-10;

struct Walk {
    max_error: f64,
    max_bound: f64,
    max_active: usize,
}

/// `ticks` steps of 1 ms: a random walk of q (σ `step` per tick, kept in the unit box),
/// a jump to a random q every `switch_every` ticks, a restart every `restart_every`.
fn walk(db: &TrajectoryDb, filter: WeightFilter, alpha_m: f64, eps: f64, seed: u64) -> Walk {
    let (dim, ticks, switch_every, restart_every, step) = (db.state_dim(), 6000, 700, 2500, 0.002);
    let params = BlendParams { alpha_m, alpha_s: 4.0, filter };
    let metric = Metric::identity(dim);
    let mut dense = BlendedPolicy::new(db, &metric, params).unwrap();
    let mut pruned = PrunedPolicy::new(db, &metric, params, eps, 4096).unwrap();
    let bounds = dense.glide_bounds();
    let (mut od, mut op) = (dense.output(), pruned.output());
    let mut rng = Rng::new(seed);
    let mut q: Vec<f64> = (0..dim).map(|_| rng.uniform()).collect();
    let mut w = Walk { max_error: 0.0, max_bound: 0.0, max_active: 0 };
    for k in 0..ticks {
        if k % restart_every == 0 {
            dense.restart(&q).unwrap();
            pruned.restart(&q).unwrap();
        } else {
            if k % switch_every == 0 {
                q.iter_mut().for_each(|v| *v = rng.uniform());
            } else {
                q.iter_mut().for_each(|v| *v = (*v + step * rng.normal()).clamp(0.0, 1.0));
            }
            dense.set_target(&q).unwrap();
            pruned.set_target(&q).unwrap();
        }
        dense.step(1e-3, &mut od).unwrap();
        pruned.step(1e-3, &mut op).unwrap();
        for n in 0..db.dofs() {
            let (err, bound) = ((od.y[n] - op.y[n]).abs(), pruned.position_error_bound(&bounds, n));
            assert!(err <= bound + ROUND_OFF, "tick {k} DoF {n}: |Δy| = {err:e} > bound {bound:e} ({filter:?})");
            w.max_error = w.max_error.max(err);
            w.max_bound = w.max_bound.max(bound);
        }
        w.max_active = w.max_active.max(pruned.active());
    }
    w
}

#[test]
fn pruned_positions_stay_within_the_bound_for_every_filter() {
    for dim in [2, 3] {
        let db = generated::database(1500, 3, 12, dim, 40 + dim as u64).unwrap();
        // A kernel of half the mean spacing h = M^(−1/D): a few entries share the weight.
        let alpha_m = 4.0 * (db.len() as f64).powf(2.0 / dim as f64);
        for filter in [WeightFilter::First, WeightFilter::Second, WeightFilter::None] {
            let w = walk(&db, filter, alpha_m, 1e-9, 7);
            eprintln!("{dim} {filter:?} err {:e} bound {:e} active {}", w.max_error, w.max_bound, w.max_active);
            // Well within the Done rule's 1e-4 rad: the bound means something. (Its largest
            // term is the phase's, from the blended duration's worst case.)
            assert!(w.max_bound < 1e-4, "{filter:?}, {dim}-D: bound {:e} too loose to mean anything", w.max_bound);
            assert!(w.max_active < db.len() / 4, "{filter:?}, {dim}-D: {} active of {}", w.max_active, db.len());
        }
    }
}

#[test]
fn a_coarse_threshold_errs_more_and_the_bound_still_holds() {
    let db = generated::database(800, 3, 12, 2, 5).unwrap();
    let alpha_m = 4.0 * 800.0;
    for filter in [WeightFilter::First, WeightFilter::Second] {
        let fine = walk(&db, filter, alpha_m, 1e-9, 3);
        let coarse = walk(&db, filter, alpha_m, 1e-2, 3);
        eprintln!(
            "{filter:?} fine {:e}/{:e}/{} coarse {:e}/{:e}/{}",
            fine.max_error, fine.max_bound, fine.max_active, coarse.max_error, coarse.max_bound, coarse.max_active
        );
        // The bound is not vacuous: the coarse threshold's error is real and within it.
        assert!(
            coarse.max_error > 100.0 * fine.max_error.max(1e-13),
            "{filter:?}: {:e} vs {:e}",
            coarse.max_error,
            fine.max_error
        );
        assert!(coarse.max_active < fine.max_active);
    }
}

#[test]
fn bad_thresholds_are_refused() {
    let db = generated::database(10, 2, 5, 2, 1).unwrap();
    let params = BlendParams::default();
    for eps in [0.0, 1.0, -1e-3, f64::NAN] {
        assert!(PrunedPolicy::new(&db, &Metric::identity(2), params, eps, 16).is_err(), "ε = {eps}");
    }
    assert!(PrunedPolicy::new(&db, &Metric::identity(3), params, 1e-6, 16).is_err());
}

#[test]
fn a_pruned_policy_refuses_a_new_metric_with_its_reason() {
    use reblend_maths::blend::WeightFilter;
    use reblend_rt::{Controller, ControllerParams, PreparedPolicy, Refusal, RtCommand};
    let model = crate::standin_model();
    let prepared = PreparedPolicy::pruned(&model, model.blend_params(WeightFilter::Second), 1e-9).unwrap();
    let limits = reblend_lwr::limits::JointLimits::lwr4(300f64.to_radians());
    let mut c = Controller::new(7, ControllerParams { limits, start_blend: 1.0, filter: WeightFilter::Second });
    assert!(c.command(RtCommand::Swap(Box::new(prepared))).0.is_ok());
    let (r, _garbage) = c.command(RtCommand::SetMetric(Box::new(Metric::identity(2))));
    assert_eq!(r.err(), Some(Refusal::PrunedMetric));
    assert!(Refusal::PrunedMetric.reason().contains("load the model again"));
}
