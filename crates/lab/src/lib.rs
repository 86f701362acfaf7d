//! The research bench of reblend: the experiments of the paper executed through reblendd
//! and lwr-sim (`reproduce`), the latency harness (`bench`), the whole-system `demo`, the
//! offline tools (`fit`, `blend`, `learn`, `eval`), their plots, and the executor that runs
//! task roll-outs on the robot ([`robot`]). Nothing of the product depends on this crate.

pub mod args;
pub mod baselines;
pub mod bench;
pub mod bench_grains;
pub mod bench_step;
pub mod blend_cmd;
pub mod camera_report;
pub mod camera_trial;
pub mod configs;
pub mod demo;
pub mod fit_cmd;
pub mod learn_cmd;
pub mod plot;
pub mod pool;
pub mod pour_execution;
pub mod pour_report;
pub mod reach_report;
pub mod reproduce;
pub mod reproduce_pour;
pub mod reproduce_reach;
pub mod robot;
pub mod robot_task;
pub mod session;
