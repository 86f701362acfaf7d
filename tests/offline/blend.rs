//! Blend behaviour: property tests of the weights and the blend, and smooth switching.

use proptest::prelude::*;
use reblend_maths::blend::{BlendParams, BlendedPolicy, WeightFilter};
use reblend_maths::db::{Entry, TrajectoryDb};
use reblend_maths::dmp::Dmp;
use reblend_maths::metric::Metric;
use reblend_sim::tasks::obstacle;
use std::sync::OnceLock;

fn synthetic_db() -> &'static TrajectoryDb {
    static DB: OnceLock<TrajectoryDb> = OnceLock::new();
    DB.get_or_init(|| obstacle::database(obstacle::BASIS).unwrap())
}

fn policy(metric: &Metric, filter: WeightFilter, alpha_s: f64) -> BlendedPolicy {
    BlendedPolicy::new(synthetic_db(), metric, BlendParams { alpha_m: 1.0, alpha_s, filter }).unwrap()
}

fn finite_q() -> impl Strategy<Value = Vec<f64>> {
    // Everything from sub-normal to huge, both signs, plus values near the database.
    let component = prop_oneof![
        -1e300..1e300f64,
        -1e6..1e6f64,
        -10.0..10.0f64,
        Just(f64::MAX),
        Just(-f64::MAX),
        Just(f64::MIN_POSITIVE),
    ];
    proptest::collection::vec(component, 2)
}

fn spd_metric() -> impl Strategy<Value = Metric> {
    (0.01..100.0f64, 0.01..100.0f64, -0.99..0.99f64).prop_map(|(a, b, rho)| {
        let c = rho * (a * b).sqrt();
        Metric::from_m_rows(&[vec![a, c], vec![c, b]]).unwrap()
    })
}

proptest! {
    #![proptest_config(ProptestConfig {
        failure_persistence: Some(Box::new(proptest::test_runner::FileFailurePersistence::WithSource("regressions"))),
        ..ProptestConfig::default()
    })]

    #[test]
    fn weights_are_a_convex_combination_for_any_finite_q(q in finite_q(), metric in spd_metric(), alpha_m in 0.0..1e3f64) {
        let qs = synthetic_db().qs_flat();
        let mut w = vec![0.0; synthetic_db().len()];
        metric.weights(&q, &qs, alpha_m, &mut w);
        prop_assert!(w.iter().all(|v| v.is_finite() && *v >= 0.0), "{w:?}");
        prop_assert!((w.iter().sum::<f64>() - 1.0).abs() <= 1e-12, "sum {}", w.iter().sum::<f64>());
    }

    #[test]
    fn far_away_q_still_blends_finite(dp in -1e6..1e6f64, dh in -1e6..1e6f64) {
        let mut p = policy(&Metric::identity(2), WeightFilter::First, 1.0);
        let q = [1e6 + dp, -1e6 + dh];
        p.restart(&q).unwrap();
        let mut out = p.output();
        for _ in 0..100 {
            p.step(1e-3, &mut out).unwrap();
            prop_assert!(out.y[0].is_finite() && out.dy[0].is_finite());
        }
        let s: f64 = p.weights().iter().sum();
        prop_assert!((s - 1.0).abs() <= 1e-12);
    }

    #[test]
    fn filtered_weights_stay_convex_through_switches(
        q1 in finite_q(), q2 in finite_q(), second in any::<bool>(), alpha_s in 0.1..20.0f64
    ) {
        let filter = if second { WeightFilter::Second } else { WeightFilter::First };
        let mut p = policy(&Metric::identity(2), filter, alpha_s);
        p.restart(&q1).unwrap();
        let mut out = p.output();
        for k in 0..300 {
            if k % 50 == 25 {
                p.set_target(if k % 100 == 25 { &q2 } else { &q1 }).unwrap();
            }
            p.step(1e-3, &mut out).unwrap();
            let w = p.weights();
            prop_assert!(w.iter().all(|v| v.is_finite() && *v >= 0.0));
            prop_assert!((w.iter().sum::<f64>() - 1.0).abs() <= 1e-12);
        }
    }

    #[test]
    fn blending_identical_trajectories_returns_that_trajectory(q in finite_q(), entries in 2usize..6) {
        let dmp = synthetic_db().entries()[7].dmp.clone();
        let db = TrajectoryDb::new(
            (0..entries).map(|k| Entry { q: vec![k as f64, (k * k) as f64], dmp: dmp.clone() }).collect(),
        ).unwrap();
        let mut p = BlendedPolicy::new(&db, &Metric::identity(2), BlendParams::default()).unwrap();
        let (pos, _) = p.rollout(&q, 4.0, 401, None).unwrap();
        let alone = dmp.rollout(4.0, 401).unwrap();
        for (a, b) in pos.iter().zip(alone.positions()) {
            prop_assert!((a - b).abs() <= 1e-9 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }

    #[test]
    fn sharp_metric_at_an_entry_returns_that_entry(k in 0usize..18) {
        let sharp = Metric::from_m_rows(&[vec![1e6, 0.0], vec![0.0, 1e6]]).unwrap();
        let mut p = policy(&sharp, WeightFilter::First, 1.0);
        let e = &synthetic_db().entries()[k];
        let (pos, _) = p.rollout(&e.q, obstacle::DURATION, obstacle::SAMPLES, None).unwrap();
        let alone = e.dmp.rollout(obstacle::DURATION, obstacle::SAMPLES).unwrap();
        let max_err = pos.iter().zip(alone.positions()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        prop_assert!(max_err < 1e-9, "entry {k}: {max_err}");
    }
}

/// Largest per-period change of `v` (1 DoF) in samples `from..to`.
fn max_step(v: &[f64], from: usize, to: usize) -> f64 {
    (from..to).map(|i| (v[i] - v[i - 1]).abs()).fold(0.0, f64::max)
}

struct Switch {
    pos_before: f64,
    pos_at: f64,
    vel_before: f64,
    vel_at: f64,
    gap: f64,
}

/// Runs (1.4, 6.0) → (1.4, 7.0) at 1.5 s (Fig. 3's setting) and measures the per-period
/// change of position and velocity just before the switch and at it.
fn switch(filter: WeightFilter, alpha_s: f64) -> Switch {
    let mut p = policy(&Metric::identity(2), filter, alpha_s);
    let (q1, q2) = ([1.4, 6.0], [1.4, 7.0]);
    let (pos, vel) = p.rollout(&q1, 4.0, 4001, Some((1.5, &q2))).unwrap();
    let (other, _) = p.rollout(&q2, 4.0, 4001, None).unwrap();
    let k = 1500; // sample k + 1 is the first after the switch
    Switch {
        pos_before: max_step(&pos, k - 50, k + 1),
        pos_at: max_step(&pos, k + 1, k + 3),
        vel_before: max_step(&vel, k - 50, k + 1),
        vel_at: max_step(&vel, k + 1, k + 3),
        gap: (other[k] - pos[k]).abs(),
    }
}

#[test]
fn switching_eq12_is_continuous_in_position_and_a_hard_switch_jumps() {
    for (name, filter, alpha_s) in [
        ("hard", WeightFilter::None, 1.0),
        ("eq. 12 α_s = 0.8", WeightFilter::First, 0.8),
        ("eq. 12 α_s = 1.3", WeightFilter::First, 1.3),
        ("second order", WeightFilter::Second, 1.0),
    ] {
        let s = switch(filter, alpha_s);
        println!(
            "{name:>18}: |Δy| per period {:.2e} before, {:.2e} at switch; |Δẏ| per period {:.2e} before, {:.2e} at switch (gap between blends {:.3})",
            s.pos_before, s.pos_at, s.vel_before, s.vel_at, s.gap
        );
    }
    let hard = switch(WeightFilter::None, 1.0);
    assert!(hard.gap > 0.5, "the two blends must differ for the test to mean anything");
    // Hard switch: the whole gap in one period.
    assert!(hard.pos_at > 0.9 * hard.gap, "{}", hard.pos_at);
    for alpha_s in [0.8, 1.3] {
        let s = switch(WeightFilter::First, alpha_s);
        // Position: no larger a step than the motion itself makes (plus α_s·gap·Δt).
        assert!(s.pos_at < 2.0 * s.pos_before + alpha_s * s.gap * 1e-3, "position jumped: {}", s.pos_at);
        assert!(s.pos_at < 0.01 * hard.pos_at);
        // Velocity jumps by α_s · (y_next − y_old).
        assert!(
            (s.vel_at - alpha_s * s.gap).abs() < 0.05 * alpha_s * s.gap,
            "vel jump {} vs {}",
            s.vel_at,
            alpha_s * s.gap
        );
    }
}

#[test]
fn second_order_filter_keeps_velocity_continuous() {
    let first = switch(WeightFilter::First, 1.0);
    let second = switch(WeightFilter::Second, 1.0);
    assert!(second.pos_at < 2.0 * second.pos_before + 1e-4, "position: {}", second.pos_at);
    assert!(second.vel_at < 2.0 * second.vel_before + 1e-3, "velocity jumped: {}", second.vel_at);
    assert!(second.vel_at < 0.01 * first.vel_at, "{} vs {}", second.vel_at, first.vel_at);
}

#[test]
fn output_velocity_is_the_derivative_of_position() {
    for filter in [WeightFilter::First, WeightFilter::Second] {
        let mut p = policy(&Metric::identity(2), filter, 1.3);
        let (pos, vel) = p.rollout(&[0.8, 3.5], 4.0, 4001, Some((1.0, &[2.2, 6.5]))).unwrap();
        for k in 1..4000 {
            if k == 1000 {
                // The switch: eq. 12 has a velocity kink there, the second-order filter an
                // acceleration step, so a central difference is not exact at this sample.
                // Continuity at the switch is what the switching tests check.
                continue;
            }
            let fd = (pos[k + 1] - pos[k - 1]) / 2e-3;
            assert!((fd - vel[k]).abs() < 2e-3 * (1.0 + vel[k].abs()), "{filter:?} at {k}: {fd} vs {}", vel[k]);
        }
    }
}

#[test]
fn first_order_filter_is_exact_for_any_dt() {
    // Eq. 12 is the exact solution of ẇ = α_s (w_next − w): one step of 10 ms equals
    // ten steps of 1 ms.
    let run = |dt: f64, n: usize| {
        let mut p = policy(&Metric::identity(2), WeightFilter::First, 1.0);
        p.restart(&[1.0, 4.0]).unwrap();
        p.set_target(&[2.0, 6.0]).unwrap();
        let mut out = p.output();
        for _ in 0..n {
            p.step(dt, &mut out).unwrap();
        }
        p.weights().to_vec()
    };
    let (a, b) = (run(0.01, 1), run(0.001, 10));
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-14, "{x} vs {y}");
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let mut p = policy(&Metric::identity(2), WeightFilter::First, 1.0);
    assert!(p.set_target(&[1.0]).is_err());
    assert!(p.set_target(&[1.0, f64::NAN]).is_err());
    assert!(p.restart(&[f64::INFINITY, 1.0]).is_err());
    let mut out = p.output();
    assert!(p.step(0.0, &mut out).is_err());
    assert!(p.step(f64::NAN, &mut out).is_err());
    let mut wrong = reblend_maths::blend::BlendOutput { y: vec![0.0; 3], dy: vec![0.0; 3] };
    assert!(p.step(1e-3, &mut wrong).is_err());
    assert!(p.set_metric(&Metric::identity(3)).is_err());
    assert!(p.set_params(BlendParams { alpha_m: 1.0, alpha_s: 0.0, filter: WeightFilter::First }).is_err());
    // Inconsistent databases are refused at construction.
    let d1 = Dmp::from_parts(1.0, vec![0.0], vec![0.0], vec![1.0], 4, vec![0.0; 4]).unwrap();
    let d2 = Dmp::from_parts(1.0, vec![0.0, 0.0], vec![0.0; 2], vec![1.0; 2], 4, vec![0.0; 8]).unwrap();
    assert!(TrajectoryDb::new(vec![Entry { q: vec![0.0], dmp: d1.clone() }, Entry { q: vec![1.0], dmp: d2 }]).is_err());
    assert!(TrajectoryDb::new(vec![Entry { q: vec![0.0], dmp: d1.clone() }, Entry { q: vec![0.0], dmp: d1 }]).is_err());
}

#[test]
fn the_fastest_alpha_s_puts_the_glide_bound_on_the_margin_of_its_binding_joint() {
    let m = reblend_sim::tasks::generated::pouring_sized().unwrap();
    let b = m.policy(None, WeightFilter::Second).unwrap().glide_bounds();
    let (vel, acc) = ([2.0; 7], [5.0; 7]);
    let alpha = b.fastest_alpha_s(&vel, &acc, 0.7, 1e3).unwrap();
    let worst = (0..7)
        .map(|n| {
            let (v, a) = b.motion_bound(n, alpha);
            (v / vel[n]).max(a / acc[n])
        })
        .fold(0.0, f64::max);
    assert!((worst - 0.7).abs() < 1e-9, "the bound at the derived α_s is {worst}, not the margin");
    // Faster would break it; the cap holds; limits the trajectories alone exceed are named.
    assert!((0..7).any(|n| b.motion_bound(n, alpha * 1.01).1 > 0.7 * acc[n] + 1e-12));
    assert_eq!(b.fastest_alpha_s(&vel, &acc, 0.7, 0.01).unwrap(), 0.01);
    let e = b.fastest_alpha_s(&[1e-3; 7], &acc, 0.7, 1e3).unwrap_err();
    assert!(e.contains("DoF") && e.contains("trajectories alone"), "{e}");
}

/// The trajectories-alone check names the joint furthest past its limits, with the bound
/// against each limit, and is silent within them.
#[test]
fn beyond_limits_names_the_joint_furthest_past_them() {
    let m = reblend_sim::tasks::generated::pouring_sized().unwrap();
    let b = m.policy(None, WeightFilter::Second).unwrap().glide_bounds();
    let bound: Vec<(f64, f64)> = (0..7).map(|n| b.motion_bound(n, 0.0)).collect();
    let vel: Vec<f64> = bound.iter().map(|&(v, _)| v * 1.5).collect();
    let acc: Vec<f64> = bound.iter().map(|&(_, a)| a * 1.5).collect();
    assert_eq!(b.beyond_limits(&vel, &acc), None);
    // Joint 4's velocity limit at a quarter of its bound, joint 2's acceleration at half.
    let (mut vel2, mut acc2) = (vel.clone(), acc.clone());
    vel2[4] = bound[4].0 / 4.0;
    acc2[2] = bound[2].1 / 2.0;
    let (n, rv, ra) = b.beyond_limits(&vel2, &acc2).unwrap();
    assert_eq!(n, 4);
    assert!((rv - 4.0).abs() < 1e-12 && (ra - 1.0 / 1.5).abs() < 1e-12, "{rv} {ra}");
    vel2[4] = vel[4];
    assert_eq!(b.beyond_limits(&vel2, &acc2).map(|r| r.0), Some(2));
}
