//! The tests that spawn the binaries (reblendd, lwr-sim, reblend) in one binary. Each test
//! gives every process its own `--instance` and temporary directory (`util`), kills and
//! waits on every child, and puts a deadline on every wait, so tests run in parallel.

mod util;

mod bench;
mod cli;
mod daemon;
mod faults;
mod fri_e2e;
mod hostile;
mod record;
mod reproduce;
mod service;
