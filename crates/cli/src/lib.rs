//! The operator's commands of `reblend`: talk to a running reblendd (state, load, start,
//! stop, reset, home, status, monitor, set-alpha-s, set-metric, write-stats, shutdown),
//! record and replay its runs. The research commands (reproduce, bench, demo, fit, blend,
//! learn, eval) live in `reblend-lab`; [`lab`] forwards them.

pub mod args;
pub mod child;
pub mod lab;
pub mod online;
pub mod process;
pub mod record_cmd;
