//! The KUKA LWR 4+: its facts and nothing of the maths — the joint limits, the FRI 1.x
//! datagram codec (with the KRL request codes), and the kinematics. The
//! simulated arm (reblend-sim), the tasks and the controller build on this crate; it
//! imports none of them, nor the maths.
#![deny(missing_docs)]

/// The home pose \[deg\], A1 A2 E1 A3 A4 A5 A6: where reblendd's loopback robot and lwr-sim
/// start, and where every reaching demonstration begins.
pub const HOME_DEG: [f64; 7] = [0.0, 30.0, 0.0, -70.0, 0.0, 35.0, 0.0];

/// Largest joint count anything in reblend carries (the LWR 4+ has 7).
pub const MAX_DOF: usize = 8;

pub mod fri;
pub mod kinematics;
pub mod limits;
pub mod urdf;
