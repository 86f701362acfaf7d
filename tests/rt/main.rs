//! The real-time path's tests, in one binary that installs the daemon's counting allocator
//! (`reblend_rt::alloc`): the allocation proofs of the blend and the controller, and the
//! controller and its loop driven by in-process robots. Counting is per thread, so tests
//! running in parallel cannot disturb one another's counts.

#[global_allocator]
static GLOBAL: reblend_rt::alloc::CountingAlloc = reblend_rt::alloc::CountingAlloc;

mod alloc;
mod controller;
mod drives;
mod fri_link;
mod reaction;
mod run_loop;
