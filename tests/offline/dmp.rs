//! DMP behaviour: self-reproduction of the synthetic database and the closed-form
//! critically damped solution with zero weights.

use reblend_maths::dmp::{ALPHA_Z, Dmp};
use reblend_maths::trajectory::{Trajectory, distance};
use reblend_sim::tasks::obstacle;

#[test]
fn every_synthetic_dmp_reproduces_its_demonstration() {
    let db = obstacle::database(obstacle::BASIS).unwrap();
    let mut worst = f64::INFINITY;
    for e in db.entries() {
        let rollout = e.dmp.rollout(obstacle::DURATION, obstacle::SAMPLES).unwrap();
        let gt = obstacle::ground_truth(&e.q);
        let d = distance(&rollout, &gt, None, obstacle::SAMPLES).unwrap();
        let reward = (-d).exp();
        println!("q = {:?}: d = {d:.3e}, reward = {reward:.6}", e.q);
        assert!(reward >= 0.99, "entry {:?} reproduced with reward {reward}", e.q);
        worst = worst.min(reward);
    }
    println!("worst self-reproduction reward: {worst:.6}");
}

#[test]
fn zero_weight_dmp_is_the_closed_form_critically_damped_system() {
    let (tau, y0, g, v0) = (2.0, 1.0, -0.5, 0.8);
    let dmp = Dmp::from_parts(tau, vec![y0], vec![tau * v0], vec![g], 8, vec![0.0; 8]).unwrap();
    let traj = dmp.rollout(3.0, 3001).unwrap();
    // τ² ë + α_z τ ė + (α_z²/4) e = 0 with e = y − g: double root −ω, ω = α_z / (2τ).
    let omega = ALPHA_Z / (2.0 * tau);
    let e0 = y0 - g;
    let mut max_err = 0.0f64;
    for (k, &t) in traj.times().iter().enumerate() {
        let exact = g + (e0 + (v0 + omega * e0) * t) * (-omega * t).exp();
        max_err = max_err.max((traj.sample(k)[0] - exact).abs());
    }
    println!("max |y − closed form| = {max_err:e}");
    assert!(max_err < 1e-9, "{max_err}");
}

#[test]
fn changing_duration_keeps_the_shape_and_goal_moves_the_end() {
    let db = obstacle::database(obstacle::BASIS).unwrap();
    let mut dmp = db.entries()[4].dmp.clone();
    let nominal = dmp.rollout(4.0, 401).unwrap();
    dmp.set_tau(8.0).unwrap();
    let slow = dmp.rollout(8.0, 401).unwrap();
    // Same phase grid (401 samples over τ): identical up to RK4 step-size differences.
    let d = distance(&nominal, &slow, None, 401).unwrap();
    assert!(d < 1e-8, "slowed-down DMP changed shape: d = {d}");

    dmp.set_tau(4.0).unwrap();
    let g = dmp.goal()[0] + 2.0;
    dmp.set_goal(&[g]).unwrap();
    let moved = dmp.rollout(12.0, 1201).unwrap(); // long enough to settle
    assert!((moved.sample(1200)[0] - g).abs() < 1e-3);
    assert!(dmp.set_goal(&[f64::NAN]).is_err());
    assert!(dmp.set_tau(0.0).is_err());
}

#[test]
fn fit_honours_the_initial_velocity() {
    // A demonstration that starts moving fast: a DMP started at rest would lag.
    let demo = Trajectory::from_fn(0.0, 1.0, 1001, 1, |t, y| y[0] = (3.0 * t).sin()).unwrap();
    let dmp = Dmp::fit(&demo, 30).unwrap();
    assert!((dmp.z0()[0] - 3.0).abs() < 1e-4, "z0 = τ ẏ(0) = 3, got {}", dmp.z0()[0]);
    let r = dmp.rollout(1.0, 1001).unwrap();
    let d = distance(&r, &demo, None, 1001).unwrap();
    assert!(d < 1e-5, "d = {d}");
}

#[test]
fn fit_rejects_degenerate_input() {
    let demo = Trajectory::new(vec![0.0, 1.0], 1, vec![0.0, 1.0]).unwrap();
    assert!(Dmp::fit(&demo, 10).is_err());
    let demo = Trajectory::from_fn(0.0, 1.0, 10, 1, |t, y| y[0] = t).unwrap();
    assert!(Dmp::fit(&demo, 1).is_err());
    // A DoF that returns to its start is fitted without amplitude scaling and still reproduced.
    let back = Trajectory::from_fn(0.0, 2.0, 2001, 2, |t, y| {
        y[0] = (std::f64::consts::PI * t).sin();
        y[1] = t;
    })
    .unwrap();
    let dmp = Dmp::fit(&back, 30).unwrap();
    assert_eq!(dmp.amplitude(0), 1.0);
    let d = distance(&dmp.rollout(2.0, 2001).unwrap(), &back, None, 2001).unwrap();
    assert!(d < 1e-4, "d = {d}");
}
