//! Task definitions: each gives ground truth or a reward, and a database generator.

pub mod generated;
pub mod obstacle;
pub mod reach_standin;
