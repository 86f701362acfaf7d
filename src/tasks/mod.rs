//! Task definitions on top of the maths and the robot: each gives ground truth or a reward,
//! and a database generator.
//!
//! - [`obstacle`]: the synthetic task of Sec. VI-A (eq. 14);
//! - [`pour`]: pouring corn into a moving cup (Sec. VI-C), the world lwr-sim simulates;
//! - [`reach`]: reaching table positions with the LWR 4+ (Sec. VI-B);
//! - [`reach_standin`]: an analytic 7-DoF fixture for tests and the loopback demo;
//! - [`generated`]: databases of any size, for benchmarks.

pub mod generated;
pub mod obstacle;
pub mod pour;
pub mod reach;
pub mod reach_standin;
