//! The drives switched off mid-movement (issue 36, decision 0053), in process: the
//! controller on the FRI link on lwr-sim's own arm (`FriRobot`), the bytes through the
//! codec both links share. While the drives are off every answer mirrors the held pose and
//! the controller's setpoint is the measured one; a movement faults with `DrivesOff`; when
//! they come back the robot never sees a step above its limit, and reset + start run a new
//! movement. The ticks allocate nothing meanwhile.

use reblend_ipc::{ControllerState, EnvUpdate, FaultCode};
use reblend_lwr::fri::{self, Cmd, FriState, Quality};
use reblend_lwr::limits::JointLimits;
use reblend_rt::fri_link::{FrameTransport, RecvError};
use reblend_rt::{Controller, EnvSource, FriLink, LinkError, Refusal, RobotLink};
use reblend_rt::{RtCommand, alloc};
use reblend_sim::arm::{FriRobot, MonReason, SimParams};
use reblend_sim::tasks::reach_standin;

/// lwr-sim's arm behind the FRI codec, paced as in lockstep: each `recv` is the robot's next
/// cycle on the last answer (nothing until it came), each `send` that answer (kept,
/// decoded, in `answers`).
struct SimTransport {
    robot: FriRobot,
    answer: Option<Cmd>,
    /// Every answer with the power of the measurement it answered.
    answers: Vec<(u16, [f32; 7])>,
    last_power: u16,
    /// A measurement is out and not answered yet.
    waiting: bool,
}

impl FrameTransport for SimTransport {
    fn recv(&mut self, buf: &mut [u8], _deadline_ns: u64) -> Result<usize, RecvError> {
        if self.waiting {
            return Err(RecvError::Empty); // the robot waits for the answer (lockstep)
        }
        self.waiting = true;
        let m = self.robot.cycle(self.answer.take().as_ref().map(|c| (c, 0.0002)));
        self.last_power = m.power;
        let mut out = [0u8; fri::MSR_SIZE];
        m.encode(&mut out);
        buf[..fri::MSR_SIZE].copy_from_slice(&out);
        Ok(fri::MSR_SIZE)
    }
    fn send(&mut self, frame: &[u8]) -> Result<(), LinkError> {
        let c = Cmd::decode(frame).map_err(|_| LinkError::Io)?;
        self.answers.push((self.last_power, c.jnt_pos));
        self.waiting = false;
        self.answer = Some(c);
        Ok(())
    }
    fn timeout_ns(&self) -> u64 {
        1_000_000
    }
}

struct NoEnv(Option<EnvUpdate>);
impl EnvSource for NoEnv {
    fn try_next(&mut self) -> Option<EnvUpdate> {
        self.0.take()
    }
}

fn limits() -> JointLimits {
    JointLimits::lwr4(600f64.to_radians())
}

/// One robot cycle and one controller tick on it.
fn cycle(c: &mut Controller, link: &mut FriLink<SimTransport>, env: &mut NoEnv) {
    link.wait_for_measurement().unwrap();
    c.tick(1e-3, 0, env, link);
}

fn setup() -> (Controller, FriLink<SimTransport>, NoEnv) {
    let home: [f64; 7] = std::array::from_fn(|j| reach_standin::HOME_DEG[j].to_radians());
    let params = SimParams {
        sample_time: 1e-3,
        bandwidth_hz: 20.0,
        damping: 1.0,
        delay_cycles: 0,
        quantum: 0.0,
        limits: limits(),
        noise_std: 0.0,
        seed: 1,
        cycles_to_cmd: 20,
        start_quality: Quality::Bad,
        misses_to_mon: 3,
        min_quality: Quality::Unacceptable,
        home,
        step_tolerance: 1.5,
        handshake: Default::default(),
    };
    let transport = SimTransport {
        robot: FriRobot::new(params),
        answer: None,
        answers: Vec::with_capacity(20_000),
        last_power: 0,
        waiting: false,
    };
    (crate::standin_controller(limits()), FriLink::new(transport), NoEnv(Some(EnvUpdate::new(0, 1, &[0.9, 0.55]))))
}

/// The largest step between consecutive answers the robot executed (answers to measurements
/// with the drives on), against its limit of one cycle at the velocity limit.
fn largest_step_ratio(answers: &[(u16, [f32; 7])]) -> f64 {
    let l = limits();
    answers
        .windows(2)
        .filter(|w| w[1].0 != 0)
        .flat_map(|w| (0..7).map(move |j| f64::from((w[1].1[j] - w[0].1[j]).abs()) / (l.vel_max[j] * 1e-3)))
        .fold(0.0, f64::max)
}

#[test]
fn drives_off_mid_movement_mirror_the_held_pose_fault_and_resume_without_a_jump() {
    let (mut c, mut link, mut env) = setup();
    for _ in 0..100 {
        cycle(&mut c, &mut link, &mut env);
    }
    assert!(link.is_commanding() && link.drives_on());
    assert_eq!(c.command(RtCommand::Start).0, Ok("running"));
    for _ in 0..1500 {
        cycle(&mut c, &mut link, &mut env);
    }
    assert_eq!(c.state(), ControllerState::Running);
    let moving_from = link.transport_mut().answers.len();

    // Off for 1 s: the brakes hold; the controller faults and mirrors, without allocating.
    link.transport_mut().robot.set_drives(false);
    let held = *link.transport_mut().robot.joints();
    let mut allocations = 0;
    for k in 0..1000 {
        // The robot's cycle (lwr-sim's statistics allocate) apart from the tick's.
        link.wait_for_measurement().unwrap();
        allocations += alloc::count_in(|| {
            c.tick(1e-3, 0, &mut env, &mut link);
        });
        assert!(!link.drives_on());
        assert_eq!(c.state(), ControllerState::Fault, "tick {k} of the drives off");
        for (s, h) in c.setpoint().iter().zip(&held) {
            assert_eq!(*s, f64::from(*h as f32), "tick {k}: the setpoint is the measured pose");
        }
    }
    assert_eq!(allocations, 0, "ticks with the drives off allocate");
    let cause = c.telemetry().last_fault;
    assert_eq!(cause.code, FaultCode::DrivesOff as u32);
    assert!(cause.describe().contains("drives went off"), "{}", cause.describe());
    assert_eq!(c.command(RtCommand::Reset).0, Ok("ready, holding the measured pose"));
    assert_eq!(c.command(RtCommand::Start).0, Err(Refusal::DrivesOff));
    let t = link.transport_mut();
    let off: Vec<_> = t.answers[moving_from..].iter().filter(|a| a.0 == 0).collect();
    assert_eq!(off.len(), 1000);
    for (_, a) in off {
        for j in 0..7 {
            assert!((f64::from(a[j]) - held[j]).abs() < 1e-6, "joint {j}: answered {} for {}", a[j], held[j]);
        }
    }
    assert_eq!((t.robot.state(), t.robot.mon_reason), (FriState::Cmd, MonReason::None));

    // Back on: the command is the held pose at rest, the robot stays in CMD, and a new
    // start runs within the limits.
    t.robot.set_drives(true);
    for _ in 0..200 {
        cycle(&mut c, &mut link, &mut env);
    }
    assert_eq!(c.state(), ControllerState::Ready);
    assert_eq!(c.command(RtCommand::Start).0, Ok("running"));
    let phase = c.telemetry().phase;
    for _ in 0..2000 {
        cycle(&mut c, &mut link, &mut env);
    }
    assert_eq!(c.state(), ControllerState::Running);
    assert!(c.telemetry().phase > phase, "the new movement runs");
    let t = link.transport_mut();
    assert_eq!((t.robot.state(), t.robot.mon_reason), (FriState::Cmd, MonReason::None), "{:?}", t.robot.limit_detail);
    let ratio = largest_step_ratio(&t.answers);
    assert!(ratio <= 1.0 + 1e-3, "a step of {ratio} × the velocity limit's per cycle");
    assert!(t.robot.joints().iter().zip(&held).any(|(q, h)| (q - h).abs() > 1e-3), "the arm moves again");
}

/// Drives off in Ready: no fault (nothing moves), the setpoint mirrors, a start is refused
/// naming the drives; back on, a start runs.
#[test]
fn drives_off_at_rest_refuse_a_start_and_do_not_fault() {
    let (mut c, mut link, mut env) = setup();
    for _ in 0..100 {
        cycle(&mut c, &mut link, &mut env);
    }
    link.transport_mut().robot.set_drives(false);
    for _ in 0..50 {
        cycle(&mut c, &mut link, &mut env);
    }
    assert_eq!(c.state(), ControllerState::Ready);
    assert_eq!(c.telemetry().faults, 0);
    assert_eq!(c.command(RtCommand::Start).0, Err(Refusal::DrivesOff));
    link.transport_mut().robot.set_drives(true);
    cycle(&mut c, &mut link, &mut env);
    assert_eq!(c.command(RtCommand::Start).0, Ok("running"));
}
