//! The KUKA LWR 4+: kinematics and the FRI 1.x datagram codec.

pub mod fri;
pub mod kinematics;
pub mod reaching;
pub mod sim;
