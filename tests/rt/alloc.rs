//! The blended policy allocates nothing after construction: a counting global
//! allocator watches the stepping thread while it runs 10,000 steps with 50 target
//! changes. The allocator is the daemon's own (`reblend_rt::alloc`); counting is per
//! thread, so other tests running in parallel cannot disturb it.

use reblend_maths::blend::{BlendParams, BlendedPolicy, WeightFilter};
use reblend_maths::db::TrajectoryDb;
use reblend_maths::metric::Metric;
use reblend_maths::prune::PrunedPolicy;
use reblend_rt::alloc::count_in as count_allocations;
use reblend_sim::tasks::{generated, obstacle};

fn run_10k_steps(db: &TrajectoryDb, filter: WeightFilter) -> u64 {
    let n = db.state_dim();
    let mut policy =
        BlendedPolicy::new(db, &Metric::identity(n), BlendParams { filter, ..Default::default() }).unwrap();
    let mut out = policy.output();
    let targets: Vec<Vec<f64>> = (0..50).map(|k| (0..n).map(|i| 0.1 * (k * (i + 1)) as f64 % 3.0).collect()).collect();
    let sharper = Metric::from_z(n, &vec![2.0; n * n]).unwrap();
    count_allocations(|| {
        policy.restart(&targets[0]).unwrap();
        for k in 0..10_000 {
            if k % 200 == 0 {
                policy.set_target(&targets[k / 200]).unwrap();
            }
            if k == 5000 {
                policy.set_metric(&sharper).unwrap();
            }
            policy.step(1e-3, &mut out).unwrap();
            policy.evaluate(&mut out).unwrap();
        }
        std::hint::black_box(&out);
    })
}

#[test]
fn the_counter_sees_allocations() {
    // Guard against a counter that cannot fail.
    let n = count_allocations(|| {
        std::hint::black_box(vec![1u8; 16]);
    });
    assert!(n >= 1);
}

#[test]
fn synthetic_18_entry_policy_steps_without_allocating() {
    let db = obstacle::database(obstacle::BASIS).unwrap();
    for filter in [WeightFilter::First, WeightFilter::Second, WeightFilter::None] {
        assert_eq!(run_10k_steps(&db, filter), 0, "{filter:?}");
    }
}

#[test]
fn pouring_sized_12x7x74_policy_steps_without_allocating() {
    let db = generated::database(12, 7, 74, 2, 3).unwrap();
    for filter in [WeightFilter::First, WeightFilter::Second] {
        assert_eq!(run_10k_steps(&db, filter), 0, "{filter:?}");
    }
}

#[test]
fn a_pruned_20k_entry_policy_steps_and_retargets_without_allocating() {
    let db = generated::database(20_000, 7, 30, 5, 11).unwrap();
    let alpha_m = 4.0 * 20_000f64.powf(2.0 / 5.0);
    for filter in [WeightFilter::First, WeightFilter::Second] {
        let params = BlendParams { alpha_m, alpha_s: 4.0, filter };
        let mut policy = PrunedPolicy::new(&db, &Metric::identity(5), params, 1e-9, 4096).unwrap();
        let mut out = policy.output();
        let mut rng = reblend_maths::rng::Rng::new(2);
        let mut q = vec![0.5; 5];
        let n = count_allocations(|| {
            policy.restart(&q).unwrap();
            for k in 0..5_000 {
                // A walk every tick, a jump every 500: targets join and glide out.
                for v in q.iter_mut() {
                    *v = if k % 500 == 0 { rng.uniform() } else { (*v + 0.003 * rng.normal()).clamp(0.0, 1.0) };
                }
                policy.set_target(&q).unwrap();
                policy.step(1e-3, &mut out).unwrap();
            }
            std::hint::black_box(&out);
        });
        assert_eq!(n, 0, "{filter:?}");
        let s = policy.stats();
        assert!(s.dropped > 0 && s.max_active > s.max_target, "{filter:?}: the glide was exercised: {s:?}");
    }
}
