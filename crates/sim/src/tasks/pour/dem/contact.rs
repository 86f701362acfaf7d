//! The contact law between two spheres, or a sphere and a wall: a linear spring–dashpot
//! along the normal, a Mindlin-style tangential spring capped by Coulomb's friction, and an
//! elastic–plastic rolling spring capped at `μ_r R* F_n` (the "type C" rolling resistance
//! of Ai et al., Powder Technology 206, 2011). The springs' stretch is the contact's
//! history ([`History`]), kept from step to step while the two touch.
//!
//! All in SI units; `n` points from the second body to the first.

use glam::DVec3;

/// A contact's remembered stretch: the tangential spring's \[m\] and the rolling spring's
/// \[rad\], both in the current tangent plane.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct History {
    /// The tangential spring's stretch.
    pub slip: DVec3,
    /// The rolling spring's turn.
    pub roll: DVec3,
}

/// One pair's coefficients (see [`super::Material`]).
#[derive(Debug, Clone, Copy)]
pub struct Law {
    /// Normal stiffness \[N/m\].
    pub k_n: f64,
    /// Tangential stiffness \[N/m\].
    pub k_t: f64,
    /// Normal damping's ratio to critical, from the restitution `e`:
    /// `−ln e / √(π² + ln² e)`.
    pub zeta: f64,
    /// Coulomb friction (static = sliding; the model has one).
    pub mu: f64,
    /// Rolling friction (dimensionless: the torque's cap is `mu_roll R* F_n`).
    pub mu_roll: f64,
}

impl Law {
    /// The damping ratio that gives restitution `e` to this law's spring–dashpot. The
    /// normal force is never a pull, so a collision ends when the dashpot would start
    /// pulling; the textbook `−ln e / √(π² + ln² e)` assumes it pulls to the end and gives
    /// too bouncy a contact (0.19 for 0.159 at `e` 0.318). Found by bisection on the
    /// collision of a unit oscillator.
    pub fn zeta_for(e: f64) -> f64 {
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..50 {
            let mid = 0.5 * (lo + hi);
            if restitution_of(mid) > e { lo = mid } else { hi = mid }
        }
        0.5 * (lo + hi)
    }
}

/// The restitution of a unit oscillator whose dashpot (ratio `zeta`) may only push: it
/// enters at speed 1 and leaves when it is out or the force would pull.
fn restitution_of(zeta: f64) -> f64 {
    let (dt, mut x, mut v) = (1e-4, 0.0f64, 1.0f64); // x: overlap, v: its rate
    loop {
        let f = -x - 2.0 * zeta * v; // on the overlap's rate
        if x < 0.0 || (v < 0.0 && f >= 0.0) {
            return -v;
        }
        v += f * dt;
        x += v * dt;
    }
}

/// The two bodies at a contact, as the law sees them.
#[derive(Debug, Clone, Copy)]
pub struct Touch {
    /// Unit normal, from the second body to the first.
    pub n: DVec3,
    /// Overlap \[m\] (> 0).
    pub depth: f64,
    /// The first body's surface velocity at the contact less the second's \[m/s\].
    pub v_rel: DVec3,
    /// The first body's angular velocity less the second's \[rad/s\].
    pub w_rel: DVec3,
    /// The pair's effective mass \[kg\].
    pub mass: f64,
    /// The pair's effective radius `R*` \[m\].
    pub radius: f64,
}

/// What a contact exerts on the first body: force \[N\] (the second gets `−force`) and the
/// rolling torque \[N m\] (the second gets `−roll_torque`); the friction's torque follows
/// from the force's tangential part and each body's lever.
#[derive(Debug, Clone, Copy, Default)]
pub struct Push {
    /// Force on the first body.
    pub force: DVec3,
    /// The tangential part of `force` (friction).
    pub friction: DVec3,
    /// Rolling-resistance torque on the first body.
    pub roll_torque: DVec3,
}

/// A spring's stretch carried into the tangent plane of `n` (projected: the normal turns
/// by a small angle a substep, so the length it loses is second order).
#[inline(always)]
fn into_plane(s: DVec3, n: DVec3) -> DVec3 {
    s - n * n.dot(s)
}

/// The contact's forces over a step of `dt`, its history advanced.
#[inline(always)]
pub fn push(law: &Law, t: &Touch, h: &mut History, dt: f64) -> Push {
    let v_n = t.v_rel.dot(t.n);
    let damping = 2.0 * law.zeta * (t.mass * law.k_n).sqrt();
    let f_n = (law.k_n * t.depth - damping * v_n).max(0.0);

    // Tangential: the spring follows the slip, capped at μ F_n (sliding).
    let v_t = t.v_rel - t.n * v_n;
    let damping_t = damping * (law.k_t / law.k_n).sqrt();
    h.slip = into_plane(h.slip, t.n) + v_t * dt;
    let mut f_t = -law.k_t * h.slip - damping_t * v_t;
    let cap = law.mu * f_n;
    let ft2 = f_t.length_squared();
    if ft2 > cap * cap {
        f_t *= cap / ft2.sqrt();
        h.slip = -(f_t + damping_t * v_t) / law.k_t;
    }

    // Rolling: a spring on the relative turn about tangent axes, capped at μ_r R* F_n.
    let mut roll_torque = DVec3::ZERO;
    if law.mu_roll > 0.0 {
        let k_r = 2.25 * law.k_n * (law.mu_roll * t.radius).powi(2);
        let w_r = t.w_rel - t.n * t.n.dot(t.w_rel);
        h.roll = into_plane(h.roll, t.n) + w_r * dt;
        roll_torque = -k_r * h.roll;
        let cap_r = law.mu_roll * t.radius * f_n;
        let len2 = roll_torque.length_squared();
        if len2 > cap_r * cap_r {
            roll_torque *= cap_r / len2.sqrt();
            h.roll = -roll_torque / k_r;
        }
    }
    Push { force: t.n * f_n + f_t, friction: f_t, roll_torque }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn law() -> Law {
        Law { k_n: 1000.0, k_t: 1000.0 * 2.0 / 7.0, zeta: Law::zeta_for(0.5), mu: 0.5, mu_roll: 0.1 }
    }

    /// A sphere dropped on a wall along the normal bounces off at `e` times its speed.
    #[test]
    fn a_head_on_bounce_returns_the_restitution() {
        let (m, dt, v0) = (3e-4, 1e-6, 1.0);
        let (mut x, mut v, mut h) = (0.0f64, -v0, History::default());
        let law = law();
        while x <= 0.0 || v < 0.0 {
            let depth = (-x).max(0.0);
            let f = if depth > 0.0 {
                let t = Touch { n: DVec3::Z, depth, v_rel: DVec3::Z * v, w_rel: DVec3::ZERO, mass: m, radius: 1e-3 };
                push(&law, &t, &mut h, dt).force.z
            } else {
                0.0
            };
            v += f / m * dt;
            x += v * dt;
        }
        assert!((v / v0 - 0.5).abs() < 0.01, "{v}");
    }

    /// Sliding friction never exceeds μ F_n, and a stuck contact's spring holds the load.
    #[test]
    fn friction_is_capped_by_coulomb_and_holds_below_it() {
        let law = law();
        let mut h = History::default();
        let t = Touch { n: DVec3::Z, depth: 1e-4, v_rel: DVec3::X, w_rel: DVec3::ZERO, mass: 3e-4, radius: 1e-3 };
        let mut p = Push::default();
        for _ in 0..1000 {
            p = push(&law, &t, &mut h, 1e-5);
        }
        let f_n = p.force.z;
        assert!((p.friction.length() - law.mu * f_n).abs() < 1e-12, "{p:?}");
        assert!(p.friction.x < 0.0, "friction opposes the slip");
        // At rest, a small stretch gives a spring force below the cap, unchanged by the step.
        let mut h = History { slip: DVec3::X * 1e-6, roll: DVec3::ZERO };
        let still = Touch { v_rel: DVec3::ZERO, ..t };
        let q = push(&law, &still, &mut h, 1e-5);
        assert!((q.friction.x + law.k_t * 1e-6).abs() < 1e-15, "{q:?}");
    }

    /// A turning contact meets a torque that grows with the turn, then holds at μ_r R* F_n.
    #[test]
    fn rolling_resistance_grows_then_caps() {
        let law = law();
        let mut h = History::default();
        let t =
            Touch { n: DVec3::Z, depth: 1e-4, v_rel: DVec3::ZERO, w_rel: DVec3::Y * 10.0, mass: 3e-4, radius: 4e-3 };
        let first = push(&law, &t, &mut h, 1e-6).roll_torque.y;
        let mut last = first;
        for _ in 0..100_000 {
            last = push(&law, &t, &mut h, 1e-6).roll_torque.y;
        }
        let cap = law.mu_roll * t.radius * law.k_n * t.depth;
        assert!(first < 0.0 && first > last, "{first} {last}");
        assert!((last + cap).abs() < 1e-12, "{last} vs cap {cap}");
    }
}
