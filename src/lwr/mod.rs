//! The KUKA LWR 4+: kinematics and the FRI 1.x datagram codec.

/// The home pose \[deg\], A1 A2 E1 A3 A4 A5 A6: where reblendd's loopback robot and lwr-sim
/// start, and where every reaching demonstration begins.
pub const HOME_DEG: [f64; 7] = [0.0, 30.0, 0.0, -70.0, 0.0, 35.0, 0.0];

pub mod fri;
pub mod kinematics;
pub mod reaching;
pub mod sim;
