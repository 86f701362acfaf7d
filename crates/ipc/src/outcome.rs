//! The outcome service's payloads (`robot/outcome`, a client → lwr-sim): what a client asks
//! the simulated robot to score, and its answer. The answer is computed by the simulator
//! (`reblend-sim`); this module only defines and validates the wire form.

use iceoryx2::prelude::*;

use crate::{MAX_Q, SCHEMA, Text};

/// What an outcome request asks the robot to score its current pose against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum OutcomeTask {
    /// Only the pose: no target, `error_m` is NaN.
    Pose = 0,
    /// Reaching (Sec. VI-B): `q` is a table position, the target its base-frame point
    /// (the simulator's reaching task); `error_m` is the flange's distance to it.
    Reach = 1,
    /// Pouring (Sec. VI-C): set up a scene and pause the world — `q` is
    /// the simulator's pouring scene, 8 values (it validates them). The answer carries the reading.
    PourScene = 2,
    /// Pouring: refill cup A, zero the balance, start the scene's clock (and the 10 Hz
    /// stream of cup B's position to reblendd). lwr-sim holds the clock at 0 until the
    /// first command of the movement ([`reblend_lwr::fri::MOVING_INT`]), so the scene's times
    /// count from the movement's start. `q` is empty (the pour is numbered one past the
    /// last), or holds the pour's number `k` (a whole number, 1 to 2^53), from which the
    /// balance's noise is drawn.
    PourGo = 3,
    /// Pouring: only read the balance and where the corn is. `q` is empty.
    Pour = 4,
    /// The moving table target (`lwr-sim --world reach-target`): set the target's path —
    /// `q` is the simulator's path, 5 values `x0, y0, x1, y1, move_s` (it validates them).
    /// Its clock runs while the arm executes a movement ([`reblend_lwr::fri::MOVING_INT`]),
    /// and meanwhile lwr-sim streams the target, seen through its camera, to reblendd.
    ReachPath = 5,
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
    /// No pouring world: every field NaN.
    pub const NONE: Self = Self {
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
    /// [`ReplyCode`](crate::ReplyCode): `Ok`, or `BadRequest` with the reason in `message`.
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

    /// Validates a request read from shared memory: the task and the shape of its state
    /// (a pouring scene's values are the simulator's to check).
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
            5 => OutcomeTask::ReachPath,
            t => {
                return Err(format!(
                    "unknown outcome task {t} (0 pose, 1 reach, 2 pour-scene, 3 pour-go, 4 pour, 5 reach-path)"
                ));
            }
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
