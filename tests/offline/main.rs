//! The offline tests in one binary: the maths (DMPs, blending, learning), the FRI codec,
//! the proptests over every outside input's decoder, and the workspace's shape (its layers,
//! its map). Nothing here starts a daemon or opens a shared-memory service.

mod arbitrary_input;
mod architecture;
mod blend;
mod dmp;
mod fri;
mod layering;
mod learn;
mod sizes;
