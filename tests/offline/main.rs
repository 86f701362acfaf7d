//! The library's offline tests in one binary: the maths (DMPs, blending, learning), the
//! FRI codec, and the proptests over every outside input's decoder. Nothing here spawns a
//! process or opens a shared-memory service.

mod arbitrary_input;
mod blend;
mod dmp;
mod fri;
mod layering;
mod learn;
