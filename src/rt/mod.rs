//! The real-time path: only what runs on the 1 kHz thread. `use reblend::rt` means "this
//! runs at 1 kHz".
//!
//! **The contract** (copper-rs style: any change that breaks it is a design regression):
//! the code of this module that runs per tick — [`Controller::tick`],
//! [`Controller::command`], [`DeadlineTimer::wait`], the RT halves of the robot links and
//! [`run_loop`] around them — allocates nothing, locks nothing, logs and formats nothing,
//! and never panics. Its only syscalls are the clock, the deadline sleep, `ppoll` on the
//! robot link, and the robot link's send/receive (a UDP datagram or an SPSC ring plus an
//! eventfd write). It makes **no iceoryx2 call**: iceoryx2 0.10 allocates on publish and
//! when a subscriber first meets a publisher (ARCHITECTURE.md has the measurements), so
//! env updates, telemetry, the iceoryx2 robot frames and recordings ([`record`]) cross to
//! IO threads through lock-free rings. Faults are `Copy` values ([`FaultCause`]); bad input is counted and
//! dropped. Everything is allocated before the first tick; a model is parsed and built on
//! another thread and arrives as a prepared object at a tick boundary; what the RT thread
//! replaces goes back to be freed elsewhere. [`alloc`] lets the daemon *prove* the first
//! rule at run time.

pub mod alloc;
pub mod board_link;
pub mod controller;
pub mod fri_link;
pub mod iox_link;
pub mod record;
pub mod run;
pub mod timer;

pub use crate::ipc::{FaultCause, FaultCode};
pub use controller::{
    CommandResult, Controller, ControllerParams, EnvSource, Garbage, LinkCounters, LinkError, LoopbackLink,
    PreparedPolicy, RobotLink, RtCommand, TickReport,
};
pub use fri_link::{FriLink, FriUdpLink};
pub use iox_link::FriIoxLink;
pub use record::RecordEvent;
pub use run::{LoopEnd, LoopPorts, LoopSettings, RecordPorts, RtReply, TickSample, run_loop};
pub use timer::DeadlineTimer;
