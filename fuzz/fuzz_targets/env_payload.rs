//! Any bytes as an env payload in shared memory, through the controller's tick: no panic,
//! every update counted, the setpoint finite and within the joint limits.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reblend_maths::blend::WeightFilter;
use reblend_ipc::EnvUpdate;
use reblend_maths::learn::init::{InitMethod, initial_metric};
use reblend_lwr::limits::JointLimits;
use reblend_rt::{Controller, ControllerParams, EnvSource, LoopbackLink, PreparedPolicy, RtCommand};
use reblend_sim::tasks::reach_standin;

struct Queue(Vec<EnvUpdate>);
impl EnvSource for Queue {
    fn try_next(&mut self) -> Option<EnvUpdate> {
        self.0.pop()
    }
}

fuzz_target!(|data: &[u8]| {
    let size = std::mem::size_of::<EnvUpdate>();
    let updates: Vec<EnvUpdate> = data
        .chunks_exact(size)
        // SAFETY: EnvUpdate is #[repr(C)] of integers and floats: valid for any bit pattern.
        .map(|c| unsafe { std::ptr::read_unaligned(c.as_ptr().cast::<EnvUpdate>()) })
        .collect();
    // The model once (MDS takes a while); the controller anew for every input.
    static MODEL: std::sync::OnceLock<reblend_maths::model::Model> = std::sync::OnceLock::new();
    let m = MODEL.get_or_init(|| {
        let mut m = reach_standin::model().unwrap();
        m.metric = initial_metric(&m.db, InitMethod::Mds, 1001).unwrap();
        m.alpha_m = 400.0;
        m
    });
    let limits = JointLimits::lwr4(300f64.to_radians());
    let mut ctl = Controller::new(7, ControllerParams { limits, start_blend: 0.5, filter: WeightFilter::First });
    let home: Vec<f64> = reach_standin::HOME_DEG.iter().map(|d| d.to_radians()).collect();
    let mut robot = LoopbackLink::new(&home);
    let p = PreparedPolicy::from_model(m, WeightFilter::First).unwrap();
    assert!(ctl.command(RtCommand::Swap(Box::new(p))).0.is_ok());
    ctl.tick(1e-3, 0, &mut Queue(vec![EnvUpdate::new(0, 1, &[0.8, 0.6])]), &mut robot);
    let _ = ctl.command(RtCommand::Start);
    let n = updates.len() as u64;
    for (k, u) in updates.into_iter().enumerate() {
        ctl.tick(1e-3, k as u64 + 2, &mut Queue(vec![u]), &mut robot);
        for (j, s) in ctl.setpoint().iter().enumerate() {
            assert!(s.is_finite() && *s >= limits.pos_min[j] && *s <= limits.pos_max[j]);
        }
    }
    let t = ctl.telemetry();
    assert_eq!(t.env_received, n + 1);
    assert_eq!(t.env_received, t.env_applied + t.env_rejected + t.env_superseded);
});
