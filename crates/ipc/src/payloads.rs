//! Every message on reblend's iceoryx2 services: `#[repr(C)]`, fixed-size,
//! [`ZeroCopySend`] with an explicit type name and [`SCHEMA`] first; each field valid for
//! any bit pattern. A client can write anything into shared memory: [`Request::decode`]
//! validates, and [`Command::encode`] is the one way our clients build a request.

use iceoryx2::prelude::*;

use super::{MAX_DOF, MAX_METRIC, MAX_Q, SCHEMA, TEXT, TOP_WEIGHTS};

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
/// links decode (and validate) with the same codec, [`reblend_lwr::fri`]. `len` and the bytes
/// are untrusted like every payload: [`FriFrame::frame`] clamps, the codec checks the rest.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::FriFrame")]
pub struct FriFrame {
    /// Must be [`SCHEMA`].
    pub schema: u32,
    /// Bytes used.
    pub len: u32,
    /// The datagram (a measurement is [`reblend_lwr::fri::MSR_SIZE`] bytes, a command
    /// [`reblend_lwr::fri::CMD_SIZE`]).
    pub bytes: [u8; FRI_FRAME],
}

/// Capacity of a [`FriFrame`]: the larger FRI datagram, the measurement.
pub const FRI_FRAME: usize = reblend_lwr::fri::MSR_SIZE;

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
    /// Sender's sequence number: 0, 1, 2, … per publisher (the daemon counts a gap as
    /// updates dropped on the way).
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

/// Which check put the controller into Fault (telemetry `last_fault.code`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum FaultCode {
    /// No fault yet.
    None = 0,
    /// No measurement arrived in time: the robot link is lost.
    RobotLost = 1,
    /// The robot link failed to send or receive (an I/O error).
    LinkIo = 2,
    /// A measured joint position is NaN or infinite (`index`: the joint).
    NonFiniteMeasurement = 3,
    /// The robot left command mode (FRI monitor mode) while the arm was moving.
    NotCommanding = 4,
    /// The blend produced a non-finite value.
    NonFiniteBlend = 5,
    /// The blend refused to step (a bad time step or output buffer: a bug).
    BlendStep = 6,
    /// The robot's drives were switched off (FRI `power` = 0) while the arm was moving.
    DrivesOff = 7,
}

impl FaultCode {
    /// Decodes a telemetry code.
    pub fn from_code(c: u32) -> Option<Self> {
        Some(match c {
            0 => Self::None,
            1 => Self::RobotLost,
            2 => Self::LinkIo,
            3 => Self::NonFiniteMeasurement,
            4 => Self::NotCommanding,
            5 => Self::NonFiniteBlend,
            6 => Self::BlendStep,
            7 => Self::DrivesOff,
            _ => return None,
        })
    }

    /// Human-readable.
    pub fn describe(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::RobotLost => "robot link lost: no measurement within robot.timeout",
            Self::LinkIo => "robot link I/O error",
            Self::NonFiniteMeasurement => "a measured joint position is not finite",
            Self::NotCommanding => "the robot left command mode while moving",
            Self::NonFiniteBlend => "the blend produced a non-finite value",
            Self::BlendStep => "the blend refused to step",
            Self::DrivesOff => "the robot's drives went off while moving (FRI power = 0)",
        }
    }
}

/// Why the controller entered Fault: which check, which joint or entry, and when. `Copy`,
/// so the RT thread records it without allocating; telemetry carries the last one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::FaultCause")]
pub struct FaultCause {
    /// [`FaultCode`].
    pub code: u32,
    /// The joint (or database entry) concerned; [`FaultCause::NO_INDEX`] if none.
    pub index: u32,
    /// The controller tick at which it happened.
    pub tick: u64,
}

impl FaultCause {
    /// `index` when no joint or entry is concerned.
    pub const NO_INDEX: u32 = u32::MAX;
    /// No fault.
    pub const NONE: Self = Self { code: FaultCode::None as u32, index: Self::NO_INDEX, tick: 0 };

    /// A cause of `code` at `tick`, for joint or entry `index` if any.
    pub fn new(code: FaultCode, index: Option<usize>, tick: u64) -> Self {
        Self { code: code as u32, index: index.map_or(Self::NO_INDEX, |i| i.min(u32::MAX as usize - 1) as u32), tick }
    }

    /// One line: "robot link lost … (tick 1234)", "… (joint 3, tick 17)"; "none" if none.
    pub fn describe(&self) -> String {
        match FaultCode::from_code(self.code) {
            Some(FaultCode::None) => "none".into(),
            Some(c) if self.index != Self::NO_INDEX => {
                let what = if c == FaultCode::NonFiniteMeasurement { "joint" } else { "index" };
                format!("{} ({what} {}, tick {})", c.describe(), self.index, self.tick)
            }
            Some(c) => format!("{} (tick {})", c.describe(), self.tick),
            None => format!("unknown fault code {} (tick {})", self.code, self.tick),
        }
    }
}

/// Controller states (DESIGN.md "States"), as telemetry codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControllerState {
    /// No model.
    Idle = 0,
    /// Model loaded, holding (the commanded pose while the robot executes commands, else
    /// the measured one).
    Ready = 1,
    /// Executing.
    Running = 2,
    /// Movement finished, holding the final pose.
    Done = 3,
    /// Robot lost, robot refused, or non-finite output: holding.
    Fault = 4,
    /// Stopping: decelerating to a hold.
    Stopping = 5,
    /// Moving to the blend's start pose (the `home` command), then Ready.
    Homing = 6,
}

impl ControllerState {
    /// Decodes a telemetry code.
    pub fn from_code(c: u32) -> Option<Self> {
        Some(match c {
            0 => Self::Idle,
            1 => Self::Ready,
            2 => Self::Running,
            3 => Self::Done,
            4 => Self::Fault,
            5 => Self::Stopping,
            6 => Self::Homing,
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
            Self::Homing => "homing",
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
    /// [`ControllerState`] code.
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
    /// Env updates lost unread (a starved ingest thread's buffer overflowed), from `seq` gaps.
    pub env_dropped: u64,
    /// Code of the last [`RejectReason`].
    pub last_reject: u32,
    /// Components used in `q`.
    pub q_dim: u32,
    /// The environment state in force (the newest valid one applied): Running glides toward
    /// it; in Done the next start blends at it (the pose held may be an earlier q's).
    pub q: [f64; MAX_Q],
    /// Indices of the largest weights.
    pub top_index: [u32; TOP_WEIGHTS],
    /// Their weights now.
    pub top_weight: [f64; TOP_WEIGHTS],
    /// The weights they glide to (the target weights at the current `q`).
    pub top_target: [f64; TOP_WEIGHTS],
    /// DoF used in `setpoint`.
    pub dofs: u32,
    /// Blend phase (0 at start, 1 at the nominal end).
    pub phase: f64,
    /// Last setpoint sent to the robot \[rad\].
    pub setpoint: [f64; MAX_DOF],
    /// The robot's last measurement \[rad\] (the previous one when none came).
    pub measured: [f64; MAX_DOF],
    /// The command's velocity over the last step \[rad/s\]…
    pub velocity: [f64; MAX_DOF],
    /// …and its change per second between the last two ticks \[rad/s²\].
    pub acceleration: [f64; MAX_DOF],
    /// Allocations made on the RT thread after warm-up (must stay 0).
    pub rt_allocations: u64,
    /// Models loaded since start (a swap increments it).
    pub model_generation: u64,
    /// Faults since start.
    pub faults: u64,
    /// Ticks whose setpoint the joint limiter changed.
    pub limited_ticks: u64,
    /// `α_s` in force \[1/s\] (0: no model).
    pub alpha_s: f64,
    /// Weight filter in force: 0 none, 1 first (eq. 12), 2 second.
    pub filter: u32,
    /// 1 while the run is being recorded.
    pub recording: u32,
    /// 1 if every requested real-time setting (SCHED_FIFO, mlockall, affinity) was granted.
    pub realtime_ok: u32,
    /// Joints whose setpoint lies outside `limits.position_deg`, one bit each (bit j: joint
    /// j): a robot that stands outside them is held where it is or brought inside, never
    /// jumped (ARCHITECTURE decision 45); 0 when every joint is inside.
    pub outside_limits: u32,
    /// Why the last fault happened ([`FaultCause::NONE`] if none yet).
    pub last_fault: FaultCause,
}

impl Telemetry {
    /// All zero, current schema.
    pub fn empty() -> Self {
        Self {
            schema: SCHEMA,
            state: ControllerState::Idle as u32,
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
            env_dropped: 0,
            last_reject: 0,
            q_dim: 0,
            q: [0.0; MAX_Q],
            top_index: [0; TOP_WEIGHTS],
            top_weight: [0.0; TOP_WEIGHTS],
            top_target: [0.0; TOP_WEIGHTS],
            dofs: 0,
            phase: 0.0,
            setpoint: [0.0; MAX_DOF],
            measured: [0.0; MAX_DOF],
            velocity: [0.0; MAX_DOF],
            acceleration: [0.0; MAX_DOF],
            rt_allocations: 0,
            model_generation: 0,
            faults: 0,
            limited_ticks: 0,
            alpha_s: 0.0,
            filter: 0,
            recording: 0,
            realtime_ok: 1,
            outside_limits: 0,
            last_fault: FaultCause::NONE,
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
    /// Leave Fault/Done: back to Ready, holding the commanded pose while the robot executes
    /// commands, else the measured one.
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
    /// Record the run to the new MCAP file at `text` (an absolute path).
    RecordStart = 10,
    /// End the recording.
    RecordStop = 11,
    /// Move to the blend's start pose at the current q (within the limits), then Ready.
    Home = 12,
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
            10 => Self::RecordStart,
            11 => Self::RecordStop,
            12 => Self::Home,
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
    SetMetric(reblend_maths::metric::Metric),
    /// Load the model at this (non-empty) path.
    LoadModel(std::path::PathBuf),
    /// Write the statistics files; with `reset`, empty the histograms afterwards.
    WriteStats {
        /// Start a new measurement window after writing.
        reset: bool,
    },
    /// Shut the daemon down.
    Shutdown,
    /// Record to this new file (an absolute path).
    RecordStart(std::path::PathBuf),
    /// End the recording.
    RecordStop,
    /// Move to the start pose.
    Home,
}

impl Command {
    /// The request that carries this command, with request id `id` (0: none; see
    /// [`Request::id`]). [`Request::decode`] of the result gives the command back. Fails
    /// for an argument that does not fit the payload: a path over [`TEXT`] bytes or not
    /// UTF-8, a metric of more than [`MAX_Q`] dimensions.
    pub fn encode(&self, id: u64) -> Result<Request, String> {
        let mut r = Request::new(self.code());
        r.id = id;
        match self {
            Command::Status
            | Command::Start
            | Command::Stop
            | Command::Reset
            | Command::Shutdown
            | Command::RecordStop
            | Command::Home => {}
            Command::SetAlphaS(a) => r.value = *a,
            Command::SetMetric(m) => {
                let n = m.dim();
                if n == 0 || n > MAX_Q {
                    return Err(format!("metric dimension {n} must be 1..{MAX_Q}"));
                }
                r.metric_dim = n as u32;
                r.metric[..n * n].copy_from_slice(m.z());
            }
            Command::LoadModel(path) | Command::RecordStart(path) => {
                let text = path.to_str().ok_or_else(|| format!("{} is not valid UTF-8", path.display()))?;
                if text.is_empty() || text.len() > TEXT {
                    return Err(format!("a path must have 1 to {TEXT} bytes, {} has {}", path.display(), text.len()));
                }
                r.text = Text::new(text);
            }
            Command::WriteStats { reset } => r.value = if *reset { 1.0 } else { 0.0 },
        }
        Ok(r)
    }

    /// The command's code.
    pub fn code(&self) -> CommandCode {
        match self {
            Command::Status => CommandCode::Status,
            Command::Start => CommandCode::Start,
            Command::Stop => CommandCode::Stop,
            Command::Reset => CommandCode::Reset,
            Command::SetAlphaS(_) => CommandCode::SetAlphaS,
            Command::SetMetric(_) => CommandCode::SetMetric,
            Command::LoadModel(_) => CommandCode::LoadModel,
            Command::WriteStats { .. } => CommandCode::WriteStats,
            Command::Shutdown => CommandCode::Shutdown,
            Command::RecordStart(_) => CommandCode::RecordStart,
            Command::RecordStop => CommandCode::RecordStop,
            Command::Home => CommandCode::Home,
        }
    }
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
                let m = reblend_maths::metric::Metric::from_z(n, &self.metric[..n * n])
                    .map_err(|e| format!("metric: {e}"))?;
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
            CommandCode::RecordStart => match self.text.get()? {
                p if std::path::Path::new(p).is_absolute() => Command::RecordStart(p.into()),
                "" => return Err("record-start needs a file path".into()),
                p => return Err(format!("record-start needs an absolute path, got '{p}'")),
            },
            CommandCode::RecordStop => Command::RecordStop,
            CommandCode::Home => Command::Home,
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
    /// The daemon is busy with an earlier request of this kind (a model load): try again.
    Busy = 4,
}

impl ReplyCode {
    /// Decodes a reply code.
    pub fn from_code(c: u32) -> Option<Self> {
        Some(match c {
            0 => Self::Ok,
            1 => Self::BadRequest,
            2 => Self::Refused,
            3 => Self::Failed,
            4 => Self::Busy,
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
    /// The id of the request this answers: a client takes a reply only for its own
    /// request (a late reply to an earlier one, resent and given up on, is not it).
    pub id: u64,
    /// Explanation.
    pub message: Text,
    /// Telemetry snapshot.
    pub status: Telemetry,
}

impl Reply {
    /// A reply.
    pub fn new(code: ReplyCode, message: &str, status: Telemetry) -> Self {
        Self { schema: SCHEMA, code: code as u32, id: 0, message: Text::new(message), status }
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
    fn every_command_encodes_to_a_request_that_decodes_to_it() {
        let metric = reblend_maths::metric::Metric::from_z(2, &[1.0, 0.5, 0.0, 2.0]).unwrap();
        let commands = [
            Command::Status,
            Command::Start,
            Command::Stop,
            Command::Reset,
            Command::SetAlphaS(0.8),
            Command::SetMetric(metric),
            Command::LoadModel("/var/lib/reblend/model.json".into()),
            Command::WriteStats { reset: false },
            Command::WriteStats { reset: true },
            Command::Shutdown,
            Command::RecordStart("/var/lib/reblend/run.mcap".into()),
            Command::RecordStop,
            Command::Home,
        ];
        for c in commands {
            let r = c.encode(42).unwrap();
            assert_eq!(r.id, 42);
            assert_eq!(r.decode().unwrap(), c);
        }
        assert!(Command::LoadModel("x".repeat(TEXT + 1).into()).encode(1).is_err());
        assert!(Command::LoadModel("".into()).encode(1).is_err());
        // A recording's path is the daemon's to create: absolute only.
        let relative = Command::RecordStart("run.mcap".into()).encode(1).unwrap();
        assert!(relative.decode().unwrap_err().contains("absolute path"));
    }

    #[test]
    fn codes_reject_unknown_values() {
        assert!(CommandCode::from_code(0).is_none() && CommandCode::from_code(13).is_none());
        assert!(ControllerState::from_code(7).is_none() && ReplyCode::from_code(5).is_none());
        assert!(RejectReason::from_code(u32::MAX).is_none());
        assert_eq!(ControllerState::from_code(ControllerState::Fault as u32), Some(ControllerState::Fault));
    }
}
