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

/// What an outcome request asks the robot to score its current pose against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum OutcomeTask {
    /// Only the pose: no target, `error_m` is NaN.
    Pose = 0,
    /// Reaching (Sec. VI-B): `q` is a table position, the target its base-frame point
    /// ([`crate::tasks::reach::target`]); `error_m` is the flange's distance to it.
    Reach = 1,
    /// Pouring (Sec. VI-C): set up a scene and pause the world — `q` is
    /// [`crate::tasks::pour::Scene::encode`]'s 8 values. The answer carries the reading.
    PourScene = 2,
    /// Pouring: refill cup A, zero the balance, start the scene's clock (and the 10 Hz
    /// stream of cup B's position to reblendd). lwr-sim holds the clock at 0 until the
    /// first command of the movement ([`crate::lwr::fri::MOVING_INT`]), so the scene's times
    /// count from the movement's start. `q` is empty (the pour is numbered one past the
    /// last), or holds the pour's number `k` (a whole number, 1 to 2^53), from which the
    /// balance's noise is drawn ([`crate::tasks::pour::World::go_numbered`]).
    PourGo = 3,
    /// Pouring: only read the balance and where the corn is. `q` is empty.
    Pour = 4,
}

/// The pouring world's state in an [`Outcome`] (NaN without a pouring world).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct PourReading {
    /// The balance under cup B, one reading now \[kg\].
    pub balance: f64,
    /// Corn in cup B \[kg\].
    pub caught: f64,
    /// Corn on the table \[kg\].
    pub spilled: f64,
    /// Corn still in cup A \[kg\].
    pub left: f64,
    /// Time since the pour began \[s\].
    pub time_s: f64,
    /// Cup B's table position now \[m\].
    pub cup_b_x: f64,
}

impl PourReading {
    const NONE: Self = Self {
        balance: f64::NAN,
        caught: f64::NAN,
        spilled: f64::NAN,
        left: f64::NAN,
        time_s: f64::NAN,
        cup_b_x: f64::NAN,
    };
}

/// A request for the outcome of an execution (`robot/outcome` service, client → lwr-sim).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::OutcomeRequest")]
pub struct OutcomeRequest {
    /// Must be [`SCHEMA`].
    pub schema: u32,
    /// [`OutcomeTask`] code.
    pub task: u32,
    /// Components of `q` used.
    pub q_dim: u32,
    /// The task's state (for reaching, the table position \[m\]).
    pub q: [f64; MAX_Q],
}

/// The robot's answer: its measured pose now, and its error to the target it was given.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::Outcome")]
pub struct Outcome {
    /// [`SCHEMA`].
    pub schema: u32,
    /// [`ReplyCode`]: `Ok`, or `BadRequest` with the reason in `message`.
    pub code: u32,
    /// Robot cycles so far.
    pub cycles: u64,
    /// Simulated time \[s\] (cycles × sample time).
    pub sim_time_s: f64,
    /// Measured joint positions \[rad\].
    pub joints: [f64; 7],
    /// Flange position in the base frame \[m\] (forward kinematics of `joints`).
    pub flange_position: [f64; 3],
    /// Flange orientation, row-major rotation matrix.
    pub flange_rotation: [f64; 9],
    /// The target \[m\] (NaN for [`OutcomeTask::Pose`]).
    pub target: [f64; 3],
    /// Distance from the flange to the target \[m\] (NaN for [`OutcomeTask::Pose`]).
    pub error_m: f64,
    /// The pouring world's state (NaN without one).
    pub pour: PourReading,
    /// Why a request was refused.
    pub message: Text,
}

/// The largest pour number a [`OutcomeTask::PourGo`] may carry (2^53: every whole number up
/// to it is exact in an `f64`).
pub const MAX_POUR_NUMBER: f64 = 9_007_199_254_740_992.0;

impl OutcomeRequest {
    /// A request for `task` at `q` (at most [`MAX_Q`] components are sent).
    pub fn new(task: OutcomeTask, q: &[f64]) -> Self {
        let n = q.len().min(MAX_Q);
        let mut r = Self { schema: SCHEMA, task: task as u32, q_dim: n as u32, q: [0.0; MAX_Q] };
        r.q[..n].copy_from_slice(&q[..n]);
        r
    }

    /// Validates a request read from shared memory: the task and its state.
    pub fn decode(&self) -> Result<(OutcomeTask, &[f64]), String> {
        if self.schema != SCHEMA {
            return Err(format!("schema version {} (this lwr-sim speaks {SCHEMA})", self.schema));
        }
        let task = match self.task {
            0 => OutcomeTask::Pose,
            1 => OutcomeTask::Reach,
            2 => OutcomeTask::PourScene,
            3 => OutcomeTask::PourGo,
            4 => OutcomeTask::Pour,
            t => return Err(format!("unknown outcome task {t} (0 pose, 1 reach, 2 pour-scene, 3 pour-go, 4 pour)")),
        };
        let n = self.q_dim as usize;
        if n > MAX_Q {
            return Err(format!("q has {n} components, at most {MAX_Q}"));
        }
        let q = &self.q[..n];
        if q.iter().any(|v| !v.is_finite()) {
            return Err("q has a non-finite component".into());
        }
        if task == OutcomeTask::Reach && n != 2 {
            return Err(format!("a reaching outcome needs a 2-D table position, got {n} components"));
        }
        if task == OutcomeTask::PourScene {
            crate::tasks::pour::Scene::decode(q)?;
        }
        if task == OutcomeTask::PourGo {
            match q {
                [] => {}
                [k] if *k >= 1.0 && *k <= MAX_POUR_NUMBER && k.fract() == 0.0 => {}
                [k] => return Err(format!("pour number {k}: must be a whole number from 1 to 2^53")),
                _ => return Err(format!("a pour's go takes at most its number, got {n} components")),
            }
        }
        Ok((task, q))
    }
}

impl Outcome {
    /// The outcome of measured `joints` after `cycles` of `sample_time` \[s\] for `req`,
    /// acting on the pouring `world` if the robot has one; a request that fails validation
    /// gets a refusal naming why.
    pub fn answer(
        req: &OutcomeRequest,
        joints: &[f64; 7],
        cycles: u64,
        sample_time: f64,
        world: Option<&mut crate::tasks::pour::World>,
    ) -> Self {
        let mut o = Self {
            schema: SCHEMA,
            code: ReplyCode::Ok as u32,
            cycles,
            sim_time_s: cycles as f64 * sample_time,
            joints: *joints,
            flange_position: [f64::NAN; 3],
            flange_rotation: [f64::NAN; 9],
            target: [f64::NAN; 3],
            error_m: f64::NAN,
            pour: PourReading::NONE,
            message: Text::new(""),
        };
        let pose = crate::lwr::kinematics::forward(joints);
        o.flange_position = pose.translation.to_array();
        let m = pose.matrix3;
        for (r, row) in o.flange_rotation.chunks_exact_mut(3).enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = m.col(c)[r];
            }
        }
        match req.decode() {
            Err(e) => {
                o.code = ReplyCode::BadRequest as u32;
                o.message = Text::new(&e);
            }
            Ok((OutcomeTask::Pose, _)) => {}
            Ok((OutcomeTask::Reach, q)) => {
                let t = crate::tasks::reach::target(q);
                o.target = t.to_array();
                o.error_m = (pose.translation - t).length();
            }
            Ok((task, q)) => match world {
                None => {
                    o.code = ReplyCode::BadRequest as u32;
                    o.message = Text::new("this robot has no pouring world (start lwr-sim with --world pour)");
                }
                Some(w) => {
                    match task {
                        OutcomeTask::PourScene => {
                            if let Ok(scene) = crate::tasks::pour::Scene::decode(q) {
                                w.set_scene(scene);
                            }
                        }
                        OutcomeTask::PourGo => match q {
                            // Validated by `decode`: a whole number in [1, 2^53].
                            [k] => w.go_numbered(*k as u64),
                            _ => w.go(),
                        },
                        _ => {}
                    }
                    let m = w.masses();
                    o.pour = PourReading {
                        // Only a reading draws the balance's noise (see World::go).
                        balance: if task == OutcomeTask::Pour { w.read_balance() } else { w.balance_rounded() },
                        caught: m.caught,
                        spilled: m.spilled,
                        left: m.left,
                        time_s: w.time(),
                        cup_b_x: w.cup_b_x(),
                    };
                }
            },
        }
        o
    }
}

/// Controller states (DESIGN.md "States"), as telemetry codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum State {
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
    /// Env updates lost before the daemon read them (a subscriber buffer overflowed while
    /// its ingest thread was starved), counted from the gaps in each publisher's `seq`. Every
    /// update a client sent is received or dropped.
    pub env_dropped: u64,
    /// Code of the last [`RejectReason`].
    pub last_reject: u32,
    /// Components used in `q`.
    pub q_dim: u32,
    /// Current environment state: the newest valid one applied. While Running the blend
    /// glides toward it; in Done it is what the next start blends at, and the pose held may
    /// be the static blend of an earlier q (an update after the movement settled does not
    /// move it: `top_weight` then differs from `top_target`).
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
        let metric = crate::metric::Metric::from_z(2, &[1.0, 0.5, 0.0, 2.0]).unwrap();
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
    fn an_outcome_names_what_was_wrong_with_its_request_and_scores_the_pose_it_was_given() {
        let home = crate::lwr::HOME_DEG.map(f64::to_radians);
        let pose = crate::lwr::kinematics::forward(&home);
        let ok = Outcome::answer(&OutcomeRequest::new(OutcomeTask::Reach, &[0.8, 0.6]), &home, 2000, 1e-3, None);
        assert_eq!(ok.code, ReplyCode::Ok as u32);
        assert_eq!(ok.sim_time_s, 2.0);
        let t = crate::tasks::reach::target(&[0.8, 0.6]);
        assert_eq!(ok.target, t.to_array());
        assert!((ok.error_m - (pose.translation - t).length()).abs() < 1e-15);
        assert_eq!(ok.flange_position, pose.translation.to_array());
        let only_pose = Outcome::answer(&OutcomeRequest::new(OutcomeTask::Pose, &[]), &home, 1, 1e-3, None);
        assert_eq!(only_pose.code, ReplyCode::Ok as u32);
        assert!(only_pose.error_m.is_nan() && only_pose.flange_position[0].is_finite());
        let refused = |r: OutcomeRequest, says: &str| {
            let o = Outcome::answer(&r, &home, 1, 1e-3, None);
            assert_eq!(o.code, ReplyCode::BadRequest as u32);
            let msg = o.message.get().unwrap();
            assert!(msg.contains(says), "{msg}");
        };
        refused(OutcomeRequest::new(OutcomeTask::Reach, &[0.8, 0.6, 0.1]), "2-D table position");
        refused(OutcomeRequest::new(OutcomeTask::Reach, &[f64::NAN, 0.6]), "non-finite");
        refused(OutcomeRequest { task: 9, ..OutcomeRequest::new(OutcomeTask::Pose, &[]) }, "unknown outcome task 9");
        refused(OutcomeRequest { q_dim: 1000, ..OutcomeRequest::new(OutcomeTask::Pose, &[]) }, "at most");
        refused(OutcomeRequest { schema: 1, ..OutcomeRequest::new(OutcomeTask::Pose, &[]) }, "schema version 1");
    }

    #[test]
    fn pouring_outcomes_set_the_scene_start_the_pour_and_read_the_balance() {
        use crate::tasks::pour::{INITIAL_MASS, Scene, World};
        let home = crate::tasks::pour::start_pose().unwrap();
        let scene = Scene::moving(0.2, 0.9, 1.3, 2.0, 0.05);
        let req = |t, q: &[f64]| OutcomeRequest::new(t, q);
        // No world: refused, naming how to get one.
        let o = Outcome::answer(&req(OutcomeTask::PourGo, &[]), &home, 1, 1e-3, None);
        assert!(o.message.get().unwrap().contains("--world pour"));
        let mut w = World::new(Scene::still(0.1, 1.1), 7);
        for (bad, says) in [
            (vec![0.2, 0.9], "8 values"),
            (vec![0.9, 0.9, 1.3, 2.0, 0.05, -1.0, 0.2, 1.0], "m = 0.9"),
            (vec![0.2, 0.9, 3.0, 2.0, 0.05, -1.0, 0.2, 1.0], "x1 = 3"),
            (vec![0.2, 0.9, 1.3, 2.0, 9.0, -1.0, 0.2, 1.0], "speed = 9"),
            (vec![0.2, 0.9, 1.3, 2.0, 0.05, -1.0, 0.2, 0.5], "stream = 0.5"),
        ] {
            let o = Outcome::answer(&req(OutcomeTask::PourScene, &bad), &home, 1, 1e-3, Some(&mut w));
            assert_eq!(o.code, ReplyCode::BadRequest as u32);
            assert!(o.message.get().unwrap().contains(says), "{:?}", o.message.get());
        }
        assert_eq!(w.scene(), &Scene::still(0.1, 1.1), "a refused scene changes nothing");
        let o = Outcome::answer(&req(OutcomeTask::PourScene, &scene.encode()), &home, 1, 1e-3, Some(&mut w));
        assert_eq!(o.code, ReplyCode::Ok as u32);
        assert_eq!((o.pour.left, o.pour.caught, o.pour.time_s, o.pour.cup_b_x), (INITIAL_MASS, 0.0, 0.0, 0.9));
        assert_eq!(w.scene(), &scene);
        assert!(!w.running());
        w.step(1.0, &home);
        assert_eq!(w.time(), 0.0, "paused until go");
        Outcome::answer(&req(OutcomeTask::PourGo, &[]), &home, 1, 1e-3, Some(&mut w));
        assert!(w.running());
        for _ in 0..3000 {
            w.step(1e-3, &home);
        }
        let o = Outcome::answer(&req(OutcomeTask::Pour, &[]), &home, 1, 1e-3, Some(&mut w));
        assert!((o.pour.time_s - 3.0).abs() < 1e-9 && (o.pour.cup_b_x - 0.95).abs() < 1e-9, "{:?}", o.pour);
        assert_eq!(o.pour.left, INITIAL_MASS, "the start pose holds cup A upright");
    }

    /// A go may carry the pour's number: the balance's noise is drawn from it, so a pour
    /// executed again under its number reads what its first attempt (and the `k`-th pour of
    /// a fresh world) read, whatever was poured in between.
    #[test]
    fn a_numbered_go_draws_the_balance_noise_of_its_number() {
        use crate::tasks::pour::{Scene, World};
        let home = crate::tasks::pour::start_pose().unwrap();
        let go = |w: &mut World, q: &[f64]| {
            Outcome::answer(&OutcomeRequest::new(OutcomeTask::PourGo, q), &home, 1, 1e-3, Some(w))
        };
        let readings = |w: &mut World| -> Vec<f64> {
            (0..200)
                .map(|_| {
                    Outcome::answer(&OutcomeRequest::new(OutcomeTask::Pour, &[]), &home, 1, 1e-3, Some(&mut *w))
                        .pour
                        .balance
                })
                .collect()
        };
        let scene = Scene::still(0.2, 1.1);
        let mut w = World::new(scene, 7);
        for (bad, says) in [
            (vec![0.0], "pour number 0"),
            (vec![2.5], "pour number 2.5"),
            (vec![-3.0], "pour number -3"),
            (vec![2f64.powi(54)], "from 1 to 2^53"),
            (vec![1.0, 2.0], "at most its number, got 2"),
        ] {
            let o = go(&mut w, &bad);
            assert_eq!(o.code, ReplyCode::BadRequest as u32, "{bad:?}");
            assert!(o.message.get().unwrap().contains(says), "{bad:?}: {:?}", o.message.get());
        }
        assert_eq!(w.pours(), 0, "a refused go starts nothing");
        // The third pour of a fresh world, unnumbered...
        let mut fresh = World::new(scene, 7);
        for _ in 0..3 {
            go(&mut fresh, &[]);
        }
        assert_eq!(fresh.pours(), 3);
        let third = readings(&mut fresh);
        // ...reads the noise of pour number 3 after five others, and not that of number 2.
        for _ in 0..5 {
            go(&mut w, &[]);
        }
        assert_eq!(go(&mut w, &[3.0]).code, ReplyCode::Ok as u32);
        assert_eq!(w.pours(), 3);
        assert_eq!(readings(&mut w), third);
        go(&mut w, &[2.0]);
        assert_ne!(readings(&mut w), third);
        go(&mut w, &[]);
        assert_eq!(w.pours(), 3, "an unnumbered go follows the last number");
    }

    #[test]
    fn codes_reject_unknown_values() {
        assert!(CommandCode::from_code(0).is_none() && CommandCode::from_code(13).is_none());
        assert!(State::from_code(7).is_none() && ReplyCode::from_code(5).is_none());
        assert!(RejectReason::from_code(u32::MAX).is_none());
        assert_eq!(State::from_code(State::Fault as u32), Some(State::Fault));
    }
}
