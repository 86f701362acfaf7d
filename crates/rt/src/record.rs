//! The RT thread's half of recording a run: `Copy` events pushed into a ring for the
//! daemon's recorder thread (which writes the MCAP file, with the `reblend-record` crate), and a tap on
//! the robot link that keeps what the controller measured. Nothing here allocates.

use crate::controller::{LinkError, RobotLink};
use crate::{LinkCounters, RtCommand};
use reblend_ipc::{MAX_DOF, MAX_METRIC, MAX_Q, TOP_WEIGHTS, Telemetry};

/// What a recorded command did, with the code of the wire's [`reblend_ipc::CommandCode`] of
/// the same command (a swap is what a `Load` becomes). Recordings store the names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum RecordedCommand {
    /// A model swap (the recorder attaches the model the daemon loaded).
    Swap = 1,
    /// Start.
    Start = 2,
    /// Stop.
    Stop = 3,
    /// Reset.
    Reset = 4,
    /// Set α_s.
    SetAlphaS = 5,
    /// Set the metric.
    SetMetric = 6,
    /// Home.
    Home = 12,
}

/// One thing the recorder writes.
#[derive(Debug, Clone, Copy)]
pub enum RecordEvent {
    /// Recording began before this tick: the state a replay starts from.
    Begin {
        /// The controller's tick count before the first recorded tick.
        tick: u64,
        /// Telemetry at that moment (state, q, setpoint, α_s, filter, weights).
        status: Telemetry,
    },
    /// A command applied at the boundary before tick `tick`.
    Command {
        /// The tick it preceded.
        tick: u64,
        /// What it was.
        what: RecordedCommand,
        /// α_s for [`RecordedCommand::SetAlphaS`]; after a swap, the new policy's α_s.
        value: f64,
        /// Metric dimension for [`RecordedCommand::SetMetric`].
        metric_dim: u32,
        /// Its `Z`, row-major.
        metric: [f64; MAX_METRIC],
        /// Accepted.
        ok: bool,
    },
    /// The environment update tick `tick` applied.
    Env {
        /// The tick.
        tick: u64,
        /// The client's sequence number.
        seq: u64,
        /// The client's stamp \[ns\].
        stamp_ns: u64,
        /// Components used.
        dim: u32,
        /// The state.
        q: [f64; MAX_Q],
    },
    /// One tick: its inputs (time step, measurement, link state) and its outputs.
    Tick {
        /// The tick count after it.
        tick: u64,
        /// The time step it used \[s\].
        dt: f64,
        /// 0: measured; else the link error's code ([`link_code`]).
        link: u32,
        /// 0: the setpoint was sent (or none was due); else the send's error code.
        send: u32,
        /// The robot executed commands (FRI command mode).
        commanding: bool,
        /// The robot's drives were on ([`RobotLink::drives_on`]).
        drives_on: bool,
        /// What the robot measured \[rad\].
        measured: [f64; MAX_DOF],
        /// The setpoint sent \[rad\].
        setpoint: [f64; MAX_DOF],
        /// Controller state code.
        state: u32,
        /// Blend phase.
        phase: f64,
        /// Strongest entries and their weights now and targets.
        top_index: [u32; TOP_WEIGHTS],
        /// Weights now.
        top_weight: [f64; TOP_WEIGHTS],
        /// Their targets.
        top_target: [f64; TOP_WEIGHTS],
    },
    /// Recording ended after tick `tick`.
    End {
        /// The last recorded tick.
        tick: u64,
    },
}

/// The code a [`RecordEvent::Tick`] stores for a link result.
pub fn link_code(r: Result<(), LinkError>) -> u32 {
    match r {
        Ok(()) => 0,
        Err(LinkError::Lost) => 1,
        Err(LinkError::NotCommanding) => 2,
        Err(LinkError::Io) => 3,
    }
}

/// The link result a stored code stands for (unknown codes: lost).
pub fn link_result(code: u32) -> Result<(), LinkError> {
    match code {
        0 => Ok(()),
        2 => Err(LinkError::NotCommanding),
        3 => Err(LinkError::Io),
        _ => Err(LinkError::Lost),
    }
}

impl RecordEvent {
    /// The event for a command about to be applied before tick `tick` (`None`: one that
    /// changes nothing, a status read). `ok` and, for a swap, `value` are filled in after.
    pub fn command(cmd: &RtCommand, tick: u64) -> Option<Self> {
        let mut metric = [0.0; MAX_METRIC];
        let (what, value, metric_dim) = match cmd {
            RtCommand::Status => return None,
            RtCommand::Start => (RecordedCommand::Start, 0.0, 0),
            RtCommand::Stop => (RecordedCommand::Stop, 0.0, 0),
            RtCommand::Reset => (RecordedCommand::Reset, 0.0, 0),
            RtCommand::Home => (RecordedCommand::Home, 0.0, 0),
            RtCommand::SetAlphaS(a) => (RecordedCommand::SetAlphaS, *a, 0),
            RtCommand::SetMetric(m) => {
                let z = m.z();
                let n = z.len().min(MAX_METRIC);
                metric[..n].copy_from_slice(&z[..n]);
                (RecordedCommand::SetMetric, 0.0, m.dim() as u32)
            }
            RtCommand::Swap(_) => (RecordedCommand::Swap, 0.0, 0),
        };
        Some(RecordEvent::Command { tick, what, value, metric_dim, metric, ok: false })
    }
}

/// Passes every call to the robot link and keeps what the controller measured this tick.
pub struct Tap<'a> {
    /// The link.
    pub inner: &'a mut dyn RobotLink,
    /// The last measurement the controller took.
    pub measured: [f64; MAX_DOF],
    /// Its result code ([`link_code`]).
    pub link: u32,
    /// The result code of the tick's send (0 if none was made).
    pub send: u32,
}

impl RobotLink for Tap<'_> {
    fn dofs(&self) -> usize {
        self.inner.dofs()
    }
    fn try_measure(&mut self, q: &mut [f64]) -> Result<(), LinkError> {
        let r = self.inner.try_measure(q);
        let n = q.len().min(MAX_DOF);
        self.measured[..n].copy_from_slice(&q[..n]);
        self.link = link_code(r);
        r
    }
    fn try_send(&mut self, setpoint: &[f64], now_ns: u64) -> Result<(), LinkError> {
        let r = self.inner.try_send(setpoint, now_ns);
        self.send = link_code(r);
        r
    }
    fn wait_for_measurement(&mut self) -> Result<(), LinkError> {
        self.inner.wait_for_measurement()
    }
    fn wait_for_measurement_until(&mut self, until_ns: u64) -> Result<bool, LinkError> {
        self.inner.wait_for_measurement_until(until_ns)
    }
    fn is_commanding(&self) -> bool {
        self.inner.is_commanding()
    }
    fn drives_on(&self) -> bool {
        self.inner.drives_on()
    }
    fn release(&mut self) {
        self.inner.release()
    }
    fn set_moving(&mut self, moving: bool) {
        self.inner.set_moving(moving)
    }
    fn sample_time_s(&self) -> Option<f64> {
        self.inner.sample_time_s()
    }
    fn measurement_age_ns(&self, now_ns: u64) -> Option<u64> {
        self.inner.measurement_age_ns(now_ns)
    }
    fn periods_missed(&self) -> u64 {
        self.inner.periods_missed()
    }
    fn counters(&self) -> LinkCounters {
        self.inner.counters()
    }
}

#[cfg(test)]
mod code_tests {
    use super::RecordedCommand as R;
    use reblend_ipc::CommandCode as W;

    #[test]
    fn recorded_commands_carry_the_wire_codes_of_the_same_commands() {
        for (r, w) in [
            (R::Swap, W::LoadModel),
            (R::Start, W::Start),
            (R::Stop, W::Stop),
            (R::Reset, W::Reset),
            (R::SetAlphaS, W::SetAlphaS),
            (R::SetMetric, W::SetMetric),
            (R::Home, W::Home),
        ] {
            assert_eq!(r as u32, w as u32, "{r:?} vs {w:?}");
        }
    }
}
