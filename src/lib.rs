//! reblend — reactive, task-specific manipulation by metric-weighted blending of
//! demonstrated movement primitives (Hangl, Ugur, Szedmák, Piater, Ude; ICAR 2015).
//!
//! - [`dmp`]: discrete DMPs, the base policies;
//! - [`trajectory`]: sampled trajectories and the trajectory distance (eq. 5);
//! - [`db`]: the database of `(q_k, DMP)` entries and demonstration import;
//! - [`metric`]: the Mahalanobis metric `M = ZᵀZ` and blend weights (eqs. 3–4);
//! - [`blend`]: the blended policy (eq. 2) and the smooth switch (eq. 12);
//! - [`learn`]: metric initialisation (MDS, least squares) and PoWER;
//! - [`model`]: the versioned model file;
//! - [`tasks`]: the synthetic obstacle task of Sec. VI-A and generated databases;
//! - [`lwr`]: the KUKA LWR 4+ — limits, FRI 1.x codec, kinematics, the simulated arm;
//! - [`sys`]: OS primitives (clock, waits, eventfd, CPU pinning, real-time setup);
//! - [`stats`]: latency histograms and the `.hgrm` writer;
//! - [`config`]: the typed configurations of reblendd and lwr-sim;
//! - [`ipc`]: the IPC contract (payloads, services, wake events, robot-frame ports);
//! - [`client`]: the typed client of reblendd that every Rust client uses;
//! - [`rt`]: only what runs on the 1 kHz thread (the controller, the links' RT halves, the loop);
//! - [`record`]: recordings of a run (MCAP) and their replay through the controller;
//! - [`rng`]: a seeded, bit-reproducible random-number generator.
//!
//! Imports run one way (ARCHITECTURE.md draws it): `sys` ← everything; the maths ← `learn`,
//! `tasks`, `rt`; `lwr` ← `tasks`, `rt`; `ipc`, `stats`, `config` ← `client`, `rt` and the
//! binaries; `record` sits above `rt`. `lwr` imports no maths and `ipc` imports no `rt`.
//!
//! The blended policy allocates nothing after construction: it is built to be stepped
//! from a real-time loop.
//!
//! ```
//! use reblend::blend::WeightFilter;
//! use reblend::tasks::obstacle;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let model = obstacle::model()?; // 18 DMPs fitted to eq. 14, identity metric
//! let mut policy = model.policy(None, WeightFilter::First)?;
//! let mut out = policy.output(); // caller-owned buffer, allocated once
//! policy.restart(&[1.4, 6.0])?;
//! for tick in 0..4000 {
//!     if tick == 1500 {
//!         policy.set_target(&[1.4, 7.0])?; // the obstacle moved: weights glide (eq. 12)
//!     }
//!     policy.step(1e-3, &mut out)?; // out.y: position, out.dy: velocity
//! }
//! assert!(policy.is_finished() && out.y[0].is_finite());
//! # Ok(())
//! # }
//! ```
#![deny(missing_docs)]

pub mod blend;
pub mod client;
pub mod config;
pub mod db;
pub mod dmp;
pub mod ipc;
pub mod learn;
pub mod lwr;
pub mod metric;
pub mod model;
pub mod record;
pub mod rng;
pub mod rt;
pub mod stats;
pub mod sys;
pub mod tasks;
pub mod trajectory;
