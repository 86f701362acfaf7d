//! The joint limits of the arm: position, velocity and acceleration, and the one limited
//! step that keeps a setpoint inside them (used by the controller on every tick and by the
//! simulated arm).

use crate::MAX_DOF;

/// The LWR 4+'s position limits \[deg\], A1 A2 E1 A3 A4 A5 A6 (facts §3.3, agreed by every
/// source).
pub const LWR4_POSITION_DEG: [f64; 7] = [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0];
/// The LWR 4+'s velocity limits \[deg/s\] (facts §3.3, S9 "from the KUKA manual": the most
/// conservative of the three sets).
pub const LWR4_VELOCITY_DEG_S: [f64; 7] = [112.5, 112.5, 112.5, 112.5, 180.0, 112.5, 112.5];
/// The highest joint acceleration a configuration may ask for \[deg/s²\]. No source gives
/// the LWR's: an assumption, a bound on what a setting may claim rather than a datum.
pub const ACCELERATION_CAP_DEG_S2: f64 = 1000.0;

/// Joint limits: position, velocity and acceleration, per joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limit \[rad\].
    pub pos_min: [f64; MAX_DOF],
    /// Upper position limit \[rad\].
    pub pos_max: [f64; MAX_DOF],
    /// Velocity limit \[rad/s\] (symmetric).
    pub vel_max: [f64; MAX_DOF],
    /// Acceleration limit \[rad/s²\] (symmetric).
    pub acc_max: [f64; MAX_DOF],
}

impl JointLimits {
    /// KUKA LWR 4+: positions ±170, ±120, ±170, ±120, ±170, ±120, ±170° (facts §3.3);
    /// velocities 112.5, 112.5, 112.5, 112.5, 180, 112.5, 112.5 °/s (the facts doc's S9,
    /// "from the KUKA manual": the most conservative of its three sets); acceleration
    /// `acc` \[rad/s²\] on every joint (no source gives one: an assumption, configurable).
    pub fn lwr4(acc: f64) -> Self {
        let d = std::f64::consts::PI / 180.0;
        let mut l =
            Self { pos_min: [0.0; MAX_DOF], pos_max: [0.0; MAX_DOF], vel_max: [0.0; MAX_DOF], acc_max: [0.0; MAX_DOF] };
        let (pos, vel) = (LWR4_POSITION_DEG, LWR4_VELOCITY_DEG_S);
        for j in 0..7 {
            l.pos_min[j] = -pos[j] * d;
            l.pos_max[j] = pos[j] * d;
            l.vel_max[j] = vel[j] * d;
            l.acc_max[j] = acc;
        }
        l
    }

    /// The joints of `p` outside the position limits, one bit each (bit j: joint j).
    pub fn outside(&self, p: &[f64]) -> u32 {
        let mut bits = 0;
        for (j, (x, (lo, hi))) in p.iter().zip(self.pos_min.iter().zip(&self.pos_max)).enumerate() {
            if x < lo || x > hi {
                bits |= 1 << j;
            }
        }
        bits
    }

    /// One limited step for joint `j` from `(p, v)` toward `target` over `dt`, where `v` is
    /// the mean velocity of the previous step, which lasted `dt_prev`: velocity clamped to
    /// ±`vel_max`, its change to ±`acc_max·(dt_prev + dt)/2` (the time between the two
    /// steps' midpoints, where their mean velocities hold: `acc_max·dt` when the steps are
    /// equal, more after a long tick and less before one), and to what can still stop
    /// before the position limit (`|v| ≤ √(2 a d)`); the position clamped to its limits.
    /// From a position outside them (a robot measured there) the step never jumps inside:
    /// it may hold there or move inward within the velocity and acceleration limits, never
    /// further out.
    #[inline]
    pub fn step(&self, j: usize, p: f64, v: f64, target: f64, dt: f64, dt_prev: f64) -> (f64, f64) {
        let (lo, hi, vmax, a) = (self.pos_min[j], self.pos_max[j], self.vel_max[j], self.acc_max[j]);
        let dv = a * 0.5 * (dt_prev + dt);
        let mut v_des = (target - p) / dt;
        // Braking distance: never approach a limit faster than we can stop.
        let v_up = (2.0 * a * (hi - p).max(0.0)).sqrt();
        let v_down = -(2.0 * a * (p - lo).max(0.0)).sqrt();
        v_des = v_des.clamp(v_down.min(v + dv).max(-vmax), v_up.max(v - dv).min(vmax));
        let v_new = v_des.clamp(v - dv, v + dv).clamp(-vmax, vmax);
        let p_new = (p + v_new * dt).clamp(lo.min(p), hi.max(p));
        (p_new, (p_new - p) / dt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_change_of_velocity_is_bounded_over_the_time_between_the_steps_midpoints() {
        let l = JointLimits::lwr4(300f64.to_radians());
        let (a, v) = (l.acc_max[0], 0.1);
        // Toward a target far ahead, the step takes all the acceleration it may.
        let dv = |dt: f64, dt_prev: f64| l.step(0, 0.0, v, 1.0, dt, dt_prev).1 - v;
        assert!((dv(1e-3, 1e-3) - a * 1e-3).abs() < 1e-12, "equal steps: acc_max·dt");
        // After a 5 ms tick the previous mean velocity holds 3 ms before this step's.
        assert!((dv(1e-3, 5e-3) - a * 3e-3).abs() < 1e-12);
        // Before a long tick, the same: the midpoints are 3 ms apart.
        assert!((dv(5e-3, 1e-3) - a * 3e-3).abs() < 1e-12);
        // And braking likewise.
        let down = l.step(0, 0.0, v, -1.0, 1e-3, 5e-3).1 - v;
        assert!((down + a * 3e-3).abs() < 1e-12);
    }
}
