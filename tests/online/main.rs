//! The tests that spawn the binaries (reblendd, lwr-sim, reblend) in one binary. Each test
//! gives every process its own `--instance` and temporary directory (`util`), kills and
//! waits on every child, and puts a deadline on every wait, so tests run in parallel.

mod util;

mod bench;
mod camera;
mod cli;
mod clients_hardening;
mod daemon;
mod drives;
mod faults;
mod fri_e2e;
mod hostile;
mod record;
mod record_hardening;
mod reproduce;
mod robots;
mod ros2;
mod service;
mod service_hardening;
mod stats_files;
mod view;
