//! The maths of reblend — reactive, task-specific manipulation by metric-weighted blending
//! of demonstrated movement primitives (Hangl, Ugur, Szedmák, Piater, Ude; ICAR 2015).
//!
//! - [`dmp`]: discrete DMPs, the base policies;
//! - [`trajectory`]: sampled trajectories and the trajectory distance (eq. 5);
//! - [`db`]: the database of `(q_k, DMP)` entries and demonstration import;
//! - [`metric`]: the Mahalanobis metric `M = ZᵀZ` and blend weights (eqs. 3–4);
//! - [`blend`]: the blended policy (eq. 2) and the smooth switch (eq. 12);
//! - [`prune`] with [`kdtree`]: the same blend for large databases, pruned to the entries
//!   that matter, within a bound it tracks; [`policy`]: either one;
//! - [`learn`]: metric initialisation (MDS, least squares) and PoWER;
//! - [`model`]: the versioned model file;
//! - [`rng`]: a seeded, bit-reproducible random-number generator.
//!
//! No I/O beyond model and demonstration files, no robot, no IPC: every other crate of the
//! workspace builds on this one. The blended policy allocates nothing after construction:
//! it is built to be stepped from a real-time loop.
//!
//! ```
//! use reblend_maths::blend::WeightFilter;
//! use reblend_maths::db::TrajectoryDb;
//! use reblend_maths::model::Model;
//! use reblend_maths::trajectory::Trajectory;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // Two demonstrations of one joint, for the states q = 0 and q = 1.
//! let times: Vec<f64> = (0..=100).map(|i| i as f64 * 0.01).collect();
//! let demo = |end: f64| Trajectory::new(times.clone(), 1, times.iter().map(|t| end * t).collect());
//! let db = TrajectoryDb::fit(&[(vec![0.0], demo(1.0)?), (vec![1.0], demo(2.0)?)], 10)?;
//! let model = Model::new(db, None); // identity metric
//! let mut policy = model.policy(None, WeightFilter::First)?;
//! let mut out = policy.output(); // caller-owned buffer, allocated once
//! policy.restart(&[0.0])?;
//! for tick in 0..2000 {
//!     if tick == 300 {
//!         policy.set_target(&[1.0])?; // the state moved: the weights glide (eq. 12)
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
mod glide;
pub mod kdtree;
mod kernels;
pub mod learn;
pub mod metric;
pub mod model;
pub mod policy;
pub mod prune;
pub mod rng;
pub mod trajectory;
