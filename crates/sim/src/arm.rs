//! The simulated LWR 4+ behind FRI 1.x semantics (facts §2), one [`FriRobot::cycle`] per
//! sample time. The robot is the clock master: every cycle it takes the remote's answer to
//! the previous measurement (if one came), updates its statistics over the last 100
//! packets, its quality and its FRI state, steps the joints, and produces the next
//! measurement.
//!
//! **KRL side, emulated** ([`crate::krl`], under `handshake`: reblend's own by default,
//! `krl/reblend.src`): the program calls `friOpen` at start (OFF → MON); the remote asks for
//! command mode by writing `$FRI_FRM_INT[1] = 1` (`cmd.krl.int[0]`) and for monitor mode
//! with `2`; the program calls `friStart` once it has seen the request and `cycles_to_cmd`
//! consecutive cycles at `start_quality`, and `friStop` on request 2. It acknowledges the
//! request it carried out in `$FRI_TO_INT[1]` (`msr.krl.int[0]`). The other presets move
//! the slot and the values (`reblend_lwr::fri::Preset`).
//!
//! **Quality** — the facts doc's proposal (§2.4), an assumption, not KUKA's numbers: PERFECT
//! if answer rate ≥ 0.99, mean latency < 0.5 T and jitter < 0.25 T; OK if answer rate ≥ 0.95;
//! BAD if ≥ 0.8; else UNACCEPTABLE. CMD drops to MON below `min_quality` (default OK).
//!
//! **Joints** — what an LWR 4+ in FRI joint position control shows, by the model of
//! decision 54 (its parameters are assumptions, stated there with their reasons): each joint
//! tracks the command it received `delay_cycles` cycles ago as a second-order system of
//! natural frequency `bandwidth_hz` and damping ratio `damping` (below 1: it overshoots a
//! step), within the velocity and acceleration limits, integrated in sub-steps. The
//! measured position is the true one plus seeded Gaussian noise (`noise_std`), rounded to
//! the encoder's resolution (`quantum`): deterministic for a seed. Every one of these can
//! be set to exact (damping 1, delay 0, noise 0, quantum 0) where a test needs it.
//!
//! **Rest** (decision 58): a joint loop in floating point creeps onto a held command for
//! ever, so its state would carry every earlier movement in its last bits. Once the command
//! has been the same for the whole delay line and every joint is within [`REST_Q`] of it
//! moving slower than [`REST_V`], the arm *is* at rest: exactly on the command, velocity
//! zero. A movement started from rest then depends only on the command and not on what the
//! arm did before; [`FriRobot::restart_noise`] does the same for the encoders' noise.

use crate::krl::{KrlAction, KrlEvent, KrlProgram};
use reblend_lwr::fri::{self, Cmd, FriState, Handshake, Msr, Quality};
use reblend_lwr::kinematics;
use reblend_lwr::limits::JointLimits;
use reblend_maths::rng::Rng;

pub use reblend_lwr::fri::request;

/// Why the robot left command mode (last reason, for logs and tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MonReason {
    /// Still in CMD or never entered it.
    None,
    /// The remote asked (`friStop`).
    Requested,
    /// Quality fell below the configured level.
    Quality,
    /// A run of missing answers.
    Misses,
    /// A command beyond the limits.
    Limits,
}

/// Simulator parameters.
#[derive(Debug, Clone)]
pub struct SimParams {
    /// Sample time T \[s\] (1–100 ms).
    pub sample_time: f64,
    /// Natural frequency of each joint's position loop \[Hz\].
    pub bandwidth_hz: f64,
    /// Damping ratio of each joint's position loop (1: critically damped, no overshoot).
    pub damping: f64,
    /// Cycles between a command's arrival and the position loop acting on it (at most
    /// [`MAX_DELAY_CYCLES`]).
    pub delay_cycles: usize,
    /// Encoder resolution: measured positions are multiples of it \[rad\] (0 = exact).
    pub quantum: f64,
    /// Joint limits (position, velocity, acceleration).
    pub limits: JointLimits,
    /// Sensor noise standard deviation \[rad\] (0 = none).
    pub noise_std: f64,
    /// Seed of the noise.
    pub seed: u64,
    /// Consecutive cycles at `start_quality` or better before `friStart` is granted.
    pub cycles_to_cmd: u32,
    /// Quality `friStart` requires (PERFECT by default, as S6 waits for).
    pub start_quality: Quality,
    /// Consecutive missing answers that drop CMD to MON (1 is always bridged).
    pub misses_to_mon: u32,
    /// Lowest quality at which CMD continues.
    pub min_quality: Quality,
    /// Joint pose at start \[rad\].
    pub home: [f64; 7],
    /// A command may move a joint at most this factor × `vel_max × T` per cycle since the
    /// last accepted command.
    pub step_tolerance: f64,
    /// The command-mode convention the emulated KRL program follows.
    pub handshake: Handshake,
}

const WINDOW: usize = 100;

/// Within this of a held command \[rad\] (and slower than [`REST_V`]) the arm comes to rest
/// on it exactly: far below the encoder's resolution (8.7e-6 rad by default), 0.1 nm at a
/// metre's reach.
pub const REST_Q: f64 = 1e-10;
/// Slower than this \[rad/s\] (and within [`REST_Q`]) the arm comes to rest.
pub const REST_V: f64 = 1e-8;

/// The longest transport delay of the joint loop [`SimParams::delay_cycles`] may ask for.
pub const MAX_DELAY_CYCLES: usize = 16;

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct FriRobot {
    p: SimParams,
    state: FriState,
    quality: Quality,
    seq: u16,
    refl: u16,
    answered: [bool; WINDOW],
    latency: [f64; WINDOW],
    filled: usize,
    at: usize,
    miss_counter: u32,
    miss_run: u32,
    good_run: u32,
    krl: KrlProgram,
    q: [f64; 7],
    dq: [f64; 7],
    q_cmd: [f64; 7],
    q_krl: [f64; 7],
    last_delta: [f64; 7],
    /// The commands of the last cycles, newest at `delayed_at`: the loop acts on the one
    /// `delay_cycles` old.
    delayed: [[f64; 7]; MAX_DELAY_CYCLES + 1],
    delayed_at: usize,
    time: f64,
    rng: Rng,
    /// The drives are powered (see [`FriRobot::set_drives`]).
    drives_on: bool,
    /// Why the robot last left CMD.
    pub mon_reason: MonReason,
    /// The last limit violation: (joint, commanded step \[rad\], allowed step \[rad\]).
    pub limit_detail: Option<(usize, f64, f64)>,
    /// Datagrams the robot rejected (counted by the binary's receiver).
    pub rejected: fri::RejectCounts,
}

impl FriRobot {
    /// A robot at `home`, interface OFF (the first cycle opens it).
    pub fn new(p: SimParams) -> Self {
        let home = p.home;
        let rng = Rng::new(p.seed);
        let krl = KrlProgram::new(p.handshake);
        Self {
            p,
            state: FriState::Off,
            quality: Quality::Unacceptable,
            seq: 0,
            refl: 0,
            answered: [false; WINDOW],
            latency: [0.0; WINDOW],
            filled: 0,
            at: 0,
            miss_counter: 0,
            miss_run: 0,
            good_run: 0,
            krl,
            q: home,
            dq: [0.0; 7],
            q_cmd: home,
            q_krl: home,
            last_delta: [0.0; 7],
            delayed: [home; MAX_DELAY_CYCLES + 1],
            delayed_at: 0,
            time: 0.0,
            rng,
            drives_on: true,
            mon_reason: MonReason::None,
            limit_detail: None,
            rejected: fri::RejectCounts::default(),
        }
    }

    /// FRI state.
    pub fn state(&self) -> FriState {
        self.state
    }

    /// Quality.
    pub fn quality(&self) -> Quality {
        self.quality
    }

    /// True joint positions (without sensor noise) \[rad\].
    pub fn joints(&self) -> &[f64; 7] {
        &self.q
    }

    /// The joint command in force \[rad\].
    pub fn command(&self) -> &[f64; 7] {
        &self.q_cmd
    }

    /// Switches the drives off or on (injected: `crate::drives`). Off, the brakes hold the
    /// joints where they are (frozen at once, velocity zero), the measurement says
    /// `power = 0`, and commands are neither executed nor checked against the limits; the
    /// FRI state stays as it was (CMD stays CMD, as on a KRC) and the KRL command
    /// (`cmdJntPos + cmdJntPosFriOffset`) reports the held pose, which the remote mirrors.
    /// On again, the command in force is the held pose: the next command is checked
    /// against it, so one far from it trips the step limit ([`MonReason::Limits`]).
    pub fn set_drives(&mut self, on: bool) {
        if !on && self.drives_on {
            self.q_cmd = self.q;
            if self.state != FriState::Cmd {
                self.q_krl = self.q;
            }
            self.dq = [0.0; 7];
            self.last_delta = [0.0; 7];
            // Nothing sent before the brakes closed is acted on when they open.
            self.delayed = [self.q; MAX_DELAY_CYCLES + 1];
        }
        self.drives_on = on;
    }

    /// The drives are powered.
    pub fn drives_on(&self) -> bool {
        self.drives_on
    }

    /// What the KRL program called in the last cycle, if anything (for the log).
    pub fn krl_event(&self) -> Option<KrlEvent> {
        self.krl.event()
    }

    /// Sequence number of the last measurement sent.
    pub fn last_seq(&self) -> u16 {
        self.seq
    }

    fn stats(&self) -> fri::Statistics {
        let n = self.filled.max(1);
        let answered = self.answered[..self.filled].iter().filter(|a| **a).count();
        let lats: Vec<f64> = (0..self.filled).filter(|&i| self.answered[i]).map(|i| self.latency[i]).collect();
        let mean = if lats.is_empty() { 0.0 } else { lats.iter().sum::<f64>() / lats.len() as f64 };
        let jitter =
            if lats.is_empty() { 0.0 } else { lats.iter().map(|l| (l - mean).abs()).sum::<f64>() / lats.len() as f64 };
        let rate = answered as f64 / n as f64;
        fri::Statistics {
            answer_rate: rate as f32,
            latency: mean as f32,
            jitter: jitter as f32,
            miss_rate: (1.0 - rate) as f32,
            miss_counter: self.miss_counter,
        }
    }

    fn grade(&self, s: &fri::Statistics) -> Quality {
        let t = self.p.sample_time as f32;
        if self.filled < WINDOW.min(10) {
            return Quality::Unacceptable; // too little history to judge
        }
        if s.answer_rate >= 0.99 && s.latency < 0.5 * t && s.jitter < 0.25 * t {
            Quality::Perfect
        } else if s.answer_rate >= 0.95 {
            Quality::Ok
        } else if s.answer_rate >= 0.8 {
            Quality::Bad
        } else {
            Quality::Unacceptable
        }
    }

    fn enter_mon(&mut self, why: MonReason) {
        self.state = FriState::Mon;
        self.mon_reason = why;
        self.good_run = 0; // friStart again only after a fresh run of good cycles
        self.q_krl = self.q;
        self.q_cmd = self.q; // hold where the arm is
        self.delayed = [self.q; MAX_DELAY_CYCLES + 1];
        self.last_delta = [0.0; 7];
    }

    /// One sample time. `answer`: the remote's CMD answering the previous measurement, with
    /// its latency \[s\] (receipt − send of that measurement); `None` if none came in time.
    pub fn cycle(&mut self, answer: Option<(&Cmd, f64)>) -> Msr {
        let t = self.p.sample_time;
        if self.state == FriState::Off {
            self.state = FriState::Mon; // friOpen
        } else {
            // The answer (or its absence) to the previous measurement.
            self.answered[self.at] = answer.is_some();
            self.latency[self.at] = answer.map_or(0.0, |a| a.1);
            self.at = (self.at + 1) % WINDOW;
            self.filled = (self.filled + 1).min(WINDOW);
            match answer {
                Some((cmd, _)) => {
                    // Cycles since the last accepted command: the remote kept ticking through
                    // missed answers, so its command may legitimately be that many steps on.
                    let gap = f64::from(self.miss_run + 1);
                    self.miss_run = 0;
                    self.refl = cmd.header.send_seq;
                    self.krl.read(cmd);
                    if self.state == FriState::Cmd && self.drives_on {
                        let mut ok = true;
                        for j in 0..7 {
                            let v = f64::from(cmd.jnt_pos[j]);
                            let max_step = self.p.step_tolerance * self.p.limits.vel_max[j] * t * gap;
                            let fine = v >= self.p.limits.pos_min[j]
                                && v <= self.p.limits.pos_max[j]
                                && (v - self.q_cmd[j]).abs() <= max_step;
                            if !fine && ok {
                                self.limit_detail = Some((j, v - self.q_cmd[j], max_step));
                            }
                            ok &= fine;
                        }
                        if ok {
                            for j in 0..7 {
                                let v = f64::from(cmd.jnt_pos[j]);
                                self.last_delta[j] = v - self.q_cmd[j];
                                self.q_cmd[j] = v;
                            }
                        } else {
                            self.enter_mon(MonReason::Limits);
                        }
                    }
                }
                None => {
                    self.miss_run += 1;
                    self.miss_counter += 1;
                    if self.state == FriState::Cmd {
                        if self.miss_run >= self.p.misses_to_mon.max(2) {
                            self.enter_mon(MonReason::Misses);
                        } else if self.miss_run == 1 {
                            for j in 0..7 {
                                self.q_cmd[j] += self.last_delta[j]; // bridge one dropout
                            }
                        }
                    }
                }
            }
        }
        let stats = self.stats();
        self.quality = self.grade(&stats);
        // Consecutive cycles at `start_quality` or better (this ignored start_quality and
        // required PERFECT until the e2e tests ran on a loaded machine).
        self.good_run =
            if self.quality >= self.p.start_quality && self.state != FriState::Off { self.good_run + 1 } else { 0 };
        match self.krl.decide(self.state, self.good_run >= self.p.cycles_to_cmd) {
            Some(KrlAction::Start) => {
                self.state = FriState::Cmd; // friStart
                self.mon_reason = MonReason::None;
                self.q_krl = self.q_cmd;
            }
            Some(KrlAction::Stop) if self.state == FriState::Cmd => self.enter_mon(MonReason::Requested),
            _ if self.state == FriState::Cmd && self.quality < self.p.min_quality => self.enter_mon(MonReason::Quality),
            _ => {}
        }
        if self.drives_on {
            self.step_joints(t);
        }
        self.time += t;
        let mut m = self.measurement(stats);
        self.krl.write(&mut m);
        m
    }

    fn step_joints(&mut self, t: f64) {
        // The command enters the delay line; the loop tracks the one `delay_cycles` old.
        let n = self.delayed.len();
        self.delayed_at = (self.delayed_at + 1) % n;
        self.delayed[self.delayed_at] = self.q_cmd;
        let delay = self.p.delay_cycles.min(MAX_DELAY_CYCLES);
        let reference = self.delayed[(self.delayed_at + n - delay) % n];
        let w = std::f64::consts::TAU * self.p.bandwidth_hz;
        let zeta = self.p.damping;
        let sub = 10;
        let h = t / sub as f64;
        for _ in 0..sub {
            for (j, r) in reference.iter().enumerate() {
                let a = (w * w * (r - self.q[j]) - 2.0 * zeta * w * self.dq[j])
                    .clamp(-self.p.limits.acc_max[j], self.p.limits.acc_max[j]);
                self.dq[j] = (self.dq[j] + a * h).clamp(-self.p.limits.vel_max[j], self.p.limits.vel_max[j]);
                self.q[j] = (self.q[j] + self.dq[j] * h).clamp(self.p.limits.pos_min[j], self.p.limits.pos_max[j]);
            }
        }
        let held = self.delayed.iter().all(|c| *c == reference);
        let near = (0..7).all(|j| (reference[j] - self.q[j]).abs() <= REST_Q && self.dq[j].abs() <= REST_V);
        if held && near {
            self.q = reference;
            self.dq = [0.0; 7];
        }
    }

    /// The arm is at rest (see the module doc): exactly on a command held for the whole
    /// delay line, velocity zero.
    pub fn at_rest(&self) -> bool {
        self.dq == [0.0; 7] && self.delayed.iter().all(|c| *c == self.q)
    }

    /// Restarts the encoders' noise from `joints.seed` and the pose the arm is at: called
    /// as a movement starts from rest, the noise it is measured with then depends only on
    /// the seed and where it starts, not on how many cycles came before.
    pub fn restart_noise(&mut self) {
        let mut h = self.p.seed;
        for q in self.q {
            h = (h ^ q.to_bits()).wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(29);
        }
        self.rng = Rng::new(h);
    }

    /// A joint position as the encoder reports it: noise added, rounded to the resolution.
    fn sensed(&mut self, q: f64) -> f64 {
        let noisy = if self.p.noise_std > 0.0 { q + self.p.noise_std * self.rng.normal() } else { q };
        if self.p.quantum > 0.0 { (noisy / self.p.quantum).round() * self.p.quantum } else { noisy }
    }

    fn measurement(&mut self, stat: fri::Statistics) -> Msr {
        self.seq = self.seq.wrapping_add(1);
        let mut m = Msr { stat, state: self.state, quality: self.quality, ..Default::default() };
        m.header = fri::Header { send_seq: self.seq, refl_seq: self.refl };
        m.timestamp = self.time as f32;
        m.desired_msr_sample_time = self.p.sample_time as f32;
        m.desired_cmd_sample_time = self.p.sample_time as f32;
        m.power = if self.drives_on { 0x7F } else { 0 };
        m.control = fri::Control::Position as u16;
        for j in 0..7 {
            m.msr_jnt_pos[j] = self.sensed(self.q[j]) as f32;
            m.cmd_jnt_pos[j] = self.q_krl[j] as f32;
            m.cmd_jnt_pos_fri_offset[j] =
                if self.state == FriState::Cmd { (self.q_cmd[j] - self.q_krl[j]) as f32 } else { 0.0 };
            m.temperature[j] = 30.0;
        }
        let pose = kinematics::forward(&self.q);
        m.msr_cart_pos = kinematics::to_fri_frame(&pose);
        m.cmd_cart_pos = kinematics::to_fri_frame(&kinematics::forward(&self.q_cmd));
        m.jacobian = kinematics::to_fri_jacobian(&kinematics::jacobian(&self.q));
        m
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use reblend_lwr::fri::Preset;

    /// An exact arm (no lag, delay or noise) behind a strict FRI front: the unit tests' robot.
    pub(crate) fn params() -> SimParams {
        SimParams {
            sample_time: 0.001,
            bandwidth_hz: 20.0,
            damping: 1.0,
            delay_cycles: 0,
            quantum: 0.0,
            limits: JointLimits::lwr4(300f64.to_radians()),
            noise_std: 0.0,
            seed: 1,
            cycles_to_cmd: 100,
            start_quality: Quality::Perfect,
            misses_to_mon: 3,
            min_quality: Quality::Ok,
            home: [0.0, 0.5, 0.0, -1.2, 0.0, 0.6, 0.0],
            step_tolerance: 1.5,
            handshake: Handshake::default(),
        }
    }

    /// A perfect remote: mirrors in MON, requests CMD, commands `target(k)` once commanding.
    pub(crate) fn answer(m: &Msr, seq: u16, target: Option<[f32; 7]>) -> Cmd {
        let mut c = Cmd { header: fri::Header { send_seq: seq, refl_seq: m.header.send_seq }, ..Default::default() };
        c.krl.int[0] = request::CMD;
        for j in 0..7 {
            c.jnt_pos[j] = match (m.state, target) {
                (FriState::Cmd, Some(t)) => t[j],
                _ => m.cmd_jnt_pos[j] + m.cmd_jnt_pos_fri_offset[j],
            };
        }
        c
    }

    #[test]
    fn opens_reaches_cmd_after_perfect_cycles_and_tracks() {
        let mut r = FriRobot::new(params());
        let mut m = r.cycle(None);
        assert_eq!(m.state, FriState::Mon);
        let mut entered = None;
        let target = [0.1f32, 0.6, 0.0, -1.1, 0.0, 0.5, 0.1];
        for k in 0..2000u16 {
            let c = answer(&m, k, if k > 300 { Some(step_toward(&m, &target)) } else { None });
            m = r.cycle(Some((&c, 0.0002)));
            if m.state == FriState::Cmd && entered.is_none() {
                entered = Some(k);
            }
        }
        let k = entered.expect("reached CMD");
        assert!((100..=120).contains(&k), "CMD granted after {k} cycles");
        assert_eq!(m.quality, Quality::Perfect);
        for (j, (q, t)) in r.joints().iter().zip(&target).enumerate() {
            assert!((q - f64::from(*t)).abs() < 1e-3, "joint {j} did not track");
        }
    }

    /// A robot answered perfectly for 300 cycles: in CMD.
    pub(crate) fn in_cmd() -> (FriRobot, Msr) {
        let mut r = FriRobot::new(params());
        let mut m = r.cycle(None);
        for k in 0..300u16 {
            let c = answer(&m, k, None);
            m = r.cycle(Some((&c, 0.0002)));
        }
        assert_eq!(m.state, FriState::Cmd);
        (r, m)
    }

    fn step_toward(m: &Msr, target: &[f32; 7]) -> [f32; 7] {
        let mut out = [0.0f32; 7];
        for j in 0..7 {
            let cur = m.cmd_jnt_pos[j] + m.cmd_jnt_pos_fri_offset[j];
            out[j] = cur + (target[j] - cur).clamp(-0.0015, 0.0015);
        }
        out
    }

    #[test]
    fn one_miss_is_bridged_a_run_drops_to_mon_and_the_arm_holds() {
        let (mut r, _) = in_cmd();
        let mut m = r.cycle(None);
        assert_eq!(m.state, FriState::Cmd, "a single miss is bridged");
        let c = answer(&m, 400, None);
        m = r.cycle(Some((&c, 0.0002)));
        for _ in 0..3 {
            m = r.cycle(None);
        }
        assert_eq!((m.state, r.mon_reason), (FriState::Mon, MonReason::Misses));
        let held = *r.joints();
        for _ in 0..500 {
            m = r.cycle(None);
        }
        for (q, h) in r.joints().iter().zip(&held) {
            assert!((q - h).abs() < 1e-3, "moved in MON");
        }
        assert!(m.stat.answer_rate < 0.5 && m.quality == Quality::Unacceptable);
    }

    #[test]
    fn a_command_beyond_the_limits_drops_to_mon() {
        let (mut r, mut m) = in_cmd();
        let mut jump = answer(&m, 999, None);
        jump.jnt_pos[3] += 0.5; // far beyond one cycle at the velocity limit
        m = r.cycle(Some((&jump, 0.0002)));
        assert_eq!((m.state, r.mon_reason), (FriState::Mon, MonReason::Limits));
        // The remote keeps asking: CMD again only after a fresh run of PERFECT cycles.
        for k in 0..50u16 {
            let c = answer(&m, k, None);
            m = r.cycle(Some((&c, 0.0002)));
            assert_eq!(m.state, FriState::Mon);
        }
    }

    /// Answers that come at 0.7 T are OK, never PERFECT (latency ≥ 0.5 T): friStart is
    /// granted with `start_quality = Ok` and withheld with the default PERFECT.
    #[test]
    fn fri_start_honours_the_configured_start_quality() {
        for (start_quality, granted) in [(Quality::Ok, true), (Quality::Perfect, false)] {
            let mut r = FriRobot::new(SimParams { start_quality, ..params() });
            let mut m = r.cycle(None);
            for k in 0..1000u16 {
                let c = answer(&m, k, None);
                m = r.cycle(Some((&c, 0.0007)));
            }
            assert_eq!(m.quality, Quality::Ok);
            assert_eq!(m.state == FriState::Cmd, granted, "start_quality {start_quality:?}");
        }
    }

    #[test]
    fn late_answers_degrade_quality_and_drop_cmd() {
        let (mut r, mut m) = in_cmd();
        // Every 4th answer missing: answer rate 0.75 over the window → UNACCEPTABLE.
        for k in 0..200u16 {
            if k % 4 == 0 {
                m = r.cycle(None);
            } else {
                let c = answer(&m, k, None);
                m = r.cycle(Some((&c, 0.0002)));
            }
        }
        assert_eq!(m.state, FriState::Mon);
        assert_eq!(r.mon_reason, MonReason::Quality);
        assert!(m.quality < Quality::Ok);
    }

    /// A small step (no limit reached) overshoots by exp(−ζπ/√(1−ζ²)), the textbook
    /// figure of a second-order loop, and settles on the command.
    #[test]
    fn a_step_overshoots_as_the_damping_says_and_settles() {
        let (zeta, wn): (f64, f64) = (0.6, 10.0);
        let mut r = FriRobot::new(SimParams { bandwidth_hz: wn, damping: zeta, ..params() });
        let q0 = r.q[0];
        r.q_cmd[0] = q0 + 5e-4;
        let mut peak = 0.0f64;
        for _ in 0..1000 {
            r.step_joints(0.001);
            peak = peak.max(r.q[0] - q0);
        }
        let overshoot = peak / 5e-4 - 1.0;
        let expected = (-zeta * std::f64::consts::PI / (1.0 - zeta * zeta).sqrt()).exp();
        assert!((overshoot - expected).abs() < 0.01, "overshoot {overshoot}, expected {expected}");
        assert!((r.q[0] - q0 - 5e-4).abs() < 1e-7, "did not settle on the command");
    }

    /// The loop acts on a command `delay_cycles` cycles after it arrived.
    #[test]
    fn a_command_takes_effect_after_the_delay() {
        let mut r = FriRobot::new(SimParams { delay_cycles: 3, ..params() });
        let q0 = r.q[0];
        r.q_cmd[0] = q0 + 1e-3;
        for k in 0..3 {
            r.step_joints(0.001);
            assert_eq!(r.q[0], q0, "moved in cycle {k}, within the delay");
        }
        r.step_joints(0.001);
        assert!(r.q[0] > q0, "did not move once the delay passed");
    }

    /// Measurements are multiples of the encoder's resolution, with the configured noise.
    #[test]
    fn measurements_are_quantised_and_noisy_as_configured() {
        let quantum = 2e-5;
        let mut r = FriRobot::new(SimParams { quantum, noise_std: 1e-4, ..params() });
        let mut m = r.cycle(None);
        let truth = r.q[1];
        let (mut sum, mut sum2, n) = (0.0, 0.0, 4000);
        for k in 0..n {
            let c = answer(&m, k as u16, None);
            m = r.cycle(Some((&c, 0.0002)));
            let v = f64::from(m.msr_jnt_pos[1]);
            let steps = v / quantum;
            assert!((steps - steps.round()).abs() < 0.02, "{v} is not a multiple of {quantum}");
            sum += v - truth;
            sum2 += (v - truth) * (v - truth);
        }
        let mean = sum / f64::from(n);
        let sd = (sum2 / f64::from(n) - mean * mean).sqrt();
        assert!(mean.abs() < 1e-5, "biased: {mean}");
        assert!((sd - 1e-4).abs() < 1e-5, "noise sd {sd}, configured 1e-4 (+ the rounding's 6e-6)");
    }

    #[test]
    fn deterministic_for_a_seed() {
        let run = || {
            let mut p = params();
            p.noise_std = 1e-4;
            let mut r = FriRobot::new(p);
            let mut m = r.cycle(None);
            for k in 0..200u16 {
                let c = answer(&m, k, None);
                m = r.cycle(Some((&c, 0.0002)));
            }
            m.msr_jnt_pos
        };
        assert_eq!(run(), run());
    }

    /// Two arms of decision 54's model (lag, delay, noise, resolution) that moved
    /// differently come to rest on the same held command in exactly the same state, and the
    /// same movement from there, its noise restarted, measures and ends bit for bit alike.
    #[test]
    fn at_rest_the_arm_forgets_what_it_did_before() {
        let realistic = || {
            let mut p = params();
            (p.damping, p.delay_cycles, p.noise_std, p.quantum) = (0.7, 2, 1e-4, 1e-5);
            p.bandwidth_hz = 10.0;
            p.cycles_to_cmd = 10;
            p.limits = JointLimits::lwr4(600f64.to_radians());
            p
        };
        let drive = |r: &mut FriRobot, m: &mut Msr, seq: &mut u16, to: [f32; 7], cycles: usize| {
            // As reblendd sends a held setpoint: the same f32 every cycle once there.
            // A gentle ramp (0.2 rad/s), as the daemon's limited setpoints are.
            let mut cmd: [f32; 7] = std::array::from_fn(|j| m.cmd_jnt_pos[j] + m.cmd_jnt_pos_fri_offset[j]);
            for _ in 0..cycles {
                for j in 0..7 {
                    cmd[j] =
                        if (to[j] - cmd[j]).abs() < 2e-4 { to[j] } else { cmd[j] + 2e-4 * (to[j] - cmd[j]).signum() };
                }
                let c = answer(m, *seq, Some(cmd));
                *seq = seq.wrapping_add(1);
                *m = r.cycle(Some((&c, 0.0002)));
            }
        };
        let held = [0.05f32, 0.55, 0.02, -1.15, 0.01, 0.62, 0.03];
        let mut arms = Vec::new();
        for (detour, idle) in
            [([0.3f32, 0.8, -0.2, -0.9, 0.2, 0.3, 0.4], 0), ([-0.2, 0.3, 0.1, -1.5, -0.1, 0.9, -0.3], 777)]
        {
            let mut r = FriRobot::new(realistic());
            let mut m = r.cycle(None);
            let mut seq = 0u16;
            for _ in 0..200 {
                let c = answer(&m, seq, None);
                seq += 1;
                m = r.cycle(Some((&c, 0.0002)));
            }
            assert_eq!(m.state, FriState::Cmd);
            drive(&mut r, &mut m, &mut seq, detour, 2500);
            drive(&mut r, &mut m, &mut seq, held, 6000 + idle);
            assert!(r.at_rest(), "not at rest after {} cycles", 6000 + idle);
            assert_eq!(r.joints(), &held.map(f64::from), "exactly on the held command");
            r.restart_noise();
            let mut trace = Vec::new();
            drive(&mut r, &mut m, &mut seq, [0.1, 0.5, 0.0, -1.2, 0.0, 0.6, 0.1], 400);
            trace.push(m.msr_jnt_pos);
            arms.push((*r.joints(), trace));
        }
        assert_eq!(arms[0], arms[1], "the same movement from rest, bit for bit");
    }

    /// A remote of convention `h`, as reblendd's FRI link answers: the request its
    /// handshake gives for a remote that `wants` command mode, the mirrored KRL command.
    fn speaking(h: &Handshake, m: &Msr, seq: u16, wants: bool) -> Cmd {
        let mut c = Cmd { header: fri::Header { send_seq: seq, refl_seq: m.header.send_seq }, ..Default::default() };
        h.write(&mut c.krl, h.remote_request(wants, m.state, &m.krl));
        for j in 0..7 {
            c.jnt_pos[j] = m.cmd_jnt_pos[j] + m.cmd_jnt_pos_fri_offset[j];
        }
        c
    }

    /// `cycles` perfect answers from a remote of `remote` to a robot of `robot`: the last
    /// measurement, whether the robot was ever in CMD, whether the remote ever commanded
    /// (CMD with its program's grant, as `FriLink::is_commanding`).
    fn converse(remote: Preset, robot: Preset, cycles: u16, wants: bool) -> (FriRobot, Msr, bool, bool) {
        let mut r = FriRobot::new(SimParams { handshake: robot.handshake(), ..params() });
        let h = remote.handshake();
        let mut m = r.cycle(None);
        let (mut in_cmd, mut commanded) = (false, false);
        for k in 0..cycles {
            let c = speaking(&h, &m, k, wants);
            m = r.cycle(Some((&c, 0.0002)));
            in_cmd |= m.state == FriState::Cmd;
            commanded |= m.state == FriState::Cmd && h.granted(&m.krl);
        }
        (r, m, in_cmd, commanded)
    }

    /// Each preset's program grants command mode to a remote of its own convention after
    /// `cycles_to_cmd` good cycles, acknowledges it in its own slot, and leaves on its own
    /// stop value, acknowledging that too.
    #[test]
    fn each_preset_starts_on_its_own_request_and_stops_on_its_own_stop_value() {
        for p in Preset::ALL {
            let h = p.handshake();
            let (mut r, mut m, _, commanded) = converse(p, p, 300, true);
            assert!(commanded && m.state == FriState::Cmd, "{}: never in CMD", p.name());
            let i = h.request_index;
            match p {
                Preset::Reblend => assert_eq!(m.krl.int[0], 1),
                Preset::CentroPiaggio => assert_eq!((m.krl.int[0], m.krl.int[1]), (0, 1), "$FRI_TO_INT[2] = 1"),
                Preset::KukaFirstApp => assert_eq!(m.krl.int[0], 0, "KUKA's program acknowledges nothing"),
            }
            let c = speaking(&h, &m, 400, false);
            assert_eq!(c.krl.int[i], h.mon);
            m = r.cycle(Some((&c, 0.0002)));
            assert_eq!((m.state, r.mon_reason), (FriState::Mon, MonReason::Requested), "{}", p.name());
            let e = r.krl_event().expect("friStop called");
            assert_eq!((e.action, e.request), (KrlAction::Stop, (i + 1, h.mon)), "{}", p.name());
            if h.ack.is_some() {
                assert_eq!(m.krl.int[i], h.mon, "{}: the stop acknowledged", p.name());
            }
        }
    }

    /// Of every pair of different conventions, the remote never commands the robot, and
    /// the robot's interface never enters CMD, with one exception the conventions
    /// themselves make: Piaggio's strategy value, 10 in `$FRI_FRM_INT[1]`, is KUKA's start
    /// request, so KUKA's program calls friStart; without KUKA's program acknowledging in
    /// `$FRI_TO_INT[2]` the remote only mirrors the robot's own command.
    #[test]
    fn mismatched_presets_never_command_the_robot() {
        for remote in Preset::ALL {
            for robot in Preset::ALL.into_iter().filter(|p| *p != remote) {
                let (_, _, in_cmd, commanded) = converse(remote, robot, 1000, true);
                let pair = format!("remote {} → robot {}", remote.name(), robot.name());
                assert!(!commanded, "{pair}: commanded");
                let collision = (remote, robot) == (Preset::CentroPiaggio, Preset::KukaFirstApp);
                assert_eq!(in_cmd, collision, "{pair}");
            }
        }
    }

    /// After a fall-back to MON the acknowledging program still says started; the remote
    /// asks for friStop first (the program calls it in MON and says so), then starts again.
    #[test]
    fn after_a_fall_back_the_remote_rearms_an_acknowledging_program() {
        let h = Preset::CentroPiaggio.handshake();
        let (mut r, mut m, _, _) = converse(Preset::CentroPiaggio, Preset::CentroPiaggio, 300, true);
        for _ in 0..3 {
            m = r.cycle(None);
        }
        assert_eq!((m.state, r.mon_reason, m.krl.int[1]), (FriState::Mon, MonReason::Misses, 1));
        let (mut stopped, mut back) = (false, false);
        for k in 0..400u16 {
            let c = speaking(&h, &m, 500 + k, true);
            m = r.cycle(Some((&c, 0.0002)));
            stopped |= r.krl_event().is_some_and(|e| e.action == KrlAction::Stop);
            if m.state == FriState::Cmd {
                back = true;
                break;
            }
        }
        assert!(stopped && back, "stopped {stopped}, back in CMD {back}");
        assert_eq!(m.krl.int[1], 1);
    }

    /// Piaggio's program adopts the strategy the remote writes; lwr-sim models joint
    /// position only, so a request with another strategy is never started.
    #[test]
    fn a_piaggio_request_with_another_strategy_is_never_started() {
        let h = Handshake { strategy: Some((0, 20)), ..Preset::CentroPiaggio.handshake() };
        let mut r = FriRobot::new(SimParams { handshake: Preset::CentroPiaggio.handshake(), ..params() });
        let mut m = r.cycle(None);
        for k in 0..500u16 {
            let c = speaking(&h, &m, k, true);
            m = r.cycle(Some((&c, 0.0002)));
            assert_eq!(m.state, FriState::Mon);
        }
        assert_eq!(m.krl.int[1], 10, "still the init flag");
    }
}
