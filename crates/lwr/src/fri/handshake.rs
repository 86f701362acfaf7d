//! How the remote and the KRC's KRL program agree on command mode: FRI 1.x itself has no
//! such message. The remote writes a request into one of the KRL integers it sends
//! (`$FRI_FRM_INT[i]`), the KRL program running on the KRC reads it and calls `friStart` or
//! `friStop`, and may acknowledge in the same slot of the integers it sends back
//! (`$FRI_TO_INT[i]`). Every lab's program has its own convention (facts §2.2), so the
//! remote's side is a [`Handshake`], chosen by name ([`Preset`]) and adjustable.
//!
//! Indices here are 0-based into [`Krl::int`](super::Krl::int); KRL's are 1-based, so
//! `request_index = 1` is `$FRI_FRM_INT[2]`. Configuration files and messages speak KRL's.
//! A [`Handshake`] is plain `Copy` data: the RT thread reads it every cycle.

use super::{FriState, Krl, MOVING_INT, STAMP_INT, USER_SIZE};

/// The KRL program acknowledges the last request it carried out in `$FRI_TO_INT` at the
/// request's own index: the request's `cmd` value once `friStart` granted command mode,
/// its `mon` value after `friStop`, and `init` before either.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    /// The slot's value before the program carried out any request.
    pub init: i32,
}

/// One remote ↔ KRL convention for entering and leaving command mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Handshake {
    /// The request's slot, 0-based: `$FRI_FRM_INT[request_index + 1]`.
    pub request_index: usize,
    /// The value that asks for command mode (`friStart`).
    pub cmd: i32,
    /// The value that asks for monitor mode (`friStop`).
    pub mon: i32,
    /// A constant the remote writes on every command, `(slot, value)`: Centro Piaggio's
    /// control strategy (10 = joint position in `$FRI_FRM_INT[1]`).
    pub strategy: Option<(usize, i32)>,
    /// How the program acknowledges (`None`: it does not, as KUKA's sample).
    pub ack: Option<Ack>,
}

/// The conventions reblend knows by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// reblend's own (`krl/reblend.src`): `$FRI_FRM_INT[1]` = 1 asks for command mode, 2
    /// for monitor mode; acknowledged in `$FRI_TO_INT[1]` (0 before any request).
    Reblend,
    /// KUKA's FRI sample `friFirstApp`: its remote writes `$FRI_FRM_INT[1]` = 1 every cycle
    /// and 10 once the quality is OK, and its KRL program calls `friStart` when it sees 10.
    /// So 10 asks for command mode and 1 (the sample's value before it is ready) for
    /// monitor mode. The program acknowledges nothing; it tells the remote to leave with
    /// `$FRI_TO_INT[1]` = -1, which reblendd does not act on (the robot's `friClose` then
    /// ends the measurements, and `robot.timeout` is a fault).
    KukaFirstApp,
    /// Centro Piaggio's `lwr_hw/krl/ros_control.src` (facts S6): `$FRI_FRM_INT[2]` = 1
    /// asks for `friStart` (after `$FriQuality == #PERFECT`), 0 for `friStop`;
    /// `$FRI_FRM_INT[1]` selects the control strategy (10: joint position, written on every
    /// command); acknowledged in `$FRI_TO_INT[2]`: 1 started, 0 stopped, 10 before either.
    CentroPiaggio,
}

impl Preset {
    /// Every preset, in the order messages list them.
    pub const ALL: [Preset; 3] = [Preset::Reblend, Preset::KukaFirstApp, Preset::CentroPiaggio];

    /// The name in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Reblend => "reblend",
            Preset::KukaFirstApp => "kuka-first-app",
            Preset::CentroPiaggio => "centro-piaggio",
        }
    }

    /// The preset named `v`, if any.
    pub fn parse(v: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == v)
    }

    /// Its handshake.
    pub fn handshake(self) -> Handshake {
        match self {
            Preset::Reblend => {
                Handshake { request_index: 0, cmd: 1, mon: 2, strategy: None, ack: Some(Ack { init: 0 }) }
            }
            Preset::KukaFirstApp => Handshake { request_index: 0, cmd: 10, mon: 1, strategy: None, ack: None },
            Preset::CentroPiaggio => {
                Handshake { request_index: 1, cmd: 1, mon: 0, strategy: Some((0, 10)), ack: Some(Ack { init: 10 }) }
            }
        }
    }
}

impl Default for Handshake {
    /// reblend's own convention.
    fn default() -> Self {
        Preset::Reblend.handshake()
    }
}

/// Why a handshake cannot be used; KRL indices (1-based) in the messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum HandshakeError {
    /// Not one of the 16 KRL integers.
    #[error("$FRI_FRM_INT[{krl_index}] does not exist: the KRL integers are 1..16")]
    OutOfRange {
        /// The KRL index given.
        krl_index: i64,
    },
    /// A slot reblend uses for something else.
    #[error("$FRI_FRM_INT[{krl_index}] is reblend's {what}")]
    Reserved {
        /// The KRL index given.
        krl_index: usize,
        /// What reblend keeps there.
        what: &'static str,
    },
    /// The request's slot is the strategy's.
    #[error("$FRI_FRM_INT[{krl_index}] already carries the preset's control strategy")]
    StrategySlot {
        /// The KRL index given.
        krl_index: usize,
    },
    /// cmd and mon are the same value.
    #[error("cmd and mon are both {value}: the program could not tell them apart")]
    SameValues {
        /// The value.
        value: i32,
    },
    /// cmd is 0: a remote that writes nothing would ask for command mode.
    #[error("cmd = 0 is what a remote that writes nothing sends: it would ask for command mode")]
    ZeroCmd,
    /// cmd is the acknowledgement's initial value: the program would seem to have started.
    #[error("cmd = {value} is the acknowledgement's value before any request: command mode would seem granted")]
    CmdIsAckInit {
        /// The value.
        value: i32,
    },
}

/// What reblend keeps in a command's KRL integer `index` (0-based), if anything.
pub fn reserved(index: usize) -> Option<&'static str> {
    if index == STAMP_INT || index == STAMP_INT + 1 {
        Some("timing stamp (STAMP_INT, $FRI_FRM_INT[13..14])")
    } else if index == MOVING_INT {
        Some("motion flag (MOVING_INT, $FRI_FRM_INT[15])")
    } else {
        None
    }
}

impl Handshake {
    /// Checks that this convention can be carried beside reblend's own integers.
    pub fn check(&self) -> Result<(), HandshakeError> {
        let slots = [Some(self.request_index), self.strategy.map(|s| s.0)];
        for i in slots.into_iter().flatten() {
            if i >= USER_SIZE {
                return Err(HandshakeError::OutOfRange { krl_index: i as i64 + 1 });
            }
            if let Some(what) = reserved(i) {
                return Err(HandshakeError::Reserved { krl_index: i + 1, what });
            }
        }
        if self.strategy.is_some_and(|s| s.0 == self.request_index) {
            return Err(HandshakeError::StrategySlot { krl_index: self.request_index + 1 });
        }
        if self.cmd == self.mon {
            return Err(HandshakeError::SameValues { value: self.cmd });
        }
        if self.cmd == 0 {
            return Err(HandshakeError::ZeroCmd);
        }
        if self.ack.is_some_and(|a| a.init == self.cmd) {
            return Err(HandshakeError::CmdIsAckInit { value: self.cmd });
        }
        Ok(())
    }

    /// The remote's side, once per command: what to write for a remote that `wants`
    /// command mode (or monitor mode), given the robot's last measurement.
    ///
    /// A program that acknowledges starts only when its acknowledgement is not `cmd` yet
    /// (Centro Piaggio's rule): after the robot fell back to monitor mode on its own (bad
    /// timing), the acknowledgement still says started, so the remote first asks for
    /// monitor mode until the program has called `friStop` and said so, then asks again.
    pub fn remote_request(&self, wants_cmd: bool, state: FriState, msr: &Krl) -> i32 {
        let stale = self.ack.is_some() && state != FriState::Cmd && msr.int[self.request_index] == self.cmd;
        if wants_cmd && !stale { self.cmd } else { self.mon }
    }

    /// Writes `request` (from [`remote_request`](Self::remote_request)) and the strategy,
    /// if any, into a command's KRL integers.
    pub fn write(&self, cmd: &mut Krl, request: i32) {
        cmd.int[self.request_index] = request;
        if let Some((i, v)) = self.strategy {
            cmd.int[i] = v;
        }
    }

    /// Whether the measurement's program says command mode was granted through this
    /// convention: its acknowledgement is `cmd` (without an acknowledgement: always). The
    /// remote commands only a robot in CMD whose program says so, so a program of another
    /// convention that calls `friStart` anyway is mirrored, never commanded.
    pub fn granted(&self, msr: &Krl) -> bool {
        self.ack.is_none() || msr.int[self.request_index] == self.cmd
    }

    /// The request's KRL index (1-based), for messages.
    pub fn krl_index(&self) -> usize {
        self.request_index + 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_is_valid_and_parses_back_from_its_name() {
        for p in Preset::ALL {
            assert_eq!(Preset::parse(p.name()), Some(p));
            assert_eq!(p.handshake().check(), Ok(()), "{}", p.name());
        }
        assert_eq!(Preset::parse("kuka"), None);
        assert_eq!(Handshake::default(), Preset::Reblend.handshake());
    }

    #[test]
    fn reserved_and_absent_slots_and_ambiguous_values_are_refused() {
        let base = Preset::Reblend.handshake();
        let with = |i: usize| Handshake { request_index: i, ..base }.check();
        assert_eq!(with(12), Err(HandshakeError::Reserved { krl_index: 13, what: reserved(12).unwrap() }));
        assert!(matches!(with(13), Err(HandshakeError::Reserved { krl_index: 14, .. })));
        assert!(matches!(with(MOVING_INT), Err(HandshakeError::Reserved { krl_index: 15, .. })));
        assert_eq!(with(16), Err(HandshakeError::OutOfRange { krl_index: 17 }));
        assert_eq!(with(15), Ok(()), "$FRI_FRM_INT[16] (Stanford's slot) is free");
        let piaggio = Preset::CentroPiaggio.handshake();
        assert_eq!(
            Handshake { request_index: 0, ..piaggio }.check(),
            Err(HandshakeError::StrategySlot { krl_index: 1 })
        );
        assert_eq!(Handshake { mon: 1, ..base }.check(), Err(HandshakeError::SameValues { value: 1 }));
        assert_eq!(Handshake { cmd: 0, ..base }.check(), Err(HandshakeError::ZeroCmd));
        assert_eq!(Handshake { cmd: 10, ..piaggio }.check(), Err(HandshakeError::CmdIsAckInit { value: 10 }));
    }

    /// The remote asks for monitor mode while the program's acknowledgement still says
    /// started but the robot fell back on its own, and commands only with the grant.
    #[test]
    fn a_stale_grant_is_cleared_first_and_only_an_acknowledged_cmd_is_commanded() {
        let h = Preset::CentroPiaggio.handshake();
        let mut msr = Krl::default();
        msr.int[1] = 10; // init flag
        assert_eq!(h.remote_request(true, FriState::Mon, &msr), 1);
        assert!(!h.granted(&msr));
        msr.int[1] = 1;
        assert!(h.granted(&msr));
        assert_eq!(h.remote_request(true, FriState::Cmd, &msr), 1);
        assert_eq!(h.remote_request(true, FriState::Mon, &msr), 0, "fell back: friStop first");
        assert_eq!(h.remote_request(false, FriState::Cmd, &msr), 0);
        msr.int[1] = 0;
        assert_eq!(h.remote_request(true, FriState::Mon, &msr), 1);
        let mut cmd = Krl::default();
        h.write(&mut cmd, 1);
        assert_eq!((cmd.int[0], cmd.int[1]), (10, 1), "the strategy rides along");
        let kuka = Preset::KukaFirstApp.handshake();
        assert!(kuka.granted(&Krl::default()), "no acknowledgement to wait for");
        assert_eq!(kuka.remote_request(true, FriState::Mon, &Krl::default()), 10);
    }
}
