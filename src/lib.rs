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
//! - [`ipc`], [`rt`]: the daemon's payloads and its real-time path (the controller tick);
//! - [`rng`]: a seeded, bit-reproducible random-number generator.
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
pub mod db;
pub mod dmp;
pub mod ipc;
pub mod learn;
pub mod lwr;
pub mod metric;
pub mod model;
pub mod rng;
pub mod rt;
pub mod tasks;
pub mod trajectory;
