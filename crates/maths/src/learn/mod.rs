//! Offline learning of the task metric (Sec. IV): initialisation from trajectory
//! distances ([`init`]) and refinement by PoWER reinforcement learning ([`power`]).
//! Never on the real-time path.

pub mod init;
pub mod power;
