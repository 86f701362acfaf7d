//! The KRC's KRL program, emulated: what `krl/reblend.src` (or KUKA's `friFirstApp`, or
//! Centro Piaggio's `ros_control.src`) does with the remote's request, under one
//! [`Handshake`]. Each cycle it reads the request from the remote's answer
//! ([`KrlProgram::read`]), decides whether to call `friStart` or `friStop`
//! ([`KrlProgram::decide`]; the arm carries it out), and writes its acknowledgement into the
//! next measurement ([`KrlProgram::write`]).
//!
//! The rules, as the programs have them:
//! - **friStart** in monitor mode when the request is the convention's `cmd`, the quality
//!   gate holds (the arm's `cycles_to_cmd` at `start_quality`: Piaggio's
//!   `WAIT FOR $FriQuality == #PERFECT`), the strategy slot, if the convention has one,
//!   holds joint position (the only strategy lwr-sim models; Piaggio's program adopts it on
//!   every start after the first), and, with an acknowledgement, that says not started yet
//!   (Piaggio's `$FRI_TO_INT[2] <> 1`). Then the acknowledgement becomes `cmd`.
//! - **friStop** when the request is `mon` and, with an acknowledgement, that says started
//!   (whatever the state: after a fall-back to monitor mode the remote clears a stale grant
//!   this way), else in command mode. Then the acknowledgement becomes `mon`.

use reblend_lwr::fri::{Cmd, FriState, Handshake, Msr, Preset};

/// What the program calls this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KrlAction {
    /// `friStart(1.0)`: into command mode.
    Start,
    /// `friStop()`: into monitor mode (nothing to do if already there).
    Stop,
}

/// One call of the program, with the request that caused it (for the log).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KrlEvent {
    /// The call.
    pub action: KrlAction,
    /// The request's KRL index (1-based) and the value read there.
    pub request: (usize, i32),
    /// The acknowledgement written, `$FRI_TO_INT[index] = value` (`None`: none).
    pub ack: Option<(usize, i32)>,
}

impl std::fmt::Display for KrlEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let call = match self.action {
            KrlAction::Start => "friStart",
            KrlAction::Stop => "friStop",
        };
        write!(f, "{call} on $FRI_FRM_INT[{}] = {}", self.request.0, self.request.1)?;
        match self.ack {
            Some((i, v)) => write!(f, ", $FRI_TO_INT[{i}] = {v}"),
            None => write!(f, ", no acknowledgement"),
        }
    }
}

/// The emulated KRL program's state.
#[derive(Debug, Clone, Copy)]
pub struct KrlProgram {
    handshake: Handshake,
    /// The value in the request's slot of the last answer.
    request: i32,
    /// The strategy slot of the last answer holds the convention's value.
    strategy_ok: bool,
    /// `$FRI_TO_INT[request_index + 1]`, if the program acknowledges.
    ack: Option<i32>,
    /// This cycle's call, if any.
    event: Option<KrlEvent>,
}

impl KrlProgram {
    /// The program at its start: no request seen, the acknowledgement at its initial value.
    pub fn new(handshake: Handshake) -> Self {
        Self { handshake, request: 0, strategy_ok: false, ack: handshake.ack.map(|a| a.init), event: None }
    }

    /// The convention.
    pub fn handshake(&self) -> &Handshake {
        &self.handshake
    }

    /// Reads the remote's request (and strategy) from its answer.
    pub fn read(&mut self, cmd: &Cmd) {
        self.request = cmd.krl.int[self.handshake.request_index];
        self.strategy_ok = self.handshake.strategy.is_none_or(|(i, v)| cmd.krl.int[i] == v);
    }

    /// What the program calls this cycle in `state`; `quality_held`: the quality gate for
    /// `friStart` holds. Records the acknowledgement and the event.
    pub fn decide(&mut self, state: FriState, quality_held: bool) -> Option<KrlAction> {
        self.event = None;
        let h = self.handshake;
        let started = self.ack.map_or(state == FriState::Cmd, |a| a == h.cmd);
        let action = if state == FriState::Mon && self.request == h.cmd && self.strategy_ok && quality_held && !started
        {
            KrlAction::Start
        } else if self.request == h.mon && started {
            KrlAction::Stop
        } else {
            return None;
        };
        if let Some(a) = self.ack.as_mut() {
            *a = if action == KrlAction::Start { h.cmd } else { h.mon };
        }
        self.event = Some(KrlEvent {
            action,
            request: (h.krl_index(), self.request),
            ack: self.ack.map(|a| (h.krl_index(), a)),
        });
        Some(action)
    }

    /// This cycle's call, if any.
    pub fn event(&self) -> Option<KrlEvent> {
        self.event
    }

    /// Writes the acknowledgement into the measurement.
    pub fn write(&self, m: &mut Msr) {
        if let Some(a) = self.ack {
            m.krl.int[self.handshake.request_index] = a;
        }
    }
}

impl Default for KrlProgram {
    fn default() -> Self {
        Self::new(Preset::Reblend.handshake())
    }
}
