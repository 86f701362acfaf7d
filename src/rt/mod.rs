//! The real-time path.
//!
//! **Rules of this module** (copper-rs style: any change that breaks one is a design
//! regression): code that runs per tick — [`Controller::tick`], [`Controller::command`],
//! [`DeadlineTimer::wait`], the IPC try-receive/loan/send calls of the daemon's loop —
//! allocates nothing, locks nothing, logs and formats nothing, makes no syscalls other than
//! the clock, the sleep and the IPC send/receive, and never panics. Faults are `Copy`
//! values; bad input is counted and dropped. Everything is allocated before the first
//! tick; heavy work (parsing and building a model) happens on other threads and arrives as a
//! prepared object at a tick boundary; what the RT thread replaces goes back to be freed
//! elsewhere. [`alloc`] lets the daemon *prove* the first rule at run time.

pub mod alloc;
pub mod controller;
pub mod fri_link;
pub mod hgrm;
pub mod iox_link;
pub mod timer;

pub use controller::{
    CommandResult, Controller, ControllerParams, EnvSource, Garbage, JointLimits, LinkError, LoopbackLink,
    PreparedPolicy, RobotLink, RtCommand, TickReport,
};
pub use fri_link::{FriLink, FriUdpLink};
pub use iox_link::FriIoxLink;
pub use timer::{DeadlineTimer, RtSetup, cpu_setting, monotonic_ns, pin_to_cpu};
