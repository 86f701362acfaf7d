//! The injected drives-off window (`faults.drives_off_at`, `faults.drives_off_for`,
//! `faults.drives_off_from` in `config/lwr-sim.toml`; decision 0053): the drives switch off
//! once, `at` after a trigger, and back on `for` later, counted in the robot's own cycles
//! (one sample time each, so simulated time in lockstep), never on the wall clock. While
//! they are off the arm reports `power = 0` and holds ([`FriRobot::set_drives`]).
//!
//! [`DrivesFault`] also watches what the remote answers while the drives are off: every
//! answer to a measurement that said `power = 0` is compared with the held pose, the
//! `cmdJntPos + cmdJntPosFriOffset` the remote must mirror (facts §2.3). The summary line
//! reports the count and the largest deviation.

use reblend_lwr::fri::{Cmd, FriState, MOVING_INT, Msr};

use crate::arm::FriRobot;

/// From when the window is counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DrivesFrom {
    /// The interface's first cycle (`friOpen`).
    Open,
    /// The first cycle in command mode (`friStart` granted).
    Cmd,
    /// The first answer that says the remote executes a movement
    /// (`$FRI_FRM_INT[MOVING_INT]` = 1, reblendd's flag while Running): so a test switches
    /// the drives off a known time into a movement, whatever the start-up took.
    Moving,
}

impl DrivesFrom {
    /// Parses `faults.drives_off_from` (`key` names the setting in errors).
    pub fn parse(key: &str, v: &str) -> Result<Self, String> {
        match v {
            "open" => Ok(Self::Open),
            "cmd" => Ok(Self::Cmd),
            "moving" => Ok(Self::Moving),
            other => Err(format!("{key} = {other:?}: expected \"open\", \"cmd\" or \"moving\"")),
        }
    }
}

/// One drives-off window, as configured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrivesWindow {
    /// What starts the count.
    pub from: DrivesFrom,
    /// The drives go off this long after the trigger \[s\].
    pub at: f64,
    /// They stay off this long \[s\] (at least one sample time).
    pub duration: f64,
}

/// The window's schedule and what the remote answered while the drives were off.
#[derive(Debug, Clone, Default)]
pub struct DrivesFault {
    /// Off at this cycle after the trigger, on again at `on` (`None`: no window).
    cycles: Option<(u64, u64)>,
    from: Option<DrivesFrom>,
    /// Cycles since the trigger (`None`: not yet triggered).
    since: Option<u64>,
    /// The last measurement sent said `power = 0`.
    last_off: bool,
    /// Measurements sent with `power = 0`.
    pub off_cycles: u64,
    /// Answers to them.
    pub off_answers: u64,
    /// The largest |answer − held pose| over those answers \[rad\].
    pub off_answer_dev: f64,
}

impl DrivesFault {
    /// The schedule of `window` at sample time `t` \[s\] (`None`: the drives stay on).
    pub fn new(window: Option<DrivesWindow>, t: f64) -> Self {
        let cycles = window.map(|w| {
            let off = (w.at / t).round() as u64;
            (off, off + ((w.duration / t).round() as u64).max(1))
        });
        Self { cycles, from: window.map(|w| w.from), ..Default::default() }
    }

    /// Before the robot's cycle: checks `answer` (to the last measurement) against the held
    /// pose if that measurement said the drives were off, advances the schedule and
    /// switches the drives. Returns the switch made this cycle (`Some(false)`: off).
    pub fn before_cycle(&mut self, answer: Option<&Cmd>, robot: &mut FriRobot) -> Option<bool> {
        if self.last_off
            && let Some(c) = answer
        {
            self.off_answers += 1;
            for (v, q) in c.jnt_pos.iter().zip(robot.joints()) {
                self.off_answer_dev = self.off_answer_dev.max((f64::from(*v) - q).abs());
            }
        }
        let ((off, on), from) = (self.cycles?, self.from?);
        let triggered = match from {
            DrivesFrom::Open => true,
            DrivesFrom::Cmd => robot.state() == FriState::Cmd,
            DrivesFrom::Moving => answer.is_some_and(|c| c.krl.int[MOVING_INT] == 1),
        };
        let k = match self.since {
            Some(k) => k + 1,
            None if triggered => 0,
            None => return None,
        };
        self.since = Some(k);
        let switch = if k == off {
            Some(false)
        } else if k == on {
            Some(true)
        } else {
            None
        };
        if let Some(on) = switch {
            robot.set_drives(on);
        }
        switch
    }

    /// After the robot's cycle: what `msr` says of the drives.
    pub fn after_cycle(&mut self, msr: &Msr) {
        self.last_off = msr.power == 0;
        self.off_cycles += u64::from(self.last_off);
    }

    /// The summary line's fields.
    pub fn summary(&self) -> String {
        format!(
            " drives_off_cycles {} drives_off_answers {} drives_off_answer_dev_rad {:.6}",
            self.off_cycles, self.off_answers, self.off_answer_dev
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::MonReason;
    use crate::arm::tests::{answer, in_cmd, params};

    /// The mirrored command of `m` moved by `d` on every joint.
    fn moved(m: &Msr, d: f32) -> [f32; 7] {
        std::array::from_fn(|j| m.cmd_jnt_pos[j] + m.cmd_jnt_pos_fri_offset[j] + d)
    }

    /// Drives off mid-movement: power 0, the joints frozen where they were, velocity zero,
    /// the state still CMD and the KRL command reporting the held pose; commands are not
    /// executed and not limit-checked. Back on: a command at the held pose is accepted and
    /// tracked, and one far from it (the remote streamed on) trips the step limit.
    #[test]
    fn with_the_drives_off_the_arm_holds_ignores_commands_and_back_on_a_jump_trips_the_limit() {
        for jump in [false, true] {
            let (mut r, mut m) = in_cmd();
            // Move at 1 mrad per cycle for 50 cycles: the joints have velocity.
            for k in 0..50u16 {
                let c = answer(&m, 400 + k, Some(moved(&m, 0.001)));
                m = r.cycle(Some((&c, 0.0002)));
            }
            r.set_drives(false);
            let held = *r.joints();
            let mut target = moved(&m, 0.0);
            for k in 0..200u16 {
                // A remote that streams on while the drives are off: 1 mrad per cycle.
                for t in &mut target {
                    *t += 0.001;
                }
                let c = answer(&m, 500 + k, Some(target));
                m = r.cycle(Some((&c, 0.0002)));
                assert_eq!((m.state, m.power, r.mon_reason), (FriState::Cmd, 0, MonReason::None));
                assert_eq!(r.joints(), &held, "the brakes hold");
                for (j, h) in held.iter().enumerate() {
                    assert_eq!(m.msr_jnt_pos[j], *h as f32);
                    let krl = m.cmd_jnt_pos[j] + m.cmd_jnt_pos_fri_offset[j];
                    assert!((f64::from(krl) - h).abs() < 1e-6, "the KRL command is the held pose");
                }
            }
            r.set_drives(true);
            let c = if jump { answer(&m, 900, Some(target)) } else { answer(&m, 900, None) };
            m = r.cycle(Some((&c, 0.0002)));
            assert_eq!(m.power, 0x7F);
            if jump {
                assert_eq!((m.state, r.mon_reason), (FriState::Mon, MonReason::Limits));
                let (_, step, allowed) = r.limit_detail.unwrap();
                assert!(step.abs() > 0.19 && allowed < 0.01, "{step} vs {allowed}");
            } else {
                assert_eq!(m.state, FriState::Cmd);
                for k in 0..300u16 {
                    let c = answer(&m, 901 + k, Some(moved(&m, 0.0005)));
                    m = r.cycle(Some((&c, 0.0002)));
                }
                assert_eq!(m.state, FriState::Cmd, "{:?}", r.limit_detail);
                assert!(r.joints()[0] > held[0] + 0.1, "the arm moves again");
            }
        }
    }

    /// Off `at` after the first moving answer, on `for` later, in cycles; the held pose is
    /// what a mirroring remote answers (deviation 0), and a remote that streams on is seen.
    #[test]
    fn the_window_opens_and_closes_in_robot_cycles_after_the_trigger() {
        let (mut r, mut m) = in_cmd();
        let w = DrivesWindow { from: DrivesFrom::Moving, at: 0.010, duration: 0.020 };
        let mut f = DrivesFault::new(Some(w), 0.001);
        let mut switches = Vec::new();
        for k in 0..60u16 {
            // Moving from the 5th answer on; mirroring (`answer` with no target) throughout.
            let mut c = answer(&m, 1000 + k, None);
            c.krl.int[MOVING_INT] = i32::from(k >= 5);
            if let Some(on) = f.before_cycle(Some(&c), &mut r) {
                switches.push((k, on));
            }
            m = r.cycle(Some((&c, 0.0002)));
            f.after_cycle(&m);
        }
        assert_eq!(switches, [(15, false), (35, true)]);
        assert_eq!((f.off_cycles, f.off_answers), (20, 20));
        assert!(f.off_answer_dev < 1e-6, "a mirroring remote: {}", f.off_answer_dev);
        assert_eq!(m.power, 0x7F);

        // A remote that commands something else while the drives are off is measured.
        let mut f = DrivesFault::new(Some(DrivesWindow { from: DrivesFrom::Open, ..w }), 0.001);
        for k in 0..20u16 {
            let mut c = answer(&m, 2000 + k, None);
            c.jnt_pos[2] += 0.01;
            f.before_cycle(Some(&c), &mut r);
            m = r.cycle(None);
            f.after_cycle(&m);
        }
        assert!((f.off_answer_dev - 0.01).abs() < 1e-4, "{}", f.off_answer_dev);
    }

    /// Counted from friStart: nothing happens in MON, the drives go off `at` after CMD.
    #[test]
    fn the_cmd_trigger_counts_from_the_first_cycle_in_command_mode() {
        let mut r = FriRobot::new(params());
        let mut m = r.cycle(None);
        let w = DrivesWindow { from: DrivesFrom::Cmd, at: 0.005, duration: 0.001 };
        let mut f = DrivesFault::new(Some(w), 0.001);
        let (mut first_cmd, mut switches) = (None, Vec::new());
        for k in 0..300u16 {
            let c = answer(&m, k, None);
            if let Some(on) = f.before_cycle(Some(&c), &mut r) {
                switches.push((k, on));
            }
            m = r.cycle(Some((&c, 0.0002)));
            f.after_cycle(&m);
            if m.state == FriState::Cmd && first_cmd.is_none() {
                first_cmd = Some(k);
            }
        }
        // The robot entered CMD in cycle k; the next one is the count's first.
        let k = first_cmd.expect("reached CMD");
        assert_eq!(switches, [(k + 6, false), (k + 7, true)]);
        assert_eq!(f.off_cycles, 1);
    }

    #[test]
    fn without_a_window_nothing_switches() {
        let (mut r, m) = in_cmd();
        let mut f = DrivesFault::new(None, 0.001);
        let c = answer(&m, 7, None);
        assert_eq!(f.before_cycle(Some(&c), &mut r), None);
        assert!(r.drives_on());
        assert_eq!(f.summary(), " drives_off_cycles 0 drives_off_answers 0 drives_off_answer_dev_rad 0.000000");
    }
}
