//! Sleeping grains: a grain at rest in a body that holds it (a cup, the table) stops being
//! integrated and moves rigidly with that body until something disturbs it. Rigid-body
//! engines do the same (rapier, Bullet and PhysX call it sleeping); here it is what makes a
//! pour affordable. Most of a pour's kernels rest most of the time: all of cup A's while
//! the arm carries it and until the tilt passes the angle of repose, and everything in cup
//! B once it has landed.
//!
//! **Falling asleep.** A grain inside a body's [`Hold`] whose velocity and spin relative to
//! that body have stayed under [`CALM_SPEED`] and [`CALM_SPIN`] for [`CALM_FOR`] falls
//! asleep there: from then on its position is the body's pose applied to where it lay in
//! the body's frame, its velocity the body's at that point. Pairs of grains asleep on the
//! same body are not evaluated (their relative pose does not change, so neither does their
//! contact); their springs' stretch is kept.
//!
//! **Waking.** A sleeper wakes, and is integrated from the next substep on, when
//! - the body's effective gravity in its own frame (gravity less the body's acceleration,
//!   averaged over [`GRAVITY_LAG`]) has moved by more than [`WAKE_GRAVITY`] of g since it fell
//!   asleep: a tilt of 1.7°, or an acceleration of 0.3 m/s² — its equilibrium is no
//!   longer the one it slept in;
//! - a grain touches it with a relative speed at the contact above [`WAKE_SPEED`];
//! - a wall of another body touches it;
//! - its body is taken out ([`super::Bed::set_active`]), or tilts past its hold's
//!   [`Hold::max_tilt`].
//!
//! The tilt limit is what keeps an avalanche honest. A slab of grains that starts to slide
//! over a sleeping bed moves slowly at first, too slowly to wake it, and the bed, rigid,
//! would hold the slab's failure plane where the bed's top happened to be: in a cup tilted
//! toward its pour, every grain stays awake.
//!
//! An awake grain against a sleeper meets it as it would a wall, and the sleeper feels
//! nothing until it wakes: the approximation this makes. Two more, known and not yet
//! fixed (docs/physics.md): the springs of contacts between sleepers keep their stretch in
//! world axes, so a cup that turns about the vertical while its fill sleeps wakes it with
//! those springs turned wrong; and a body's felt gravity is updated once an
//! [`super::Bed::advance`], from its translation alone. Its effect on a pour is measured
//! against the same pour without sleeping (`physics`' tests, docs/physics.md).

use glam::{DMat3, DVec3};

use super::Bed;

/// The region, in a body's frame, whose grains may sleep on it: `ρ ≤ radius`,
/// `bottom ≤ z ≤ top` (a cup's inside; a layer over a plate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hold {
    /// Its radius \[m\].
    pub radius: f64,
    /// Its lowest z \[m\].
    pub bottom: f64,
    /// Its highest z \[m\].
    pub top: f64,
    /// Grains sleep only while the body's effective gravity is within this angle of its −z
    /// \[rad\]: a cup tilted toward its pour keeps its grains awake, however still.
    pub max_tilt: f64,
}

impl Hold {
    fn contains(&self, p: DVec3) -> bool {
        p.z >= self.bottom && p.z <= self.top && p.x * p.x + p.y * p.y <= self.radius * self.radius
    }
}

/// A grain slower than this relative to the body holding it is calm \[m/s\].
pub const CALM_SPEED: f64 = 0.0005;
/// A grain spinning slower than this relative to the body holding it is calm \[rad/s\].
pub const CALM_SPIN: f64 = 0.5;
/// How long a grain stays calm before it sleeps \[s\].
pub const CALM_FOR: f64 = 0.1;
/// A contact whose surfaces move faster than this past each other wakes a sleeper \[m/s\].
pub const WAKE_SPEED: f64 = 0.003;
/// A change of the body's effective gravity, as a fraction of g, that wakes its sleepers.
pub const WAKE_GRAVITY: f64 = 0.03;
/// The time constant over which a body's effective gravity is averaged \[s\].
pub const GRAVITY_LAG: f64 = 0.01;

/// No body (a grain no hold contains).
pub(super) const NONE: u32 = u32::MAX;

/// What the sleeping grains need of each body, kept by [`Bed`].
#[derive(Debug, Clone, Copy)]
pub(super) struct BodyMotion {
    pub(super) hold: Option<Hold>,
    /// The translation's rate over the last advance \[m/s\].
    pub(super) rate: DVec3,
    /// Gravity less the body's acceleration, in its frame, averaged \[m/s²\].
    pub(super) gravity: DVec3,
    /// Its angular velocity over the current substep \[rad/s\].
    pub(super) spin: DVec3,
    /// Whether its hold lets grains sleep now (it is within the hold's tilt).
    pub(super) holds: bool,
}

impl BodyMotion {
    pub(super) fn new(rotation: &DMat3) -> Self {
        Self {
            hold: None,
            rate: DVec3::ZERO,
            gravity: rotation.transpose() * gravity(),
            spin: DVec3::ZERO,
            holds: false,
        }
    }

    fn update_holds(&mut self) {
        self.holds = self.hold.is_some_and(|h| -self.gravity.z >= self.gravity.length() * h.max_tilt.cos());
    }
}

fn gravity() -> DVec3 {
    DVec3::new(0.0, 0.0, -super::super::G)
}

impl Bed {
    /// Turns sleeping on or off (off by default: the calibration scenes integrate every
    /// grain). Turning it off wakes every grain.
    pub fn set_sleeping(&mut self, on: bool) {
        self.sleeping = on;
        if !on {
            self.owner.fill(0);
            self.calm.fill(0);
        }
    }

    /// Lets grains in `hold` (in the body's frame) sleep on `body`.
    pub fn set_hold(&mut self, body: usize, hold: Hold) {
        self.motion[body].hold = Some(hold);
        self.motion[body].update_holds();
    }

    /// How many grains sleep now.
    pub fn asleep(&self) -> usize {
        self.owner.iter().filter(|&&o| o != 0).count()
    }

    /// Each body's effective gravity, advanced over a step of `duration` whose moves run
    /// from `from` to `to`.
    pub(super) fn track_gravity(&mut self, duration: f64) {
        let blend = (duration / GRAVITY_LAG).min(1.0);
        for (b, m) in self.bodies.iter().zip(&mut self.motion) {
            let rate = (b.to.translation - b.from.translation) / duration;
            let accel = (rate - m.rate) / duration;
            m.rate = rate;
            let felt = b.to.matrix3.transpose() * (gravity() - accel);
            m.gravity += (felt - m.gravity) * blend;
            m.update_holds();
        }
    }

    /// At a substep's start: each body's spin; sleepers woken by their body's gravity or
    /// its removal; the others' velocities over the substep (their positions are the
    /// body's at its start).
    pub(super) fn sleepers_follow(&mut self, dt: f64) {
        for (b, m) in self.bodies.iter().zip(&mut self.motion) {
            m.spin = super::walls::angular_velocity(&b.now, &b.next, dt);
        }
        if !self.sleeping {
            return;
        }
        let wake2 = (WAKE_GRAVITY * super::super::G).powi(2);
        for i in 0..self.x.len() {
            let o = self.owner[i];
            if o == 0 {
                continue;
            }
            let b = (o - 1) as usize;
            // The body's motion at the grain, whether it sleeps on or wakes with it.
            let next = self.bodies[b].next.transform_point3(self.local[i]);
            self.v[i] = (next - self.x[i]) / dt;
            self.w[i] = self.motion[b].spin;
            let m = &self.motion[b];
            if !self.active[b] || !m.holds || m.gravity.distance_squared(self.slept_g[i]) > wake2 {
                self.owner[i] = 0;
            }
        }
    }

    /// At a substep's end: sleepers carried to their body's next pose; the woken woken; calm
    /// grains counted and, once calm for [`CALM_FOR`], put to sleep on their holder.
    pub(super) fn settle(&mut self) {
        if !self.sleeping {
            return;
        }
        let calm_for = (CALM_FOR / super::SUBSTEP).round() as u32;
        for i in 0..self.x.len() {
            let o = self.owner[i];
            if o != 0 {
                self.x[i] = self.bodies[(o - 1) as usize].next.transform_point3(self.local[i]);
                if self.wake[i] {
                    self.owner[i] = 0;
                }
                self.wake[i] = false;
                self.calm[i] = 0;
                continue;
            }
            self.wake[i] = false;
            let h = self.holder[i];
            // Against another body's wall, a grain is not calm: asleep, that wall would wake it.
            let elsewhere = h != NONE && self.touched[i] & !(1u64 << h.min(63)) != 0;
            if h == NONE || !self.holder_calm[i] || elsewhere {
                self.calm[i] = 0;
                continue;
            }
            self.calm[i] += 1;
            if self.calm[i] >= calm_for {
                let b = h as usize;
                self.owner[i] = h + 1;
                self.local[i] = self.bodies[b].next.inverse().transform_point3(self.x[i]);
                self.slept_g[i] = self.motion[b].gravity;
                self.calm[i] = 0;
            }
        }
    }

    /// Whether grain `i`, at `local` in body `b`'s frame, is held by it and calm there;
    /// notes it as the grain's holder if so (a later body overrides an earlier one: a cup
    /// standing on the table holds what is in it).
    #[inline(always)]
    pub(super) fn note_holder(&mut self, i: usize, b: usize, local: glam::DVec3, dt: f64) {
        let Some(hold) = self.motion[b].hold else { return };
        if !self.motion[b].holds || !hold.contains(local) {
            return;
        }
        let body = &self.bodies[b];
        let carried = (body.next.transform_point3(local) - self.x[i]) / dt;
        let calm = (self.v[i] - carried).length_squared() < CALM_SPEED * CALM_SPEED
            && (self.w[i] - self.motion[b].spin).length_squared() < CALM_SPIN * CALM_SPIN;
        self.holder[i] = b as u32;
        self.holder_calm[i] = calm;
    }
}

#[cfg(test)]
mod tests {
    use super::super::walls::{Ring, cup};
    use super::super::{Bed, MAIZE};
    use super::*;
    use glam::DAffine3;

    fn plate_with_a_grain() -> (Bed, usize) {
        // A grain that neither rolls nor slides at 20°: only the hold's tilt keeps it awake.
        let mut bed = Bed::new(super::super::Material { wall_rolling: 0.6, ..MAIZE });
        let plate = bed.add_body(vec![Ring { inner: 0.0, outer: 0.1, bottom: -0.01, top: 0.0 }], DAffine3::IDENTITY);
        bed.set_hold(plate, Hold { radius: 0.1, bottom: 0.0, top: 0.02, max_tilt: 15f64.to_radians() });
        bed.set_sleeping(true);
        bed.add(DVec3::new(0.0, 0.0, MAIZE.radius + 0.001), DVec3::ZERO, MAIZE.radius);
        (bed, plate)
    }

    /// A grain at rest on a plate falls asleep, rides the plate's slow glide with it (not
    /// integrated, at the plate's velocity), and wakes when the plate tilts past its hold.
    #[test]
    fn a_resting_grain_sleeps_rides_its_body_and_wakes_when_it_tilts() {
        let (mut bed, plate) = plate_with_a_grain();
        bed.advance(0.3);
        assert_eq!(bed.asleep(), 1, "a grain at rest for 0.3 s sleeps");
        let before = bed.positions()[0];
        // 1 cm along x in 1 s, minimum jerk: at most 0.06 m/s², far under the wake's.
        let glide = |s: f64| 0.01 * s.powi(3) * (10.0 - 15.0 * s + 6.0 * s * s);
        for k in 1..=1000 {
            bed.move_body(plate, DAffine3::from_translation(DVec3::X * glide(k as f64 / 1000.0)));
            bed.advance(0.001);
            if k == 500 {
                // Halfway, at the glide's top speed: the plate's velocity, not integrated.
                let v = bed.velocities()[0];
                assert!((v - DVec3::X * 0.01875).length() < 1e-4, "{v}");
                assert_eq!(bed.asleep(), 1, "a gentle glide leaves it asleep");
            }
        }
        let moved = bed.positions()[0] - before;
        assert!((moved - DVec3::X * 0.01).length() < 1e-12, "it rode the plate: {moved}");
        // Tilted 20° (past the hold's 15°) over 0.2 s and held there: awake, though still.
        let at = DAffine3::from_translation(DVec3::X * 0.01);
        let tilt = |deg: f64| at * DAffine3::from_rotation_y(deg.to_radians());
        for k in 1..=200 {
            bed.move_body(plate, tilt(20.0 * k as f64 / 200.0));
            bed.advance(0.001);
        }
        bed.advance(0.5);
        assert_eq!(bed.asleep(), 0, "tilted past its hold, the grain stays awake");
        let slid = bed.positions()[0] - before - DVec3::X * 0.01;
        assert!(slid.length() < 0.002, "the grain held on the tilted plate: {slid}");
        // Turned to 10°, within the hold: asleep again once calm.
        for k in 1..=100 {
            bed.move_body(plate, tilt(20.0 - 10.0 * k as f64 / 100.0));
            bed.advance(0.001);
        }
        bed.advance(0.3);
        assert_eq!(bed.asleep(), 1, "back within its hold, the grain sleeps");
    }

    /// A grain dropped on a sleeping layer wakes the grains it strikes; the layer's
    /// untouched grains sleep on. Stepping with sleepers is deterministic.
    #[test]
    fn a_falling_grain_wakes_what_it_strikes_and_the_rest_sleep_on() {
        let run = || {
            let mut bed = Bed::new(MAIZE);
            let c = bed.add_body(cup(0.05, 0.05, 0.004).to_vec(), DAffine3::IDENTITY);
            bed.set_hold(c, Hold { radius: 0.05, bottom: 0.0, top: 0.05, max_tilt: 15f64.to_radians() });
            bed.set_sleeping(true);
            let r = MAIZE.radius;
            for i in -5..=5 {
                bed.add(DVec3::new(i as f64 * 2.05 * r, 0.0, r), DVec3::ZERO, r);
            }
            bed.advance(0.3);
            let layer = bed.len();
            assert_eq!(bed.asleep(), layer, "the layer sleeps");
            bed.add(DVec3::new(0.0, 0.0, 0.04), DVec3::new(0.0, 0.0, -1.0), r);
            bed.advance(0.05);
            (bed.asleep(), layer, bed.positions().to_vec())
        };
        let (asleep, layer, a) = run();
        assert!(asleep < layer && asleep >= layer - 5, "{asleep} of {layer} asleep after the strike");
        let (_, _, b) = run();
        assert_eq!(a, b);
    }
}
