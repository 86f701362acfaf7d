//! reblend — reactive, task-specific manipulation by metric-weighted blending of
//! demonstrated movement primitives (Hangl, Ugur, Szedmák, Piater, Ude; ICAR 2015).
//!
//! - [`dmp`]: discrete DMPs, the base policies;
//! - [`trajectory`]: sampled trajectories and the trajectory distance (eq. 5);
//! - [`db`]: the database of `(q_k, DMP)` entries and demonstration import;
//! - [`metric`]: the Mahalanobis metric `M = ZᵀZ` and blend weights (eqs. 3–4);
//! - [`blend`]: the blended policy (eq. 2) and the smooth switch (eq. 12);
//! - [`model`]: the versioned model file;
//! - [`tasks`]: the synthetic obstacle task of Sec. VI-A and generated databases;
//! - [`rng`]: a seeded, bit-reproducible random-number generator.
//!
//! The blended policy allocates nothing after construction: it is built to be stepped
//! from a real-time loop.
#![deny(missing_docs)]

pub mod blend;
pub mod db;
pub mod dmp;
pub mod metric;
pub mod model;
pub mod rng;
pub mod tasks;
pub mod trajectory;
