//! Metric learning on the synthetic task.

use reblend_maths::blend::WeightFilter;
use reblend_maths::learn::init::{InitMethod, initial_metric};
use reblend_maths::learn::power::{PowerConfig, Task, power};
use reblend_sim::tasks::obstacle::{self, ObstacleTask};

#[test]
fn the_fast_task_reward_equals_running_the_blended_policy() {
    let model = obstacle::model().unwrap();
    let metric = initial_metric(&model.db, InitMethod::Mds, 401).unwrap();
    let mut task = ObstacleTask::new(&model.db).unwrap();
    let mut policy = model.policy(Some(&metric), WeightFilter::First).unwrap();
    for q in [[1.4, 5.1], [0.6, 6.3], [1.9, 3.1]] {
        let (pos, _) = policy.rollout(&q, obstacle::DURATION, obstacle::SAMPLES, None).unwrap();
        let slow = obstacle::reward(&q, &pos);
        let fast = task.reward(&q, &metric, 1.0);
        assert!((slow - fast).abs() < 1e-9, "{q:?}: {slow} vs {fast}");
    }
}

#[test]
fn learning_is_bit_identical_for_a_seed_and_improves_the_reward() {
    let model = obstacle::model().unwrap();
    let init = initial_metric(&model.db, InitMethod::Mds, 401).unwrap();
    let cfg = PowerConfig { updates: 10, seed: 11, ..Default::default() };
    let run = || power(&mut ObstacleTask::new(&model.db).unwrap(), &[1.9, 3.1], &init, 1.0, &cfg, |_| {}).unwrap();
    let (a, b) = (run(), run());
    assert_eq!(a.metric, b.metric);
    assert_eq!(a.history, b.history);
    let last = a.history.last().unwrap().mean_reward;
    assert!(last > a.initial_reward, "{} -> {last}", a.initial_reward);
}
