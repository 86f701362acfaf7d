//! The simulator and the task worlds: what a real robot and a real table would be. Not part
//! of the product — reblendd, its client and the CLI never depend on this crate (a test
//! checks it) — but what the tests, the latency harness and the experiments run against.
//!
//! - [`arm`]: the simulated LWR 4+ behind FRI 1.x, with the KRL side of a real KRC;
//! - [`krl`]: that KRL program, emulated under any command-mode handshake;
//! - [`config`]: lwr-sim's typed configuration (`config/lwr-sim.toml`);
//! - [`drives`]: the injected drives-off window and what the remote answers during it;
//! - [`tasks`]: the task worlds (the synthetic obstacle task, reaching, pouring) and
//!   generated databases;
//! - [`host`]: what the lwr-sim process serves around the arm (the link, the outcome
//!   service, the pouring world's host);
//! - [`camera`]: the seeded camera the worlds' environment state is seen through;
//! - [`stream`]: the environment publisher (the state to reblendd, through the camera or
//!   exact) and the moving table target's host;
//! - [`outcome`]: the answers to outcome requests (`robot/outcome`): pose, reaching error,
//!   the pouring world's readings.
//!
//! The binary `lwr-sim` (src/main.rs) serves all of them on FRI-UDP or shared memory.
#![deny(missing_docs)]

pub mod arm;
pub mod camera;
pub mod config;
pub mod drives;
pub mod host;
pub mod krl;
pub mod outcome;
pub mod stream;
pub mod tasks;
pub mod view;
