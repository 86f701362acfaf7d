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

use glam::{DAffine3, DVec3};

use reblend_lwr::kinematics::{JOINTS, forward};
use reblend_maths::rng::Rng;

pub mod calibrate;
pub mod dem;
mod demos;
mod either;
pub mod physics;
pub mod physics_demos;
mod run;

pub use demos::*;
pub use either::PourWorld;
pub use run::*;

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
/// The balance's lagged mass `lagged` \[kg\] after `dt` \[s\] carrying `mass`: a first-order
/// lag of [`BALANCE_LAG`] (the surrogate's and the physics world's balance alike).
pub fn balance_lag(lagged: f64, mass: f64, dt: f64) -> f64 {
    lagged + (mass - lagged) * (1.0 - (-dt / BALANCE_LAG).exp())
}

/// `mass` \[kg\] rounded to the balance's resolution.
pub fn balance_rounded(mass: f64) -> f64 {
    (mass / BALANCE_RESOLUTION).round() * BALANCE_RESOLUTION
}

/// One reading of a balance whose lagged mass is `lagged` \[kg\]: noisy, rounded.
pub fn balance_reading(lagged: f64, rng: &mut Rng) -> f64 {
    balance_rounded(lagged + BALANCE_NOISE * rng.normal())
}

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
        balance_rounded(self.balance)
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
        balance_reading(self.balance, &mut self.rng)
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
        self.balance = balance_lag(self.balance, self.masses.caught, dt);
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

#[cfg(test)]
mod tests {
    use super::*;
    use reblend_maths::metric::Metric;
    use reblend_maths::model::Model;
    use reblend_maths::trajectory::Trajectory;
    use std::path::Path;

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
        Model::from_json(include_str!("../../../../../docs/results/pouring/model.json"), Path::new("model.json"))
            .unwrap()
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
