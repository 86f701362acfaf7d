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
mod prune;
mod reaction;
mod run_loop;

/// The reaching stand-in's model with its MDS metric at α_m = 400: the policy these tests
/// drive.
pub(crate) fn standin_model() -> reblend_maths::model::Model {
    let mut m = reblend_sim::tasks::reach_standin::model().unwrap();
    m.metric =
        reblend_maths::learn::init::initial_metric(&m.db, reblend_maths::learn::init::InitMethod::Mds, 1001).unwrap();
    m.alpha_m = 400.0;
    m
}

/// A 7-joint controller within `limits` (start blend 1 s, eq. 12's filter) with
/// [`standin_model`]'s policy swapped in.
pub(crate) fn standin_controller(limits: reblend_lwr::limits::JointLimits) -> reblend_rt::Controller {
    use reblend_maths::blend::WeightFilter;
    let prepared = reblend_rt::PreparedPolicy::from_model(&standin_model(), WeightFilter::First).unwrap();
    let mut c = reblend_rt::Controller::new(
        7,
        reblend_rt::ControllerParams { limits, start_blend: 1.0, filter: WeightFilter::First },
    );
    assert!(c.command(reblend_rt::RtCommand::Swap(Box::new(prepared))).0.is_ok());
    c
}
