//! The robot and the environment as the controller sees them: [`RobotLink`] (and its
//! failures, [`LinkError`]), [`EnvSource`], and [`LoopbackLink`], the robot whose
//! measurement is its last setpoint.

use reblend_ipc::{EnvUpdate, FaultCode, MAX_DOF};

/// Why the robot link failed this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkError {
    /// No measurement arrived in time / the peer is gone.
    Lost,
    /// The robot is not accepting commands (FRI monitor mode, or stopped).
    NotCommanding,
    /// The transport failed.
    Io,
}

impl LinkError {
    /// The fault this link error causes.
    pub fn fault_code(self) -> FaultCode {
        match self {
            LinkError::Lost => FaultCode::RobotLost,
            LinkError::NotCommanding => FaultCode::NotCommanding,
            LinkError::Io => FaultCode::LinkIo,
        }
    }

    /// Human-readable.
    pub fn describe(self) -> &'static str {
        match self {
            LinkError::Lost => "robot link lost",
            LinkError::NotCommanding => "robot is not accepting commands",
            LinkError::Io => "robot link I/O error",
        }
    }
}

/// The robot as the controller sees it.
pub trait RobotLink {
    /// Joints of the robot.
    fn dofs(&self) -> usize;
    /// Writes the newest measured joint positions \[rad\] into `q` (length `dofs()`).
    fn try_measure(&mut self, q: &mut [f64]) -> Result<(), LinkError>;
    /// Sends a joint-position setpoint \[rad\]; `now_ns` is the controller's clock.
    fn try_send(&mut self, setpoint: &[f64], now_ns: u64) -> Result<(), LinkError>;
    /// For robot pacing: blocks until the robot's next measurement (or its timeout, a
    /// fault). Links without a clock of their own return at once.
    fn wait_for_measurement(&mut self) -> Result<(), LinkError> {
        Ok(())
    }
    /// As [`wait_for_measurement`](Self::wait_for_measurement), returning at `until_ns`
    /// (`CLOCK_MONOTONIC`) if that comes first: `Ok(true)` a measurement came, `Ok(false)`
    /// `until_ns` came first and the robot's timeout runs on (the next call goes on
    /// waiting for the same measurement), an error the timeout or a fault. The loop
    /// answers commands in between. By default, blocks as `wait_for_measurement` does.
    fn wait_for_measurement_until(&mut self, _until_ns: u64) -> Result<bool, LinkError> {
        self.wait_for_measurement().map(|()| true)
    }
    /// True if the robot executes commands now (FRI: state CMD). A start needs it; losing it
    /// while running is a fault.
    fn is_commanding(&self) -> bool {
        true
    }
    /// True while the robot's drives are powered (FRI: the newest measurement's `power` is
    /// not 0, as KUKA's and the other remotes read it; decision 0053). With them off the
    /// brakes hold the arm and it executes no command: the controller mirrors the measured
    /// pose, and a movement faults ([`FaultCode::DrivesOff`]). Links without drives: true.
    fn drives_on(&self) -> bool {
        true
    }
    /// Called once when the daemon stops (FRI: request monitor mode).
    fn release(&mut self) {}
    /// Before each send: whether the controller executes a movement now (Running). FRI
    /// links carry it in the command ([`reblend_lwr::fri::MOVING_INT`]); others ignore it.
    fn set_moving(&mut self, _moving: bool) {}
    /// For robot pacing: the robot's own cycle \[s\] (FRI: the newest measurement's
    /// `desiredMsrSampleTime`, when it lies in FRI's 1–100 ms). The robot is the clock
    /// master, so each tick steps this, whatever `loop.rate_hz` says. `None`: the link
    /// declares none (the tick steps the configured period).
    fn sample_time_s(&self) -> Option<f64> {
        None
    }
    /// How long ago (at `now_ns`, `CLOCK_MONOTONIC`) the robot sent the newest measurement,
    /// when the robot stamps its measurements on this host's clock (lwr-sim does:
    /// [`reblend_lwr::fri::STAMP_INT`]). `None` when unknown.
    fn measurement_age_ns(&self, _now_ns: u64) -> Option<u64> {
        None
    }
    /// For robot pacing: measurements the robot sent, and this remote never saw, between the
    /// last cycle's and this one's (from their sequence numbers): periods that passed
    /// unserved. Links without a clock of their own: 0.
    fn periods_missed(&self) -> u64 {
        0
    }
    /// What the link received, for the daemon's log (links without frames: all zero).
    fn counters(&self) -> LinkCounters {
        LinkCounters::default()
    }
}

/// A robot link's frame counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Measurements received and decoded.
    pub received: u64,
    /// Measurements skipped for a newer one (a late wake-up).
    pub skipped: u64,
    /// Frames the decoder rejected.
    pub rejected: u64,
    /// Frames from anyone but the robot (FRI-UDP), or of a foreign schema (iceoryx2).
    pub foreign: u64,
    /// Robots heard from on the blackboard link (more than 1: it restarted; 0 elsewhere).
    pub peers: u64,
    /// Allocations iceoryx2 made in the one notification after each of them connected,
    /// counted apart from the RT count (`rt::board_link`; 0 elsewhere).
    pub connect_allocations: u64,
}

/// Where environment updates come from (the iceoryx2 subscriber in the daemon).
pub trait EnvSource {
    /// The next pending update, if any. Never blocks.
    fn try_next(&mut self) -> Option<EnvUpdate>;
}

/// A robot whose measurement is its last setpoint (so the daemon can run alone).
#[derive(Debug, Clone)]
pub struct LoopbackLink {
    q: [f64; MAX_DOF],
    dofs: usize,
}

impl LoopbackLink {
    /// A loopback robot starting at `home` (at most `MAX_DOF` joints).
    pub fn new(home: &[f64]) -> Self {
        let mut q = [0.0; MAX_DOF];
        let dofs = home.len().min(MAX_DOF);
        q[..dofs].copy_from_slice(&home[..dofs]);
        Self { q, dofs }
    }
}

impl RobotLink for LoopbackLink {
    fn dofs(&self) -> usize {
        self.dofs
    }
    fn try_measure(&mut self, q: &mut [f64]) -> Result<(), LinkError> {
        let n = q.len().min(self.dofs);
        q[..n].copy_from_slice(&self.q[..n]);
        Ok(())
    }
    fn try_send(&mut self, setpoint: &[f64], _now_ns: u64) -> Result<(), LinkError> {
        let n = setpoint.len().min(self.dofs);
        self.q[..n].copy_from_slice(&setpoint[..n]);
        Ok(())
    }
}
