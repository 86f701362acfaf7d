//! The pouring task of Sec. VI-C in simulation: corn poured from cup A, rigidly on the LWR
//! 4+'s flange, into cup B on a line on the table, measured by a balance under cup B.
//! `q = (m, x)`: the amount to pour \[kg\] and cup B's position on its line \[m\].
//!
//! # The world
//! Everything here is a function of the *joints*: the flange pose by forward kinematics
//! decides where cup A is and how far it is tilted, as on the real robot.
//!
//! **Cup A** is a cylinder (radius [`CUP_A_RADIUS`], height [`CUP_A_HEIGHT`]) whose axis
//! is the flange's x axis and whose base centre is [`CUP_A_OFFSET`] out along the flange's
//! z axis (a bracket beside the flange). Its tilt `θ` is the angle between its axis and
//! the vertical; its **spout** is the lowest point of its rim.
//!
//! **What cup A holds at tilt `θ`.** A granular surface stands at up to its angle of
//! repose `φ` ([`REPOSE_DEG`]) from the horizontal. At the limit the surface passes
//! through the spout and rises away from it at `φ`, so in cup coordinates (axis `z` from
//! the base, `x` toward the spout) it is the plane `z = h − (r − x) tan(θ − φ)`. The volume
//! of the cylinder below it is
//! `V(θ) = ∫_{−r}^{r} 2√(r² − x²) · clamp(h − (r − x) tan(θ − φ), 0, h) dx`
//! (the full cup for `θ ≤ φ`, nothing for `θ − φ ≥ 90°`), which is `πr²(h − r tan(θ − φ))`
//! while the plane stays above the base, and is integrated numerically (Simpson) once it
//! cuts it. Cup A can hold `ρ_b V(θ)` with the bulk density `ρ_b` ([`BULK_DENSITY`]).
//!
//! **Outflow.** What exceeds `ρ_b V(θ)` leaves over the spout at a rate bounded by
//! Beverloo's law for granular discharge `W = C ρ_b √g (D − k d)^{5/2}`
//! ([`beverloo_rate`]; `C` [`BEVERLOO_C`], `k` [`BEVERLOO_K`], grain size `d`
//! [`GRAIN_SIZE`], aperture `D` [`SPOUT_APERTURE`]): per step of `dt`,
//! `min(W dt, excess)`. Unlike a liquid's, the rate does not depend on the fill height.
//!
//! **The stream** leaves the spout with the spout's velocity and falls freely to cup B's
//! rim height; grains landing within [`CUP_B_RADIUS`] of cup B's axis (where cup B is when
//! they land) are caught, the rest is spilled on the table. A stream leaving below the rim
//! is caught only if the spout is inside cup B's opening.
//!
//! **The balance** under cup B reads the caught mass through a first-order lag
//! ([`BALANCE_LAG`]) plus Gaussian noise ([`BALANCE_NOISE`]), rounded to its resolution
//! ([`BALANCE_RESOLUTION`]): a kitchen-scale-like instrument. The flight time of the stream
//! (≤ 0.2 s) is within that lag and is not modelled separately.
//!
//! **Mass is conserved exactly**: left in cup A + caught + spilled = [`INITIAL_MASS`].
//!
//! Material values are those of dry maize kernels (`../shared/paper-notes.md`: bulk density
//! 0.72–0.78 g/cm³, angle of repose 23–30°, kernels 8–10 mm; Beverloo's `C ≈ 0.58`,
//! `k ≈ 1.4–1.5`). The cups are kitchen-sized choices: the paper gives no dimensions.
//!
//! # The table
//! Cup B's line is the base frame's y axis 0.55 m in front of the robot, on the table at
//! the robot base's height: table position `x` is the base-frame point
//! `(−0.55, −(x − 1.1), 0)` ([`cup_b_position`]), so the paper's `0.9 ≤ x ≤ 1.3` m spans
//! ±0.2 m to either side (the paper does not give its frame).
//!
//! # The demonstrations
//! A scripted expert ([`demonstration`]) stands in for kinesthetic teaching: from a common
//! start pose above the middle of the line, a joint-space minimum-jerk move to a pose that
//! holds cup A upright with its spout [`POUR_CLEARANCE`] above cup B's rim, then a tilt to
//! `θ_max` and back *about the spout* (full-pose IK at every sample, so the spout stays
//! over cup B's centre), a hold at `θ_max`, and stillness at the end while the balance
//! settles. `θ_max` is searched (by simulating this world along the demonstration) so that
//! the demonstration pours exactly `m` into cup B.

use std::path::Path;

use glam::{DAffine3, DMat3, DVec3};

use reblend_lwr::kinematics::{self, JOINTS, forward};
use reblend_maths::blend::{BlendOutput, BlendParams, BlendedPolicy};
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_maths::rng::Rng;
use reblend_maths::trajectory::{Trajectory, min_jerk};

/// Cup A's inner radius \[m\].
pub const CUP_A_RADIUS: f64 = 0.045;
/// Cup A's inner height \[m\].
pub const CUP_A_HEIGHT: f64 = 0.12;
/// Distance of cup A's base centre from the flange along the flange's z axis \[m\].
pub const CUP_A_OFFSET: f64 = 0.06;
/// Corn in cup A at the start of every pour \[kg\] (cup A holds 0.55 kg level-full).
pub const INITIAL_MASS: f64 = 0.45;
/// Bulk density of dry maize \[kg/m³\].
pub const BULK_DENSITY: f64 = 720.0;
/// Angle of repose of dry maize \[°\].
pub const REPOSE_DEG: f64 = 27.0;
/// Maize kernel size \[m\].
pub const GRAIN_SIZE: f64 = 0.008;
/// Beverloo's discharge coefficient.
pub const BEVERLOO_C: f64 = 0.58;
/// Beverloo's empty-annulus coefficient.
pub const BEVERLOO_K: f64 = 1.5;
/// Width of the stream's aperture over cup A's lip \[m\].
pub const SPOUT_APERTURE: f64 = 0.035;
/// Cup B's opening radius \[m\] (a 14 cm bowl).
pub const CUP_B_RADIUS: f64 = 0.07;
/// Cup B's rim height above the table \[m\].
pub const CUP_B_HEIGHT: f64 = 0.08;
/// The expert's spout height above cup B's rim \[m\].
pub const POUR_CLEARANCE: f64 = 0.12;
/// The balance's resolution \[kg\].
pub const BALANCE_RESOLUTION: f64 = 0.001;
/// The balance's time constant \[s\].
pub const BALANCE_LAG: f64 = 0.2;
/// The balance's noise, standard deviation \[kg\].
pub const BALANCE_NOISE: f64 = 0.0003;
/// The smallest pouring error the reward distinguishes \[kg\]: the balance's resolution.
/// The reward `1/|m_des − m_mes|` is capped at `1/REWARD_FLOOR` so it cannot divide by 0.
pub const REWARD_FLOOR: f64 = BALANCE_RESOLUTION;
/// Gravity \[m/s²\].
pub const G: f64 = 9.81;
/// How often the environment state is sent while pouring (the paper's 10 Hz) \[s\].
pub const ENV_PERIOD: f64 = 0.1;

/// The paper's state bounds: `m` \[kg\] and `x` \[m\].
pub const M_RANGE: (f64, f64) = (0.044, 0.38);
/// Cup B's positions on its line \[m\].
pub const X_RANGE: (f64, f64) = (0.9, 1.3);

/// Beverloo's discharge rate \[kg/s\] through [`SPOUT_APERTURE`].
pub fn beverloo_rate() -> f64 {
    BEVERLOO_C * BULK_DENSITY * G.sqrt() * (SPOUT_APERTURE - BEVERLOO_K * GRAIN_SIZE).powf(2.5)
}

/// Volume \[m³\] cup A holds at tilt `theta` \[rad\] (see the module doc).
pub fn capacity_volume(theta: f64) -> f64 {
    let (r, h) = (CUP_A_RADIUS, CUP_A_HEIGHT);
    let beta = theta - REPOSE_DEG.to_radians();
    if beta <= 0.0 {
        return std::f64::consts::PI * r * r * h;
    }
    if beta >= std::f64::consts::FRAC_PI_2 {
        return 0.0;
    }
    let t = beta.tan();
    if h >= 2.0 * r * t {
        return std::f64::consts::PI * r * r * (h - r * t);
    }
    // x = −r cos u: dx = r sin u du, the chord 2 r sin u.
    let height = |u: f64| (h - (r + r * u.cos()) * t).clamp(0.0, h);
    let n = 256;
    let du = std::f64::consts::PI / n as f64;
    let f = |k: usize| {
        let u = k as f64 * du;
        2.0 * r * r * u.sin() * u.sin() * height(u)
    };
    let mut s = f(0) + f(n);
    for k in 1..n {
        s += if k % 2 == 1 { 4.0 } else { 2.0 } * f(k);
    }
    s * du / 3.0
}

/// Mass \[kg\] cup A holds at tilt `theta`.
pub fn capacity(theta: f64) -> f64 {
    BULK_DENSITY * capacity_volume(theta)
}

/// The tilt at which cup A holds `mass`: the inverse of [`capacity`] (bisection).
pub fn tilt_holding(mass: f64) -> f64 {
    let (mut lo, mut hi) = (REPOSE_DEG.to_radians(), REPOSE_DEG.to_radians() + std::f64::consts::FRAC_PI_2);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if capacity(mid) > mass {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Cup B's base-frame position (centre of its base on the table) at table position `x`.
pub fn cup_b_position(x: f64) -> DVec3 {
    DVec3::new(-0.55, -(x - 1.1), 0.0)
}

/// Cup A where the flange is: its axis, tilt and spout.
#[derive(Debug, Clone, Copy)]
pub struct CupA {
    /// Unit axis, base to rim.
    pub axis: DVec3,
    /// Angle between the axis and the vertical \[rad\].
    pub tilt: f64,
    /// The lowest point of the rim \[m\].
    pub spout: DVec3,
}

/// Cup A at flange pose `flange`.
pub fn cup_a(flange: &DAffine3) -> CupA {
    let axis = flange.matrix3.x_axis;
    let base = flange.translation + CUP_A_OFFSET * flange.matrix3.z_axis;
    let rim = base + CUP_A_HEIGHT * axis;
    let down = DVec3::new(0.0, 0.0, -1.0);
    let across = down - down.dot(axis) * axis;
    // Upright (or upside down) every rim point is equally low: take the flange's y side.
    let w = if across.length() > 1e-9 { across.normalize() } else { flange.matrix3.y_axis };
    CupA { axis, tilt: axis.z.clamp(-1.0, 1.0).acos(), spout: rim + CUP_A_RADIUS * w }
}

/// Cup A at joints `q`.
pub fn cup_a_at(q: &[f64; JOINTS]) -> CupA {
    cup_a(&forward(q))
}

/// How cup B moves and what is asked, over the time since the pour began: `m` (changing to
/// `m_new` at `t_change` if given), cup B at `x0` until `t_move`, then toward `x1` at
/// `speed` \[m/s\], then still at `x1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene {
    /// Amount to pour \[kg\].
    pub m: f64,
    /// Cup B's start position \[m\].
    pub x0: f64,
    /// Cup B's end position \[m\].
    pub x1: f64,
    /// When cup B starts moving \[s\].
    pub t_move: f64,
    /// Cup B's speed \[m/s\] (> 0 if it moves).
    pub speed: f64,
    /// When the amount changes \[s\] (infinite: never).
    pub t_change: f64,
    /// The new amount \[kg\].
    pub m_new: f64,
    /// Whether the robot's software sends `(m, x)` to reblendd every [`ENV_PERIOD`] while
    /// the pour runs (the paper's 10 Hz); off, the client sets the state (the
    /// nearest-neighbour baseline runs one entry at its own state).
    pub stream: bool,
}

impl Scene {
    /// A still cup B at `x`, pouring `m`.
    pub fn still(m: f64, x: f64) -> Self {
        Self { m, x0: x, x1: x, t_move: 0.0, speed: 0.0, t_change: f64::INFINITY, m_new: m, stream: true }
    }

    /// Cup B from `x0` to `x1` at `speed`, starting at `t_move`, pouring `m`.
    pub fn moving(m: f64, x0: f64, x1: f64, t_move: f64, speed: f64) -> Self {
        Self { m, x0, x1, t_move, speed, t_change: f64::INFINITY, m_new: m, stream: true }
    }

    /// The same scene without the stream of the state.
    pub fn without_stream(mut self) -> Self {
        self.stream = false;
        self
    }

    /// The same scene with the amount changed to `m_new` at `t`.
    pub fn with_change(mut self, t: f64, m_new: f64) -> Self {
        self.t_change = t;
        self.m_new = m_new;
        self
    }

    /// Cup B's table position at time `t`.
    pub fn x_at(&self, t: f64) -> f64 {
        if self.x1 == self.x0 || t <= self.t_move || self.speed <= 0.0 {
            return self.x0;
        }
        let travelled = (t - self.t_move) * self.speed;
        let span = self.x1 - self.x0;
        self.x0 + span.signum() * travelled.min(span.abs())
    }

    /// Cup B's velocity along its line at time `t` \[m/s\].
    pub fn dx_at(&self, t: f64) -> f64 {
        let span = self.x1 - self.x0;
        if span == 0.0 || t <= self.t_move || self.speed <= 0.0 || (t - self.t_move) * self.speed >= span.abs() {
            0.0
        } else {
            span.signum() * self.speed
        }
    }

    /// The amount asked at time `t`.
    pub fn m_at(&self, t: f64) -> f64 {
        if t >= self.t_change { self.m_new } else { self.m }
    }

    /// The environment state at `t`: `(m, x)`.
    pub fn q_at(&self, t: f64) -> [f64; 2] {
        [self.m_at(t), self.x_at(t)]
    }

    /// The scene as an outcome request's 8 values (`m, x0, x1, t_move, speed, t_change,
    /// m_new, stream`; an infinite `t_change` is sent as −1, `stream` as 1 or 0).
    pub fn encode(&self) -> [f64; 8] {
        let tc = if self.t_change.is_finite() { self.t_change } else { -1.0 };
        [self.m, self.x0, self.x1, self.t_move, self.speed, tc, self.m_new, f64::from(u8::from(self.stream))]
    }

    /// Decodes and validates [`encode`](Self::encode)'s values from outside.
    pub fn decode(v: &[f64]) -> Result<Self, String> {
        if v.len() != 8 {
            return Err(format!(
                "a pouring scene has 8 values (m, x0, x1, t_move, speed, t_change, m_new, stream), got {}",
                v.len()
            ));
        }
        if v[7] != 0.0 && v[7] != 1.0 {
            return Err(format!("stream = {} must be 0 or 1", v[7]));
        }
        let s = Self {
            m: v[0],
            x0: v[1],
            x1: v[2],
            t_move: v[3],
            speed: v[4],
            t_change: if v[5] < 0.0 { f64::INFINITY } else { v[5] },
            m_new: v[6],
            stream: v[7] == 1.0,
        };
        let within = |name: &str, val: f64, lo: f64, hi: f64| {
            if (lo..=hi).contains(&val) { Ok(()) } else { Err(format!("{name} = {val} is outside [{lo}, {hi}]")) }
        };
        within("m", s.m, 0.0, INITIAL_MASS)?;
        within("m_new", s.m_new, 0.0, INITIAL_MASS)?;
        within("x0", s.x0, 0.5, 1.7)?;
        within("x1", s.x1, 0.5, 1.7)?;
        within("t_move", s.t_move, 0.0, 1e4)?;
        within("speed", s.speed, 0.0, 2.0)?;
        Ok(s)
    }
}

/// Where the corn is \[kg\].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Masses {
    /// Still in cup A.
    pub left: f64,
    /// In cup B.
    pub caught: f64,
    /// On the table.
    pub spilled: f64,
}

/// The pouring world: cup A on the flange, the stream, cup B on its line, the balance.
#[derive(Debug, Clone)]
pub struct World {
    scene: Scene,
    t: f64,
    masses: Masses,
    balance: f64,
    last_spout: Option<DVec3>,
    rng: Rng,
    rate: f64,
    running: bool,
    seed: u64,
    pours: u64,
}

impl World {
    /// A world with cup A full, cup B empty at the scene's start, running; `seed` drives
    /// the balance's noise. The `k`-th [`go`](Self::go) reseeds the noise with `seed + k`,
    /// so the `k`-th pour of a robot reads the same noise as `World::new(scene, seed + k)`.
    pub fn new(scene: Scene, seed: u64) -> Self {
        Self {
            scene,
            t: 0.0,
            masses: Masses { left: INITIAL_MASS, caught: 0.0, spilled: 0.0 },
            balance: 0.0,
            last_spout: None,
            rng: Rng::new(seed),
            rate: beverloo_rate(),
            running: true,
            seed,
            pours: 0,
        }
    }

    /// Sets up `scene` and pauses: cup B at its start, cup A full, the balance at zero,
    /// the clock stopped until [`go`](Self::go) (the robot homes meanwhile; nothing flows).
    pub fn set_scene(&mut self, scene: Scene) {
        let (rng, seed, pours) = (self.rng.clone(), self.seed, self.pours);
        *self = Self::new(scene, seed);
        (self.rng, self.pours) = (rng, pours);
        self.running = false;
    }

    /// Refills cup A, empties cup B and starts the scene's clock: the pour begins, numbered
    /// one past the last (the `k`-th since the world was made: the balance's noise restarts
    /// from `seed + k`).
    pub fn go(&mut self) {
        self.go_numbered(self.pours + 1);
    }

    /// [`go`](Self::go) as pour number `k`: the balance's noise restarts from `seed + k`,
    /// whatever was poured before. A pour executed again (after a fault) under its own
    /// number reads the noise of its first attempt, and of the in-process `k`-th pour.
    pub fn go_numbered(&mut self, k: u64) {
        self.set_scene(self.scene);
        self.pours = k;
        self.rng = Rng::new(self.seed.wrapping_add(k));
        self.running = true;
    }

    /// The number of the last pour begun ([`go`](Self::go): how many were begun).
    pub fn pours(&self) -> u64 {
        self.pours
    }

    /// The balance's lagged mass rounded to its resolution, without drawing noise.
    pub fn balance_rounded(&self) -> f64 {
        (self.balance / BALANCE_RESOLUTION).round() * BALANCE_RESOLUTION
    }

    /// Whether the scene's clock runs (between [`go`](Self::go) and the next scene).
    pub fn running(&self) -> bool {
        self.running
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Time since the pour began \[s\].
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Where the corn is.
    pub fn masses(&self) -> Masses {
        self.masses
    }

    /// Cup B's table position now.
    pub fn cup_b_x(&self) -> f64 {
        self.scene.x_at(self.t)
    }

    /// The environment state now, `(m, x)`.
    pub fn q(&self) -> [f64; 2] {
        self.scene.q_at(self.t)
    }

    /// The balance's lagged mass \[kg\], before noise and rounding.
    pub fn balance_true(&self) -> f64 {
        self.balance
    }

    /// One reading of the balance \[kg\]: lagged, noisy, rounded to its resolution.
    pub fn read_balance(&mut self) -> f64 {
        let noisy = self.balance + BALANCE_NOISE * self.rng.normal();
        (noisy / BALANCE_RESOLUTION).round() * BALANCE_RESOLUTION
    }

    /// Advances the world by `dt` \[s\] with the robot at joints `q`.
    pub fn step(&mut self, dt: f64, q: &[f64; JOINTS]) {
        if !self.running {
            return;
        }
        let cup = cup_a_at(q);
        let v_spout = match self.last_spout {
            Some(p) if dt > 0.0 => (cup.spout - p) / dt,
            _ => DVec3::ZERO,
        };
        self.last_spout = Some(cup.spout);
        let excess = self.masses.left - capacity(cup.tilt);
        if excess > 0.0 {
            let out = excess.min(self.rate * dt);
            self.masses.left -= out;
            if self.lands_in_cup_b(cup.spout, v_spout) {
                self.masses.caught += out;
            } else {
                self.masses.spilled += out;
            }
        }
        self.balance += (self.masses.caught - self.balance) * (1.0 - (-dt / BALANCE_LAG).exp());
        self.t += dt;
    }

    /// Whether a grain leaving `spout` with velocity `v` lands inside cup B.
    fn lands_in_cup_b(&self, spout: DVec3, v: DVec3) -> bool {
        let b = cup_b_position(self.scene.x_at(self.t));
        let rim = b.z + CUP_B_HEIGHT;
        let drop = spout.z - rim;
        let inside = |p: DVec3, centre: DVec3| (p.truncate() - centre.truncate()).length() <= CUP_B_RADIUS;
        if drop <= 0.0 {
            return inside(spout, b);
        }
        let t_fall = (v.z + (v.z * v.z + 2.0 * G * drop).sqrt()) / G;
        let landing = spout + v * t_fall;
        let b_then = cup_b_position(self.scene.x_at(self.t + t_fall));
        inside(landing, b_then)
    }
}

// ---------------------------------------------------------------------------------------
// Kinematics for the expert

/// Joint limits the expert keeps: the LWR 4+'s less a 5° margin \[rad\].
pub fn ik_limits() -> [f64; 7] {
    crate::tasks::reach::ik_limits()
}

/// Full-pose damped least-squares IK within the joint limits: from `seed` to flange pose
/// `target`. Returns the joints, or the residual position \[m\] and orientation \[rad\]
/// errors if it did not converge. Not for the RT path.
pub fn ik_pose(target: &DAffine3, seed: &[f64; JOINTS]) -> Result<[f64; JOINTS], (f64, f64)> {
    let limits = ik_limits();
    let mut q = *seed;
    let lambda2 = 1e-4;
    let error = |q: &[f64; JOINTS]| {
        let f = forward(q);
        let ep = target.translation - f.translation;
        let (a, b) = (f.matrix3, target.matrix3);
        let eo = 0.5 * (a.x_axis.cross(b.x_axis) + a.y_axis.cross(b.y_axis) + a.z_axis.cross(b.z_axis));
        (ep, eo)
    };
    for _ in 0..1000 {
        let (ep, eo) = error(&q);
        if ep.length() < 1e-10 && eo.length() < 1e-10 {
            return Ok(q);
        }
        let j = kinematics::jacobian(&q);
        let jm = nalgebra::SMatrix::<f64, 6, JOINTS>::from_fn(|r, c| j[r][c]);
        let e = nalgebra::Vector6::new(ep.x, ep.y, ep.z, eo.x, eo.y, eo.z);
        let a = jm * jm.transpose() + nalgebra::Matrix6::identity() * lambda2;
        let Some(y) = a.lu().solve(&e) else { break };
        let dq = jm.transpose() * y;
        for k in 0..JOINTS {
            q[k] = (q[k] + dq[k]).clamp(-limits[k], limits[k]);
        }
    }
    let (ep, eo) = error(&q);
    if ep.length() < 1e-8 && eo.length() < 1e-8 { Ok(q) } else { Err((ep.length(), eo.length())) }
}

/// The horizontal axis cup A tilts about: the base frame's −y axis (along cup B's line),
/// so the mouth tilts forward, away from the robot.
pub const TILT_AXIS: DVec3 = DVec3::new(0.0, -1.0, 0.0);

/// The flange pose that holds cup A tilted by `theta` about [`TILT_AXIS`] with its spout
/// at `spout`.
pub fn pour_pose(spout: DVec3, theta: f64) -> DAffine3 {
    let d = TILT_AXIS;
    let up = DVec3::Z;
    let u = d.cross(up);
    let rot = DMat3::from_axis_angle(d, theta);
    let (x, y, z) = (rot * up, rot * u, d);
    let flange = spout - rot * (CUP_A_HEIGHT * up + CUP_A_RADIUS * u) - CUP_A_OFFSET * d;
    DAffine3 { matrix3: DMat3::from_cols(x, y, z), translation: flange }
}

/// Where the expert holds the spout for cup B at `x`.
pub fn spout_target(x: f64) -> DVec3 {
    cup_b_position(x) + DVec3::new(0.0, 0.0, CUP_B_HEIGHT + POUR_CLEARANCE)
}

/// The seed of every pouring pose's IK, so that all demonstrations share one arm
/// configuration (elbow up, wrist turned over; found by a search over seeds for one that
/// reaches every `x` of the line and tilts to 115° there).
fn seed() -> [f64; 7] {
    [90.0, 60.0, 0.0, -80.0, 0.0, -60.0, -90.0].map(|d: f64| d.to_radians())
}

/// The common start pose: cup A upright, its spout 0.15 m above the middle of the line's
/// pouring height, 0.1 m nearer the robot.
pub fn start_pose() -> Result<[f64; 7], String> {
    let s = spout_target(1.1) + DVec3::new(0.1, 0.0, 0.15);
    ik_chain(&[pour_pose(s, 0.0)], &seed()).map(|v| v[0])
}

/// IK along a chain of poses, each seeded from the last solution.
fn ik_chain(poses: &[DAffine3], seed: &[f64; 7]) -> Result<Vec<[f64; 7]>, String> {
    let mut out = Vec::with_capacity(poses.len());
    let mut s = *seed;
    for (k, p) in poses.iter().enumerate() {
        s = ik_pose(p, &s).map_err(|(ep, eo)| {
            format!("pose {k} of a pouring motion is out of reach: IK residual {ep:.2e} m, {eo:.2e} rad")
        })?;
        out.push(s);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// The expert's demonstrations

/// The 12 demonstration states `(m, x)`, placed non-uniformly like the paper's: two
/// jittered rows along cup B's line (x ≈ 0.95 and 1.25 m), six amounts in each, so that
/// every amount has a neighbour at both ends of the line. A layout chosen before any
/// evaluation of the learned metric, from the in-process sweep recorded in
/// docs/results/pouring (a three-row layout blended worse in `m`).
pub fn demo_states() -> Vec<[f64; 2]> {
    vec![
        [0.045, 0.95],
        [0.11, 0.965],
        [0.175, 0.94],
        [0.24, 0.96],
        [0.31, 0.935],
        [0.375, 0.955],
        [0.05, 1.24],
        [0.115, 1.26],
        [0.18, 1.235],
        [0.245, 1.255],
        [0.305, 1.245],
        [0.37, 1.265],
    ]
}

/// Timing of a demonstration \[s\].
#[derive(Debug, Clone, Copy)]
struct Timing {
    rest: f64,
    approach: f64,
    tilt: f64,
    hold: f64,
    untilt: f64,
    settle: f64,
}

impl Timing {
    fn for_amount(m: f64) -> Self {
        let tilt = 4.0 + 8.0 * (m / M_RANGE.1).clamp(0.0, 1.0);
        Self { rest: 0.5, approach: 4.0, tilt, hold: 3.0, untilt: 4.0, settle: 2.5 }
    }
    fn total(&self) -> f64 {
        self.rest + self.approach + self.tilt + self.hold + self.untilt + self.settle
    }
}

/// The demonstration's tilt at `t` for peak tilt `theta_max`.
fn tilt_at(t: f64, tm: &Timing, theta_max: f64) -> f64 {
    let t1 = tm.rest + tm.approach;
    let t2 = t1 + tm.tilt;
    let t3 = t2 + tm.hold;
    let t4 = t3 + tm.untilt;
    if t <= t1 || t >= t4 {
        0.0
    } else if t <= t2 {
        theta_max * min_jerk((t - t1) / tm.tilt)
    } else if t <= t3 {
        theta_max
    } else {
        theta_max * (1.0 - min_jerk((t - t3) / tm.untilt))
    }
}

/// Sample rate of the demonstrations \[Hz\].
pub const DEMO_RATE: f64 = 200.0;

/// A demonstration at `x` with peak tilt `theta_max`, 200 Hz.
fn demonstration_with(x: f64, m: f64, theta_max: f64) -> Result<Trajectory, String> {
    let tm = Timing::for_amount(m);
    let start = start_pose()?;
    let s = spout_target(x);
    let upright = ik_pose(&pour_pose(s, 0.0), &seed()).map_err(|(ep, eo)| {
        format!("the pouring pose over x = {x} is out of reach (IK residual {ep:.2e} m, {eo:.2e} rad)")
    })?;
    // The arm's pose as a function of the tilt: IK along a 0.1° grid from upright, each
    // step seeded from the last, interpolated between grid points. Tilting back retraces
    // the same poses, so the motion ends where it began.
    let step = 0.1f64.to_radians();
    let n = (theta_max / step).ceil().max(1.0) as usize;
    let grid: Vec<DAffine3> = (0..=n).map(|k| pour_pose(s, theta_max * k as f64 / n as f64)).collect();
    let chain = ik_chain(&grid, &upright)
        .map_err(|e| format!("tilting to {:.1}° over x = {x}: {e}", theta_max.to_degrees()))?;
    let at_tilt = |theta: f64| -> [f64; 7] {
        let u = (theta / theta_max * n as f64).clamp(0.0, n as f64);
        let k = (u.floor() as usize).min(n - 1);
        let f = u - k as f64;
        std::array::from_fn(|j| (1.0 - f) * chain[k][j] + f * chain[k + 1][j])
    };
    let samples = (tm.total() * DEMO_RATE).round() as usize + 1;
    let dt = tm.total() / (samples - 1) as f64;
    let t_pour = tm.rest + tm.approach;
    let mut rows: Vec<[f64; 7]> = Vec::with_capacity(samples);
    for k in 0..samples {
        let t = k as f64 * dt;
        if t < t_pour {
            let s = min_jerk(((t - tm.rest) / tm.approach).clamp(0.0, 1.0));
            rows.push(std::array::from_fn(|j| (1.0 - s) * start[j] + s * upright[j]));
        } else {
            rows.push(at_tilt(tilt_at(t, &tm, theta_max)));
        }
    }
    let times: Vec<f64> = (0..samples).map(|k| k as f64 * dt).collect();
    Trajectory::new(times, 7, rows.concat()).map_err(|e| e.to_string())
}

/// Simulates the world along a joint trajectory sampled at `traj`'s stamps (linear
/// interpolation, 1 kHz) with cup B still at `x`; returns where the corn ended.
pub fn pour_along(traj: &Trajectory, x: f64) -> Masses {
    let mut world = World::new(Scene::still(0.0, x), 0);
    let dt = 1e-3;
    let steps = (traj.duration() / dt).round() as usize;
    let mut q = [0.0; 7];
    for k in 0..=steps {
        traj.at(traj.times()[0] + k as f64 * dt, &mut q);
        world.step(dt, &q);
    }
    world.masses()
}

/// The expert's demonstration for `q = (m, x)` (see the module doc) with its peak tilt.
pub fn demonstration(q: &[f64]) -> Result<(Trajectory, f64), String> {
    let (m, x) = (q[0], q[1]);
    // Quasi-static first guess, then secant steps on the simulated pour.
    let mut th = tilt_holding(INITIAL_MASS - m);
    let poured = |th: f64| -> Result<(f64, Trajectory), String> {
        let d = demonstration_with(x, m, th)?;
        Ok((pour_along(&d, x).caught, d))
    };
    let (mut p, mut d) = poured(th)?;
    let mut prev: Option<(f64, f64)> = None;
    for _ in 0..8 {
        if (p - m).abs() < 1e-5 {
            break;
        }
        let next = match prev {
            Some((th0, p0)) if (p - p0).abs() > 1e-9 => th + (m - p) * (th - th0) / (p - p0),
            _ => th + (m - p) * 2.0, // about 0.5 kg/rad near the pouring tilts
        };
        prev = Some((th, p));
        th = next;
        (p, d) = poured(th)?;
    }
    if (p - m).abs() > 1e-4 {
        return Err(format!("the expert could not pour {m} kg at x = {x}: best {p} kg"));
    }
    Ok((d, th))
}

/// Writes the 12 demonstrations as CSVs (`t, A1 … A6` in rad) and `manifest.toml` into `dir`.
pub fn write_demos(dir: &Path) -> Result<Vec<std::path::PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let mut manifest = String::from(
        "# Pouring demonstrations for the LWR 4+, generated by `lwr-sim --write-pouring-demos` (src/tasks/pour.rs):\n\
         # a scripted expert pours m kg into cup B at table position x; q = [m, x].\n\
         # Build the model: reblend fit --demos config/pour/manifest.toml --basis 74 --task pour --out pour.json\n",
    );
    let mut written = Vec::new();
    for (k, q) in demo_states().iter().enumerate() {
        let (demo, theta) = demonstration(q)?;
        let name = format!("pour_{k:02}.csv");
        let path = dir.join(&name);
        super::write_joint_csv(&path, &demo)?;
        manifest += &format!(
            "\n[[demo]]\n# peak tilt {:.2}°, {:.1} s\ncsv = \"{name}\"\nq = [{}, {}]\n",
            theta.to_degrees(),
            demo.duration(),
            q[0],
            q[1]
        );
        written.push(path);
    }
    let m = dir.join("manifest.toml");
    std::fs::write(&m, manifest).map_err(|e| format!("writing {}: {e}", m.display()))?;
    written.push(m);
    Ok(written)
}

// ---------------------------------------------------------------------------------------
// Executing a blend in-process (the fast path)

/// One row of a pour's trace.
#[derive(Debug, Clone, Copy)]
pub struct TraceRow {
    /// Time since the pour began \[s\].
    pub t: f64,
    /// Cup B's table position.
    pub cup_b_x: f64,
    /// The spout's position on cup B's line (table coordinate).
    pub spout_x: f64,
    /// Cup A's tilt \[rad\].
    pub tilt: f64,
    /// Corn in cup B \[kg\].
    pub caught: f64,
    /// Corn on the table \[kg\].
    pub spilled: f64,
}

/// A pour's result.
#[derive(Debug, Clone)]
pub struct PourRun {
    /// Where the corn ended.
    pub masses: Masses,
    /// The balance's reading at the end.
    pub balance: f64,
    /// Time to Done \[s\].
    pub duration: f64,
    /// Ticks whose setpoint step exceeded the joint velocity limits (the daemon's limiter
    /// would have changed them).
    pub over_limits: u64,
    /// The trace every 10 ms, with the weights, if asked for.
    pub trace: Vec<(TraceRow, Vec<f64>)>,
}

/// The spout's table coordinate `x` (the inverse of [`cup_b_position`]'s y).
pub fn table_x(p: DVec3) -> f64 {
    1.1 - p.y
}

/// Runs `policy` in-process at 1 kHz the way reblendd runs it through a fresh world
/// (noise seed `seed`): restarted at the scene's first state and sent the state every
/// [`ENV_PERIOD`] if the scene streams it, or held at `held_q` throughout; until Done.
pub fn simulate(
    policy: &mut BlendedPolicy,
    scene: &Scene,
    held_q: Option<&[f64]>,
    seed: u64,
    trace: bool,
) -> Result<PourRun, String> {
    let dt = 1e-3;
    let q0 = scene.q_at(0.0);
    policy.restart(held_q.unwrap_or(&q0)).map_err(|e| e.to_string())?;
    let mut out: BlendOutput = policy.output();
    policy.evaluate(&mut out).map_err(|e| e.to_string())?;
    let mut world = World::new(*scene, seed);
    let vmax = reblend_lwr::limits::LWR4_VELOCITY_DEG_S.map(f64::to_radians);
    let mut q: [f64; 7] = out.y.as_slice().try_into().map_err(|_| "the pouring model needs 7 DoF".to_string())?;
    let mut rows = Vec::new();
    let mut over = 0;
    let limit = (policy.duration() * 3.0 + 60.0) / dt;
    let mut k: u64 = 0;
    loop {
        let t = k as f64 * dt;
        if k.is_multiple_of(100) && scene.stream && held_q.is_none() {
            policy.set_target(&scene.q_at(t)).map_err(|e| e.to_string())?;
        }
        world.step(dt, &q);
        policy.step(dt, &mut out).map_err(|e| e.to_string())?;
        if out.dy.iter().zip(&vmax).any(|(v, m)| v.abs() > *m) {
            over += 1;
        }
        q.copy_from_slice(&out.y);
        if trace && k.is_multiple_of(10) {
            let cup = cup_a_at(&q);
            let m = world.masses();
            let row = TraceRow {
                t,
                cup_b_x: world.cup_b_x(),
                spout_x: table_x(cup.spout),
                tilt: cup.tilt,
                caught: m.caught,
                spilled: m.spilled,
            };
            rows.push((row, policy.weights().to_vec()));
        }
        k += 1;
        if policy.is_settled(&out) {
            break;
        }
        if k as f64 > limit {
            return Err(format!("the pour did not come to rest within {:.0} s", limit * dt));
        }
    }
    Ok(PourRun {
        masses: world.masses(),
        balance: world.read_balance(),
        duration: k as f64 * dt,
        over_limits: over,
        trace: rows,
    })
}

/// The in-process pour of a *still* scene, fast: at a fixed state the blend's weights are
/// constant, and each DMP evolves in its phase alone, so the blend is `Σ w_i y_i(s)` at
/// phase `s` advancing at `dt / Σ w_i τ_i` — exactly what [`BlendedPolicy::step`] computes
/// (eq. 2), with each `y_i` rolled out once on a phase grid of [`StaticPour::GRID`] steps
/// and interpolated. The pour ends [`StaticPour::SETTLE`] after the phase does (every
/// demonstration ends still for 2.5 s, so nothing flows then). `reblend reproduce pouring`
/// reports its difference to execution.
pub struct StaticPour {
    qs: Vec<f64>,
    taus: Vec<f64>,
    /// Entry-major: entry `i`'s sample `k` at `(i (GRID + 1) + k) 7`.
    y: Vec<f64>,
}

impl StaticPour {
    /// Phase steps of the roll-outs.
    pub const GRID: usize = 40_000;
    /// Time the world runs on after the phase ends \[s\].
    pub const SETTLE: f64 = 0.5;

    /// Rolls out every entry of `db` (7 DoF).
    pub fn new(db: &reblend_maths::db::TrajectoryDb) -> Result<Self, String> {
        if db.dofs() != 7 {
            return Err(format!("the pouring task needs 7 DoF, the model has {}", db.dofs()));
        }
        let mut y = Vec::with_capacity(db.len() * (Self::GRID + 1) * 7);
        for e in db.entries() {
            let r = e.dmp.rollout(e.dmp.tau(), Self::GRID + 1).map_err(|e| e.to_string())?;
            y.extend_from_slice(r.positions());
        }
        Ok(Self { qs: db.qs_flat(), taus: db.entries().iter().map(|e| e.dmp.tau()).collect(), y })
    }

    /// The database states.
    pub fn states(&self) -> &[f64] {
        &self.qs
    }

    /// Pours with the blend `weights` into cup B still at `x`, noise seed `seed`.
    pub fn pour(&self, weights: &[f64], x: f64, seed: u64) -> PourRun {
        let dt = 1e-3;
        let tau: f64 = weights.iter().zip(&self.taus).map(|(w, t)| w * t).sum();
        let active: Vec<(usize, f64)> = weights.iter().copied().enumerate().filter(|(_, w)| *w > 1e-15).collect();
        let n = Self::GRID;
        let at = |phase: f64, q: &mut [f64; 7]| {
            let u = (phase.clamp(0.0, 1.0)) * n as f64;
            let k = (u.floor() as usize).min(n - 1);
            let f = u - k as f64;
            *q = [0.0; 7];
            for &(i, w) in &active {
                let base = (i * (n + 1) + k) * 7;
                let (a, b) = (&self.y[base..base + 7], &self.y[base + 7..base + 14]);
                for j in 0..7 {
                    q[j] += w * (a[j] + f * (b[j] - a[j]));
                }
            }
        };
        let mut world = World::new(Scene::still(0.0, x), seed);
        let mut q = [0.0; 7];
        at(0.0, &mut q);
        let steps = ((tau + Self::SETTLE) / dt).ceil() as u64;
        for k in 0..steps {
            world.step(dt, &q);
            at((k + 1) as f64 * dt / tau, &mut q);
        }
        PourRun {
            masses: world.masses(),
            balance: world.read_balance(),
            duration: steps as f64 * dt,
            over_limits: 0,
            trace: Vec::new(),
        }
    }
}

/// The paper's reward `1/|m_des − m_mes|`, capped at `1/`[`REWARD_FLOOR`].
pub fn reward(m_des: f64, m_mes: f64) -> f64 {
    1.0 / (m_des - m_mes).abs().max(REWARD_FLOOR)
}

/// The pouring task in-process: every roll-out is [`simulate`]d through the world with
/// cup B still. `reblend reproduce pouring` tests it equal to execution on lwr-sim.
pub struct PourTask {
    model: Model,
    qs: Vec<f64>,
    seed: u64,
    /// Pours run so far (the next one reads noise seed `seed + pours + 1`).
    pub pours: u64,
    /// The weight filter and `α_s` \[1/s\] a moving scene glides with (reblendd's: the
    /// second-order filter, `α_s` as the daemon reports it).
    pub glide: (reblend_maths::blend::WeightFilter, f64),
    /// Pour still scenes with [`StaticPour`] (default) rather than stepping the blend.
    pub fast: bool,
    fast_pour: Option<std::sync::Arc<StaticPour>>,
    /// Every run so far.
    pub runs: Vec<PourRun>,
}

impl PourTask {
    /// The task for `model` (7 DoF, `q = (m, x)`); the `k`-th run reads the balance with
    /// noise seed `seed + k`, as the `k`-th pour of `lwr-sim --world pour --pour-seed seed`.
    pub fn new(model: &Model, seed: u64) -> Result<Self, String> {
        if model.db.dofs() != 7 || model.db.state_dim() != 2 {
            return Err(format!(
                "the pouring task needs 7 DoF and q = (m, x); the model has {} DoF, {}-D states",
                model.db.dofs(),
                model.db.state_dim()
            ));
        }
        Ok(Self {
            model: model.clone(),
            qs: model.db.qs_flat(),
            seed,
            pours: 0,
            glide: (reblend_maths::blend::WeightFilter::Second, model.alpha_s),
            fast: true,
            fast_pour: None,
            runs: Vec::new(),
        })
    }

    /// The same task pouring still scenes with `fast` (rolled out once, shared).
    pub fn sharing(mut self, fast: std::sync::Arc<StaticPour>) -> Self {
        self.fast_pour = Some(fast);
        self
    }

    /// Pours `scene` with `metric` and `alpha_m`.
    pub fn run(&mut self, scene: &Scene, metric: &Metric, alpha_m: f64) -> Result<PourRun, String> {
        self.run_with(scene, None, metric, alpha_m)
    }

    /// Pours `scene` with `metric` and `alpha_m`, the state held at `held_q` if given.
    pub fn run_with(
        &mut self,
        scene: &Scene,
        held_q: Option<&[f64]>,
        metric: &Metric,
        alpha_m: f64,
    ) -> Result<PourRun, String> {
        self.pours += 1;
        let seed = self.seed.wrapping_add(self.pours);
        let still = scene.x0 == scene.x1 && !scene.t_change.is_finite();
        if still && self.fast {
            let fast = match &self.fast_pour {
                Some(f) => f,
                None => self.fast_pour.insert(std::sync::Arc::new(StaticPour::new(&self.model.db)?)),
            };
            let q0 = scene.q_at(0.0);
            let mut w = vec![0.0; self.model.db.len()];
            metric.weights(held_q.unwrap_or(&q0), fast.states(), alpha_m, &mut w);
            let r = fast.pour(&w, scene.x0, seed);
            self.runs.push(r.clone());
            return Ok(r);
        }
        let params = BlendParams { alpha_m, alpha_s: self.glide.1, filter: self.glide.0 };
        let mut policy = BlendedPolicy::new(&self.model.db, metric, params).map_err(|e| e.to_string())?;
        let r = simulate(&mut policy, scene, held_q, seed, false)?;
        self.runs.push(r.clone());
        Ok(r)
    }
}

impl reblend_maths::learn::power::Task for PourTask {
    fn state_dim(&self) -> usize {
        2
    }
    fn database_states(&self) -> &[f64] {
        &self.qs
    }
    /// Only metrics are executed (as on the robot): see [`Task::reward`](reblend_maths::learn::power::Task::reward).
    fn reward_with_weights(&mut self, _q: &[f64], _weights: &[f64]) -> f64 {
        0.0
    }
    fn reward(&mut self, q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
        match self.run(&Scene::still(q[0], q[1]), metric, alpha_m) {
            Ok(r) => reward(q[0], r.balance),
            Err(_) => 0.0,
        }
    }
    fn reward_nearest(&mut self, q: &[f64]) -> f64 {
        self.reward(q, &Metric::identity(2), 1e10)
    }
}

/// Pouring learned at several states at once: a roll-out pours at each and its reward is
/// the paper's `1/|m_des − m_mes|` of the *mean* error over them (capped like [`reward`]).
/// The mean of the per-state rewards ([`reblend_maths::learn::power::MeanOver`]) would be ruled by
/// the one state a metric happens to pour to the gram; the mean error asks every state to
/// pour well. Beyond the paper, which learned at one state; `reblend reproduce pouring`
/// chooses between the two on its validation set.
pub struct PourOver<'a> {
    /// The task that pours.
    pub inner: &'a mut PourTask,
    /// The learning states.
    pub states: Vec<[f64; 2]>,
}

impl reblend_maths::learn::power::Task for PourOver<'_> {
    fn state_dim(&self) -> usize {
        2
    }
    fn database_states(&self) -> &[f64] {
        &self.inner.qs
    }
    fn reward_with_weights(&mut self, _q: &[f64], _weights: &[f64]) -> f64 {
        0.0
    }
    fn reward(&mut self, _q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
        let mut sum = 0.0;
        for q in &self.states {
            match self.inner.run(&Scene::still(q[0], q[1]), metric, alpha_m) {
                Ok(r) => sum += (r.balance - q[0]).abs(),
                Err(_) => return 0.0,
            }
        }
        1.0 / (sum / self.states.len().max(1) as f64).max(REWARD_FLOOR)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_capacity_integral_matches_its_closed_form_and_is_monotone() {
        let (r, h) = (CUP_A_RADIUS, CUP_A_HEIGHT);
        let phi = REPOSE_DEG.to_radians();
        // Where the plane stays above the base, the integral has a closed form: compare
        // the numerical branch with it just below the switch.
        let beta_switch = (h / (2.0 * r)).atan();
        let t = (beta_switch - 1e-6).tan();
        let closed = std::f64::consts::PI * r * r * (h - r * t);
        assert!((capacity_volume(phi + beta_switch - 1e-6) - closed).abs() < 1e-12);
        assert!((capacity_volume(phi + beta_switch + 1e-6) - closed).abs() / closed < 1e-4);
        let mut last = f64::INFINITY;
        for k in 0..=200 {
            let v = capacity_volume(k as f64 * std::f64::consts::PI / 200.0);
            assert!(v <= last + 1e-15 && v >= 0.0);
            last = v;
        }
        assert_eq!(capacity_volume(0.0), std::f64::consts::PI * r * r * h);
        assert_eq!(capacity_volume(phi + 1.6), 0.0);
        assert!((capacity(tilt_holding(0.2)) - 0.2).abs() < 1e-9);
    }

    /// Joints that hold cup A at `theta` with its spout at `spout`.
    fn held(spout: DVec3, theta: f64) -> [f64; 7] {
        let up = ik_pose(&pour_pose(spout, 0.0), &seed()).unwrap();
        let mut q = up;
        for k in 1..=20 {
            q = ik_pose(&pour_pose(spout, theta * k as f64 / 20.0), &q).unwrap();
        }
        q
    }

    #[test]
    fn mass_is_conserved_exactly_through_a_pour_that_spills() {
        // Cup B moves away mid-pour: some corn is caught, some spilled.
        let scene = Scene::moving(0.3, 1.1, 1.3, 1.0, 0.2);
        let mut w = World::new(scene, 1);
        let s = spout_target(1.1);
        let up = ik_pose(&pour_pose(s, 0.0), &seed()).unwrap();
        let mut q = up;
        for k in 0..4000 {
            let theta = 1.8 * (k as f64 / 2000.0).min(1.0);
            if k % 20 == 0 {
                q = ik_pose(&pour_pose(s, theta), &q).unwrap();
            }
            w.step(1e-3, &q);
            let m = w.masses();
            assert!((m.left + m.caught + m.spilled - INITIAL_MASS).abs() < 1e-12, "step {k}: {m:?}");
        }
        let m = w.masses();
        assert!(m.caught > 0.01 && m.spilled > 0.01, "{m:?}");
    }

    #[test]
    fn outflow_at_a_fixed_tilt_follows_beverloo_in_closed_form() {
        let theta = 100f64.to_radians();
        let s = spout_target(1.1);
        let q = held(s, theta);
        assert!((cup_a_at(&q).tilt - theta).abs() < 1e-8);
        assert!((cup_a_at(&q).spout - s).length() < 1e-8);
        let mut w = World::new(Scene::still(0.3, 1.1), 1);
        let (cap, rate) = (capacity(theta), beverloo_rate());
        // m(t) = max(cap, m0 − W t): linear at Beverloo's rate, then stops at the capacity.
        let dt = 1e-3;
        for k in 1..=6000 {
            w.step(dt, &q);
            let t = k as f64 * dt;
            let expect = (INITIAL_MASS - rate * t).max(cap);
            assert!((w.masses().left - expect).abs() < 1e-9, "t = {t}: {} vs {expect}", w.masses().left);
        }
        assert!(INITIAL_MASS - cap > rate * 1.0, "the test must see the rate bound act");
        // All of it was caught: the spout is over cup B's centre.
        assert!((w.masses().caught - (INITIAL_MASS - cap)).abs() < 1e-9);
        assert!((0.09..0.13).contains(&rate), "Beverloo rate {rate} kg/s");
    }

    #[test]
    fn a_spout_held_outside_cup_b_spills_everything() {
        let theta = 90f64.to_radians();
        // The spout over x = 1.1, cup B at 0.95: 0.15 m away, beyond its 0.07 m radius.
        let q = held(spout_target(1.1), theta);
        let mut w = World::new(Scene::still(0.2, 0.95), 1);
        for _ in 0..8000 {
            w.step(1e-3, &q);
        }
        let m = w.masses();
        assert_eq!(m.caught, 0.0);
        assert!((m.spilled - (INITIAL_MASS - capacity(theta))).abs() < 1e-9, "{m:?}");
        assert_eq!(w.read_balance(), 0.0);
    }

    #[test]
    fn the_balance_lags_is_noisy_and_rounds_to_its_resolution() {
        let mut w = World::new(Scene::still(0.2, 1.1), 3);
        w.masses.caught = 0.2;
        w.step(BALANCE_LAG, &start_pose().unwrap());
        assert!((w.balance_true() - 0.2 * (1.0 - (-1.0f64).exp())).abs() < 1e-12);
        for _ in 0..3000 {
            w.step(1e-3, &start_pose().unwrap());
        }
        let reads: Vec<f64> = (0..200).map(|_| w.read_balance()).collect();
        assert!(reads.iter().all(|r| ((r / BALANCE_RESOLUTION).round() * BALANCE_RESOLUTION - r).abs() < 1e-15));
        assert!(reads.iter().all(|r| (r - 0.2).abs() <= 0.0025), "{reads:?}");
        assert!(reads.iter().any(|r| *r != reads[0]), "noise");
    }

    #[test]
    fn every_demonstration_pours_its_amount_within_the_limits() {
        for q in demo_states() {
            let (d, theta) = demonstration(&q).unwrap();
            assert!(d.duration() <= 35.0);
            let m = pour_along(&d, q[1]);
            assert!((m.caught - q[0]).abs() < 1e-4, "{q:?}: caught {m:?}");
            assert!(m.spilled < 1e-6, "{q:?}: spilled {m:?}");
            assert!(theta < 120f64.to_radians(), "{q:?}: peak tilt {}°", theta.to_degrees());
            let lim = ik_limits();
            let vmax = reblend_lwr::limits::LWR4_VELOCITY_DEG_S.map(f64::to_radians);
            let v = d.velocities();
            for k in 0..d.len() {
                for j in 0..7 {
                    assert!(d.sample(k)[j].abs() <= lim[j] + 1e-12, "{q:?}: sample {k} joint {j}");
                    assert!(
                        v[k * 7 + j].abs() < 0.5 * vmax[j],
                        "{q:?}: sample {k} joint {j} at {} rad/s",
                        v[k * 7 + j]
                    );
                }
            }
        }
    }

    #[test]
    fn the_fast_still_pour_equals_stepping_the_blend() {
        let demos: Vec<(Vec<f64>, Trajectory)> =
            demo_states().iter().map(|q| (q.to_vec(), demonstration(q).unwrap().0)).collect();
        let db = reblend_maths::db::TrajectoryDb::fit(&demos, 74).unwrap();
        let model = Model::new(db, Some("pour".into()));
        let metric = Metric::from_z(2, &[28.0, 0.0, 0.0, 7.0]).unwrap();
        let (mut fast, mut slow) = (PourTask::new(&model, 3).unwrap(), PourTask::new(&model, 3).unwrap());
        slow.fast = false;
        for q in [[0.1, 1.0], [0.3, 1.2], [0.2, 1.1]] {
            let (a, b) = (
                fast.run(&Scene::still(q[0], q[1]), &metric, 1.0).unwrap(),
                slow.run(&Scene::still(q[0], q[1]), &metric, 1.0).unwrap(),
            );
            assert!((a.masses.caught - b.masses.caught).abs() < 1e-5, "{q:?}: {:?} vs {:?}", a.masses, b.masses);
            assert!((a.masses.spilled - b.masses.spilled).abs() < 1e-5, "{q:?}: {:?} vs {:?}", a.masses, b.masses);
            assert!(a.masses.caught > 0.05, "{q:?}: a pour that pours: {:?}", a.masses);
        }
    }

    /// The committed learned model (`reblend reproduce pouring`).
    fn learned() -> Model {
        Model::from_json(include_str!("../../../../docs/results/pouring/model.json"), Path::new("model.json")).unwrap()
    }

    #[test]
    fn changing_the_amount_mid_pour_pours_the_new_amount() {
        let model = learned();
        let mut t = PourTask::new(&model, 1).unwrap();
        t.glide.1 = model.alpha_s;
        let run = |t: &mut PourTask, s: Scene| t.run(&s, &model.metric, model.alpha_m).unwrap().masses;
        let from = run(&mut t, Scene::still(0.15, 1.1));
        let to = run(&mut t, Scene::still(0.3, 1.1));
        // Asked for 0.15 kg, then for 0.3 kg at 6 s (the tilt began at 4.5 s).
        let changed = run(&mut t, Scene::still(0.15, 1.1).with_change(6.0, 0.3));
        assert!((from.caught - 0.15).abs() < 0.015 && (to.caught - 0.3).abs() < 0.015, "{from:?} {to:?}");
        assert!((changed.caught - 0.3).abs() < 0.015, "poured {changed:?}, not the new 0.3 kg");
        assert!(changed.spilled < 0.003, "{changed:?}");
        // Too late to change: the pour is over by 20 s, the new amount cannot be poured.
        let late = run(&mut t, Scene::still(0.15, 1.1).with_change(20.0, 0.3));
        assert!((late.caught - from.caught).abs() < 0.005, "{late:?} vs {from:?}");
    }
}
