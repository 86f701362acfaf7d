//! Payloads and service names shared by every process (iceoryx2 zero-copy channels).
//!
//! Rules (DESIGN.md, "IPC contracts"):
//! - every payload is `#[repr(C)]`, fixed-size, [`ZeroCopySend`] with an explicit type name
//!   and a [`SCHEMA`] version as its first field;
//! - every field is valid for *any* bit pattern: codes are `u32` decoded with validation,
//!   floats are checked finite, byte strings carry a length that is clamped and checked;
//!   a client can write anything into shared memory and the daemon must survive it;
//! - service names come from [`ServiceNames`], under `reblend/<instance>/…`;
//! - every QoS value is set explicitly ([`qos`]), identically in every process;
//! - the iceoryx2 configuration is built in code ([`iceoryx_config`]), never looked up
//!   relative to the working directory.

use iceoryx2::prelude::*;

/// Schema version carried by every payload; bumped on any layout change.
pub const SCHEMA: u32 = 2;
/// Largest environment-state dimension a payload carries.
pub const MAX_Q: usize = 8;
/// Largest DoF count a payload carries (the LWR 4+ has 7).
pub const MAX_DOF: usize = 8;
/// Largest metric dimension (`MAX_Q × MAX_Q` Z entries).
pub const MAX_METRIC: usize = MAX_Q * MAX_Q;
/// Bytes of a path or message.
pub const TEXT: usize = 256;
/// Largest weights reported in telemetry.
pub const TOP_WEIGHTS: usize = 4;

/// The iceoryx2 configuration every reblend process uses: the built-in defaults, built in
/// code. (iceoryx2 otherwise looks for `./config/iceoryx2.toml` relative to the working
/// directory, so processes started from different folders could silently miss each other.)
pub fn iceoryx_config() -> Config {
    Config::default()
}

/// Creates a node named `name` with reblend's config and iceoryx2's own signal handling
/// disabled (ctrlc owns SIGINT/SIGTERM).
pub fn node(name: &str) -> Result<Node<ipc::Service>, String> {
    let node_name: NodeName = name.try_into().map_err(|e| format!("node name {name:?}: {e:?}"))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&iceoryx_config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| format!("creating iceoryx2 node {name:?}: {e:?}"))
}

/// Removes the iceoryx2 resources of dead nodes (a crashed predecessor's). Returns how
/// many dead nodes were cleaned.
pub fn remove_stale_resources() -> usize {
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(&iceoryx_config(), |state| {
        if let NodeState::<ipc::Service>::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    });
    cleaned
}

/// Service names of one daemon instance.
#[derive(Debug, Clone)]
pub struct ServiceNames {
    /// Environment updates, clients → daemon.
    pub env: String,
    /// Commands, request-response.
    pub command: String,
    /// Telemetry, daemon → monitors.
    pub telemetry: String,
    /// FRI measurement frames, robot (lwr-sim) → daemon.
    pub robot_msr: String,
    /// FRI command frames, daemon → robot.
    pub robot_cmd: String,
    /// Event: a measurement frame was published.
    pub robot_msr_event: String,
    /// Event: a command frame was published.
    pub robot_cmd_event: String,
    /// Event: a client published env updates (wakes the daemon's ingest thread).
    pub env_ready: String,
    /// Event: a client sent a request (wakes the daemon's command thread).
    pub command_ready: String,
}

impl ServiceNames {
    /// Names under `reblend/<instance>/`.
    pub fn new(instance: &str) -> Self {
        let p = format!("reblend/{instance}");
        Self {
            env: format!("{p}/env"),
            command: format!("{p}/command"),
            telemetry: format!("{p}/telemetry"),
            robot_msr: format!("{p}/robot/msr"),
            robot_cmd: format!("{p}/robot/cmd"),
            robot_msr_event: format!("{p}/robot/msr-ready"),
            robot_cmd_event: format!("{p}/robot/cmd-ready"),
            env_ready: format!("{p}/env-ready"),
            command_ready: format!("{p}/command-ready"),
        }
    }
}

/// Checks an instance name: 1–64 characters of `[A-Za-z0-9_-]`.
pub fn check_instance(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(format!("instance name {name:?} must be 1–64 characters of letters, digits, '_' or '-'"))
    }
}

/// Every QoS value of every service, in one place, used identically by every process.
pub mod qos {
    /// env: publishers (clients) at most.
    pub const ENV_MAX_PUBLISHERS: usize = 16;
    /// env: the daemon is the one subscriber (+1 spare for diagnostics).
    pub const ENV_MAX_SUBSCRIBERS: usize = 2;
    /// env: nodes that may open the service.
    pub const ENV_MAX_NODES: usize = 20;
    /// env: updates buffered per publisher for the ingest thread: 100 ms of a 10 kHz client,
    /// so a stalled ingest thread loses nothing short of a 100 ms stall (iceoryx2's safe
    /// overflow would overwrite the oldest silently).
    pub const ENV_BUFFER: usize = 1024;
    /// telemetry: monitors at most.
    pub const TELEMETRY_MAX_SUBSCRIBERS: usize = 16;
    /// telemetry: the daemon publishes.
    pub const TELEMETRY_MAX_PUBLISHERS: usize = 1;
    /// telemetry: nodes.
    pub const TELEMETRY_MAX_NODES: usize = 20;
    /// telemetry: samples a monitor may lag behind before old ones are overwritten.
    pub const TELEMETRY_BUFFER: usize = 16;
    /// command: clients at most.
    pub const COMMAND_MAX_CLIENTS: usize = 16;
    /// command: nodes.
    pub const COMMAND_MAX_NODES: usize = 20;
    /// command: requests a client may have outstanding.
    pub const COMMAND_MAX_ACTIVE_PER_CLIENT: usize = 4;
    /// command: responses buffered per pending request.
    pub const COMMAND_RESPONSE_BUFFER: usize = 2;
    /// robot frames: one publisher per side, plus one spare so a restarted peer can
    /// connect before its dead predecessor's port is cleaned.
    pub const ROBOT_MAX_PUBLISHERS: usize = 2;
    /// robot frames: one subscriber per side, plus a spare (as above).
    pub const ROBOT_MAX_SUBSCRIBERS: usize = 2;
    /// robot frames and events: nodes (two peers, their restarts, a diagnostic tool).
    pub const ROBOT_MAX_NODES: usize = 8;
    /// robot frames buffered per subscriber: only the newest matters (one answer per
    /// measurement); a few absorb a late reader, older ones are overwritten.
    pub const ROBOT_BUFFER: usize = 4;
    /// robot events: notifiers and listeners per event (one per side plus a spare).
    pub const ROBOT_MAX_EVENT_PORTS: usize = 2;
    /// wake events (env-ready, command-ready): one notifier per client port, at most
    /// those of the env or command service (16) and a margin for ports being replaced.
    pub const WAKE_MAX_NOTIFIERS: usize = 32;
    /// wake events: the daemon listens (+1 spare, so a restarted daemon can open before its
    /// dead predecessor's port is cleaned).
    pub const WAKE_MAX_LISTENERS: usize = 2;
    /// wake events: nodes.
    pub const WAKE_MAX_NODES: usize = 40;
}

/// A fixed-capacity UTF-8 string: any bytes and any length value are accepted and
/// decoded with validation.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::Text")]
pub struct Text {
    /// Bytes used (clamped to `TEXT` when read).
    pub len: u32,
    /// Content.
    pub bytes: [u8; TEXT],
}

impl Text {
    /// Encodes `s`, cut at a character boundary to fit.
    pub fn new(s: &str) -> Self {
        let mut t = Text { len: 0, bytes: [0; TEXT] };
        let mut n = s.len().min(TEXT);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        t.bytes[..n].copy_from_slice(&s.as_bytes()[..n]);
        t.len = n as u32;
        t
    }

    /// The text, if the bytes are valid UTF-8 (length clamped).
    pub fn get(&self) -> Result<&str, &'static str> {
        let n = (self.len as usize).min(TEXT);
        std::str::from_utf8(&self.bytes[..n]).map_err(|_| "text is not valid UTF-8")
    }
}

/// One FRI frame as shared-memory payload: the bytes of the UDP datagram, so both robot
/// links decode (and validate) with the same codec, [`crate::lwr::fri`]. `len` and the bytes
/// are untrusted like every payload: [`FriFrame::frame`] clamps, the codec checks the rest.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::FriFrame")]
pub struct FriFrame {
    /// Must be [`SCHEMA`].
    pub schema: u32,
    /// Bytes used.
    pub len: u32,
    /// The datagram (a measurement is [`crate::lwr::fri::MSR_SIZE`] bytes, a command
    /// [`crate::lwr::fri::CMD_SIZE`]).
    pub bytes: [u8; FRI_FRAME],
}

/// Capacity of a [`FriFrame`]: the larger FRI datagram, the measurement.
pub const FRI_FRAME: usize = crate::lwr::fri::MSR_SIZE;

impl FriFrame {
    /// A frame holding `bytes` (cut to [`FRI_FRAME`]).
    pub fn new(bytes: &[u8]) -> Self {
        let n = bytes.len().min(FRI_FRAME);
        let mut f = FriFrame { schema: SCHEMA, len: n as u32, bytes: [0; FRI_FRAME] };
        f.bytes[..n].copy_from_slice(&bytes[..n]);
        f
    }

    /// The frame's bytes (length clamped), or an error for a foreign schema.
    pub fn frame(&self) -> Result<&[u8], &'static str> {
        if self.schema != SCHEMA {
            return Err("FRI frame of an unknown schema version");
        }
        Ok(&self.bytes[..(self.len as usize).min(FRI_FRAME)])
    }
}

/// An environment update (`env` service, clients → daemon).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::EnvUpdate")]
pub struct EnvUpdate {
    /// Must be [`SCHEMA`].
    pub schema: u32,
    /// Components used in `q`.
    pub dim: u32,
    /// Sender's sequence number.
    pub seq: u64,
    /// Sender's CLOCK_MONOTONIC stamp \[ns\] when `q` was measured.
    pub stamp_ns: u64,
    /// The environment state.
    pub q: [f64; MAX_Q],
}

impl EnvUpdate {
    /// An update of `q` (at most `MAX_Q` components are kept).
    pub fn new(seq: u64, stamp_ns: u64, q: &[f64]) -> Self {
        let mut v = [0.0; MAX_Q];
        let n = q.len().min(MAX_Q);
        v[..n].copy_from_slice(&q[..n]);
        Self { schema: SCHEMA, dim: n as u32, seq, stamp_ns, q: v }
    }
}

/// Why an environment update was rejected (telemetry `last_reject`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum RejectReason {
    /// No rejection yet.
    None = 0,
    /// Another schema version.
    Schema = 1,
    /// The dimension differs from the model's.
    Dim = 2,
    /// A NaN or infinite component.
    NonFinite = 3,
    /// Outside the model's state bounds.
    OutOfBounds = 4,
    /// No model loaded.
    NoModel = 5,
}

impl RejectReason {
    /// Decodes a telemetry code.
    pub fn from_code(c: u32) -> Option<Self> {
        Some(match c {
            0 => Self::None,
            1 => Self::Schema,
            2 => Self::Dim,
            3 => Self::NonFinite,
            4 => Self::OutOfBounds,
            5 => Self::NoModel,
            _ => return None,
        })
    }

    /// Human-readable.
    pub fn describe(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Schema => "wrong schema version",
            Self::Dim => "wrong dimension",
            Self::NonFinite => "non-finite value",
            Self::OutOfBounds => "outside the model's state bounds",
            Self::NoModel => "no model loaded",
        }
    }
}

/// Controller states (DESIGN.md "States"), as telemetry codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum State {
    /// No model.
    Idle = 0,
    /// Model loaded, holding the measured pose.
    Ready = 1,
    /// Executing.
    Running = 2,
    /// Movement finished, holding the final pose.
    Done = 3,
    /// Robot lost, robot refused, or non-finite output: holding.
    Fault = 4,
    /// Stopping: decelerating to a hold.
    Stopping = 5,
}

impl State {
    /// Decodes a telemetry code.
    pub fn from_code(c: u32) -> Option<Self> {
        Some(match c {
            0 => Self::Idle,
            1 => Self::Ready,
            2 => Self::Running,
            3 => Self::Done,
            4 => Self::Fault,
            5 => Self::Stopping,
            _ => return None,
        })
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Idle => "idle",
            Self::Ready => "ready",
            Self::Running => "running",
            Self::Done => "done",
            Self::Fault => "fault",
            Self::Stopping => "stopping",
        }
    }
}

/// Telemetry (`telemetry` service, daemon → monitors; also the `status` reply).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::Telemetry")]
pub struct Telemetry {
    /// Must be [`SCHEMA`].
    pub schema: u32,
    /// [`State`] code.
    pub state: u32,
    /// Ticks run since start.
    pub tick: u64,
    /// Last wake-up latency (actual − scheduled) \[ns\].
    pub wake_latency_ns: i64,
    /// Largest wake-up latency since start \[ns\].
    pub wake_latency_max_ns: i64,
    /// Last tick's compute time \[ns\].
    pub compute_ns: u64,
    /// Largest compute time since start \[ns\].
    pub compute_max_ns: u64,
    /// Periods missed (skipped deadlines) since start.
    pub missed_periods: u64,
    /// Env updates received (all, valid or not).
    pub env_received: u64,
    /// Env updates rejected (invalid).
    pub env_rejected: u64,
    /// Env updates applied (newest valid of a tick).
    pub env_applied: u64,
    /// Valid env updates superseded by a newer one in the same tick.
    pub env_superseded: u64,
    /// Code of the last [`RejectReason`].
    pub last_reject: u32,
    /// Components used in `q`.
    pub q_dim: u32,
    /// Current environment state.
    pub q: [f64; MAX_Q],
    /// Indices of the largest weights.
    pub top_index: [u32; TOP_WEIGHTS],
    /// The largest weights.
    pub top_weight: [f64; TOP_WEIGHTS],
    /// DoF used in `setpoint`.
    pub dofs: u32,
    /// Blend phase (0 at start, 1 at the nominal end).
    pub phase: f64,
    /// Last setpoint sent to the robot \[rad\].
    pub setpoint: [f64; MAX_DOF],
    /// Allocations made on the RT thread after warm-up (must stay 0).
    pub rt_allocations: u64,
    /// Models loaded since start (a swap increments it).
    pub model_generation: u64,
    /// Faults since start.
    pub faults: u64,
    /// Ticks whose setpoint the joint limiter changed.
    pub limited_ticks: u64,
    /// 1 if every requested real-time setting (SCHED_FIFO, mlockall, affinity) was granted.
    pub realtime_ok: u32,
}

impl Telemetry {
    /// All zero, current schema.
    pub fn empty() -> Self {
        Self {
            schema: SCHEMA,
            state: State::Idle as u32,
            tick: 0,
            wake_latency_ns: 0,
            wake_latency_max_ns: 0,
            compute_ns: 0,
            compute_max_ns: 0,
            missed_periods: 0,
            env_received: 0,
            env_rejected: 0,
            env_applied: 0,
            env_superseded: 0,
            last_reject: 0,
            q_dim: 0,
            q: [0.0; MAX_Q],
            top_index: [0; TOP_WEIGHTS],
            top_weight: [0.0; TOP_WEIGHTS],
            dofs: 0,
            phase: 0.0,
            setpoint: [0.0; MAX_DOF],
            rt_allocations: 0,
            model_generation: 0,
            faults: 0,
            limited_ticks: 0,
            realtime_ok: 1,
        }
    }
}

/// Command codes of [`Request`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandCode {
    /// Load the model file at `text` (parsed on a worker, swapped in at a tick boundary).
    LoadModel = 1,
    /// Start executing from the measured pose.
    Start = 2,
    /// Decelerate to a hold.
    Stop = 3,
    /// Leave Fault/Done: back to Ready at the measured pose.
    Reset = 4,
    /// Set α_s to `value` \[1/s\].
    SetAlphaS = 5,
    /// Set the metric to `Z = metric[..dim²]` (row-major).
    SetMetric = 6,
    /// Reply with the current telemetry.
    Status = 7,
    /// Stop, hold, flush statistics and exit.
    Shutdown = 8,
    /// Write the `.hgrm` statistics files now; `value` 1 then empties the histograms (a
    /// new measurement window), 0 keeps them.
    WriteStats = 9,
}

impl CommandCode {
    /// Decodes a request code.
    pub fn from_code(c: u32) -> Option<Self> {
        Some(match c {
            1 => Self::LoadModel,
            2 => Self::Start,
            3 => Self::Stop,
            4 => Self::Reset,
            5 => Self::SetAlphaS,
            6 => Self::SetMetric,
            7 => Self::Status,
            8 => Self::Shutdown,
            9 => Self::WriteStats,
            _ => return None,
        })
    }
}

/// A command request.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::Request")]
pub struct Request {
    /// Must be [`SCHEMA`].
    pub schema: u32,
    /// [`CommandCode`].
    pub code: u32,
    /// The client's id for this request (0: none). A client that got no reply sends the
    /// same request again with the same id; the daemon answers a repeated id from its
    /// cache instead of executing it twice. (iceoryx2 0.10 drops a request without a
    /// reply when its client has no response connection yet: see ARCHITECTURE.md.)
    pub id: u64,
    /// Scalar argument (α_s).
    pub value: f64,
    /// Path argument (load-model).
    pub text: Text,
    /// Metric dimension for set-metric.
    pub metric_dim: u32,
    /// Metric Z, row-major `metric_dim²` entries.
    pub metric: [f64; MAX_METRIC],
}

/// A request, validated: what the daemon acts on.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Report telemetry.
    Status,
    /// Start the movement.
    Start,
    /// Stop (brake to a hold).
    Stop,
    /// Leave Fault / Done.
    Reset,
    /// Set α_s \[1/s\], in (0, 1000].
    SetAlphaS(f64),
    /// Replace the metric.
    SetMetric(crate::metric::Metric),
    /// Load the model at this (non-empty) path.
    LoadModel(std::path::PathBuf),
    /// Write the statistics files; with `reset`, empty the histograms afterwards.
    WriteStats {
        /// Start a new measurement window after writing.
        reset: bool,
    },
    /// Shut the daemon down.
    Shutdown,
}

impl Request {
    /// Validates a request read from shared memory (any bit pattern): the schema, the code
    /// and each argument. The error says what was wrong, for the reply.
    pub fn decode(&self) -> Result<Command, String> {
        if self.schema != SCHEMA {
            return Err(format!("schema version {} (this reblendd speaks {SCHEMA})", self.schema));
        }
        let code = CommandCode::from_code(self.code).ok_or_else(|| format!("unknown command code {}", self.code))?;
        Ok(match code {
            CommandCode::Status => Command::Status,
            CommandCode::Start => Command::Start,
            CommandCode::Stop => Command::Stop,
            CommandCode::Reset => Command::Reset,
            CommandCode::SetAlphaS => {
                if !(self.value.is_finite() && self.value > 0.0 && self.value <= 1e3) {
                    return Err(format!("alpha_s = {} must be in (0, 1000] 1/s", self.value));
                }
                Command::SetAlphaS(self.value)
            }
            CommandCode::SetMetric => {
                let n = self.metric_dim as usize;
                if n == 0 || n > MAX_Q {
                    return Err(format!("metric dimension {n} must be 1..{MAX_Q}"));
                }
                let m = crate::metric::Metric::from_z(n, &self.metric[..n * n]).map_err(|e| format!("metric: {e}"))?;
                Command::SetMetric(m)
            }
            CommandCode::LoadModel => match self.text.get()? {
                "" => return Err("load-model needs a path".into()),
                p => Command::LoadModel(p.into()),
            },
            CommandCode::WriteStats => match self.value {
                0.0 => Command::WriteStats { reset: false },
                1.0 => Command::WriteStats { reset: true },
                v => {
                    return Err(format!("write-stats value = {v}: expected 0 (keep the histograms) or 1 (reset them)"));
                }
            },
            CommandCode::Shutdown => Command::Shutdown,
        })
    }

    /// A request with no arguments.
    pub fn new(code: CommandCode) -> Self {
        Self {
            schema: SCHEMA,
            code: code as u32,
            id: 0,
            value: 0.0,
            text: Text::new(""),
            metric_dim: 0,
            metric: [0.0; MAX_METRIC],
        }
    }
}

/// Reply status codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ReplyCode {
    /// Done.
    Ok = 0,
    /// The request was malformed (unknown code, bad argument).
    BadRequest = 1,
    /// Not possible in the current state.
    Refused = 2,
    /// The request failed (e.g. the model file could not be loaded).
    Failed = 3,
}

impl ReplyCode {
    /// Decodes a reply code.
    pub fn from_code(c: u32) -> Option<Self> {
        Some(match c {
            0 => Self::Ok,
            1 => Self::BadRequest,
            2 => Self::Refused,
            3 => Self::Failed,
            _ => return None,
        })
    }
}

/// A command reply: a status code, a message and the telemetry at the time of the reply.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::Reply")]
pub struct Reply {
    /// Must be [`SCHEMA`].
    pub schema: u32,
    /// [`ReplyCode`].
    pub code: u32,
    /// Explanation.
    pub message: Text,
    /// Telemetry snapshot.
    pub status: Telemetry,
}

impl Reply {
    /// A reply.
    pub fn new(code: ReplyCode, message: &str, status: Telemetry) -> Self {
        Self { schema: SCHEMA, code: code as u32, message: Text::new(message), status }
    }
}

/// The iceoryx2 service type every reblend process uses (inter-process, not thread-safe).
pub type Iox = iceoryx2::service::ipc::Service;
/// A node of reblend's service type.
pub type IoxNode = Node<Iox>;
/// The env service.
pub type EnvService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Iox, EnvUpdate, ()>;
/// The telemetry service.
pub type TelemetryService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Iox, Telemetry, ()>;
/// The command service.
pub type CommandService = iceoryx2::service::port_factory::request_response::PortFactory<Iox, Request, (), Reply, ()>;

/// A wake-up event service (env-ready, command-ready).
pub type WakeService = iceoryx2::service::port_factory::event::PortFactory<Iox>;

/// Opens (`create`: or creates) a wake-up event service with reblend's QoS.
pub fn wake_service(node: &Node<Iox>, name: &str, create: bool) -> Result<WakeService, String> {
    let b = node
        .service_builder(&service_name(name)?)
        .event()
        .max_notifiers(qos::WAKE_MAX_NOTIFIERS)
        .max_listeners(qos::WAKE_MAX_LISTENERS)
        .max_nodes(qos::WAKE_MAX_NODES);
    if create {
        b.open_or_create().map_err(|e| format!("{name}: {e:?}"))
    } else {
        b.open().map_err(|e| format!("{name}: {e:?}"))
    }
}

/// A client's side of a wake-up event: after publishing env updates or sending a request,
/// [`Waker::wake`] lets the daemon's thread sleep until there is work instead of polling.
/// Best effort: without the event (an older daemon, or no free notifier) the daemon still
/// finds the work at its next fallback poll.
pub struct Waker(Option<iceoryx2::port::notifier::Notifier<Iox>>);

impl Waker {
    /// The notifier of event `name` (see [`ServiceNames`]), or a no-op one.
    pub fn open(node: &Node<Iox>, name: &str) -> Self {
        Self(wake_service(node, name, false).ok().and_then(|s| s.notifier_builder().create().ok()))
    }

    /// Wakes the daemon's thread (errors ignored: it polls as a fallback).
    pub fn wake(&self) {
        if let Some(n) = &self.0 {
            let _ = n.notify();
        }
    }

    /// True if the event is connected (the daemon will wake at once).
    pub fn is_live(&self) -> bool {
        self.0.is_some()
    }
}

/// The daemon's side of a wake-up event.
pub struct WakeListener {
    listener: iceoryx2::port::listener::Listener<Iox>,
}

impl WakeListener {
    /// Opens or creates event `name` and listens on it.
    pub fn open(node: &Node<Iox>, name: &str) -> Result<Self, String> {
        let listener = wake_service(node, name, true)?
            .listener_builder()
            .create()
            .map_err(|e| format!("{name}: listener: {e:?}"))?;
        Ok(Self { listener })
    }

    /// Sleeps until a client's wake-up or `timeout`, then clears what is pending.
    pub fn wait(&self, timeout: std::time::Duration) {
        // SAFETY: the listener owns the descriptor for its lifetime, which spans this call.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        if crate::rt::fri_link::wait_readable(fd, timeout.as_nanos() as u64) {
            let _ = self.listener.try_wait(|_| {});
        }
    }
}

/// A robot frame service (measurements or commands).
pub type FrameService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Iox, FriFrame, ()>;
/// A robot event service.
pub type EventService = iceoryx2::service::port_factory::event::PortFactory<Iox>;

/// The four services of the iceoryx2 robot link (either side may come up first: both
/// open or create with the same QoS).
pub struct RobotServices {
    /// Measurement frames, robot → remote.
    pub msr: FrameService,
    /// Command frames, remote → robot.
    pub cmd: FrameService,
    /// "A measurement was published".
    pub msr_event: EventService,
    /// "A command was published".
    pub cmd_event: EventService,
}

/// Opens (or creates) the robot-link services with reblend's QoS.
pub fn robot_services(node: &Node<Iox>, names: &ServiceNames) -> Result<RobotServices, String> {
    let frames = |name: &str| {
        node.service_builder(&service_name(name)?)
            .publish_subscribe::<FriFrame>()
            .max_publishers(qos::ROBOT_MAX_PUBLISHERS)
            .max_subscribers(qos::ROBOT_MAX_SUBSCRIBERS)
            .max_nodes(qos::ROBOT_MAX_NODES)
            .subscriber_max_buffer_size(qos::ROBOT_BUFFER)
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| format!("{name}: {e:?}"))
    };
    let event = |name: &str| {
        node.service_builder(&service_name(name)?)
            .event()
            .max_notifiers(qos::ROBOT_MAX_EVENT_PORTS)
            .max_listeners(qos::ROBOT_MAX_EVENT_PORTS)
            .max_nodes(qos::ROBOT_MAX_NODES)
            .open_or_create()
            .map_err(|e| format!("{name}: {e:?}"))
    };
    Ok(RobotServices {
        msr: frames(&names.robot_msr)?,
        cmd: frames(&names.robot_cmd)?,
        msr_event: event(&names.robot_msr_event)?,
        cmd_event: event(&names.robot_cmd_event)?,
    })
}

fn service_name(name: &str) -> Result<ServiceName, String> {
    name.try_into().map_err(|e| format!("service name {name:?}: {e:?}"))
}

/// Opens (or, with `create`, creates) the env service with reblend's QoS.
pub fn env_service(node: &Node<Iox>, names: &ServiceNames, create: bool) -> Result<EnvService, String> {
    let b = node
        .service_builder(&service_name(&names.env)?)
        .publish_subscribe::<EnvUpdate>()
        .max_publishers(qos::ENV_MAX_PUBLISHERS)
        .max_subscribers(qos::ENV_MAX_SUBSCRIBERS)
        .max_nodes(qos::ENV_MAX_NODES)
        .subscriber_max_buffer_size(qos::ENV_BUFFER)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .enable_safe_overflow(true);
    if create {
        b.open_or_create().map_err(|e| format!("{}: {e:?}", names.env))
    } else {
        b.open().map_err(|e| format!("{}: {e:?}", names.env))
    }
}

/// Opens (or creates) the telemetry service with reblend's QoS.
pub fn telemetry_service(node: &Node<Iox>, names: &ServiceNames, create: bool) -> Result<TelemetryService, String> {
    let b = node
        .service_builder(&service_name(&names.telemetry)?)
        .publish_subscribe::<Telemetry>()
        .max_publishers(qos::TELEMETRY_MAX_PUBLISHERS)
        .max_subscribers(qos::TELEMETRY_MAX_SUBSCRIBERS)
        .max_nodes(qos::TELEMETRY_MAX_NODES)
        .subscriber_max_buffer_size(qos::TELEMETRY_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .history_size(1)
        .enable_safe_overflow(true);
    if create {
        b.open_or_create().map_err(|e| format!("{}: {e:?}", names.telemetry))
    } else {
        b.open().map_err(|e| format!("{}: {e:?}", names.telemetry))
    }
}

/// Opens (or creates) the command service with reblend's QoS (one server: the daemon).
pub fn command_service(node: &Node<Iox>, names: &ServiceNames, create: bool) -> Result<CommandService, String> {
    let b = node
        .service_builder(&service_name(&names.command)?)
        .request_response::<Request, Reply>()
        .max_servers(1)
        .max_clients(qos::COMMAND_MAX_CLIENTS)
        .max_nodes(qos::COMMAND_MAX_NODES)
        .max_active_requests_per_client(qos::COMMAND_MAX_ACTIVE_PER_CLIENT)
        .max_response_buffer_size(qos::COMMAND_RESPONSE_BUFFER)
        .max_loaned_requests(qos::COMMAND_MAX_ACTIVE_PER_CLIENT)
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .enable_fire_and_forget_requests(false);
    if create {
        b.open_or_create().map_err(|e| format!("{}: {e:?}", names.command))
    } else {
        b.open().map_err(|e| format!("{}: {e:?}", names.command))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_survives_any_bytes() {
        let mut t = Text::new("héllo");
        assert_eq!(t.get(), Ok("héllo"));
        t.len = u32::MAX; // clamped
        assert!(t.get().is_ok());
        t.bytes[0] = 0xff;
        assert!(t.get().is_err());
        let long = "é".repeat(200); // 400 bytes: cut at a char boundary
        assert_eq!(Text::new(&long).get().unwrap().len(), 256);
    }

    #[test]
    fn codes_reject_unknown_values() {
        assert!(CommandCode::from_code(0).is_none() && CommandCode::from_code(10).is_none());
        assert!(State::from_code(6).is_none() && ReplyCode::from_code(4).is_none());
        assert!(RejectReason::from_code(u32::MAX).is_none());
        assert_eq!(State::from_code(State::Fault as u32), Some(State::Fault));
    }

    #[test]
    fn instance_names_are_checked() {
        assert!(check_instance("test-1_a").is_ok());
        assert!(
            check_instance("").is_err() && check_instance("a/b").is_err() && check_instance(&"x".repeat(65)).is_err()
        );
    }
}
