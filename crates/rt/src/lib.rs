//! The real-time path: only what runs on the 1 kHz thread. `use crate` means "this
//! runs at 1 kHz".
//!
//! **The contract** (copper-rs style: any change that breaks it is a design regression):
//! the code of this module that runs per tick — [`Controller::tick`],
//! [`Controller::command`], [`DeadlineTimer::wait`], the RT halves of the robot links and
//! [`run_loop`] around them — allocates nothing, locks nothing, logs and formats nothing,
//! and never panics. Its only syscalls are the clock, the deadline sleep, `ppoll` on the
//! robot link, the robot link's send/receive (a UDP datagram; an SPSC ring plus an eventfd
//! write; or a blackboard entry and a futex, [`board_link`]), and the eventfd writes that
//! wake the command thread after a reply and the telemetry thread after a snapshot. Its
//! only iceoryx2 calls are the blackboard link's, allocation-free after the entry handles
//! exist (their one allocating call, a new peer's first notification, is counted apart):
//! iceoryx2 0.10 allocates on publish and when a subscriber first meets a publisher
//! (ARCHITECTURE.md has the measurements), so env updates, telemetry, the publish-subscribe
//! robot frames and recordings ([`record`]) cross to
//! IO threads through lock-free rings. Faults are `Copy` values ([`FaultCause`]); bad input is counted and
//! dropped. Everything is allocated before the first tick; a model is parsed and built on
//! another thread and arrives as a prepared object at a tick boundary; what the RT thread
//! replaces goes back to be freed elsewhere. [`alloc`] lets the daemon *prove* the first
//! rule at run time.
#![deny(missing_docs)]

pub mod alloc;
pub mod board_link;
pub mod command;
pub mod controller;
pub mod fri_link;
pub mod link;
pub mod record;
pub mod run;
pub mod timer;

pub use controller::{
    CommandResult, Controller, ControllerParams, EnvSource, Garbage, LinkCounters, LinkError, LoopbackLink,
    PreparedPolicy, Refusal, RobotLink, RtCommand, TickReport, env_rejection,
};
pub use fri_link::{FriLink, FriUdpLink};
pub use reblend_ipc::{FaultCause, FaultCode};
pub use record::RecordEvent;
pub use run::{LoopEnd, LoopPorts, LoopSettings, RecordPorts, RtReply, TickSample, run_loop};
pub use timer::DeadlineTimer;
