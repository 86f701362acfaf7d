//! The walls a kernel can touch: solids of revolution about a body's z axis, each an
//! annular [`Ring`] (a rectangle in the body's `(ρ, z)` half-plane, turned about z). A cup
//! is a base ring and a wall ring; a plate, a disc; a silo's floor with an orifice, a ring
//! with a hole. Exact closest points, no meshes: a kernel cannot slip between triangles.

use glam::{DAffine3, DQuat, DVec3};

/// A solid of revolution about z: `inner ≤ ρ ≤ outer`, `bottom ≤ z ≤ top` \[m\].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ring {
    /// Inner radius (0: a solid disc).
    pub inner: f64,
    /// Outer radius.
    pub outer: f64,
    /// The lowest z.
    pub bottom: f64,
    /// The highest z.
    pub top: f64,
}

/// A sphere touching a ring: where and how deep, in the body's frame.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    /// The closest point of the ring's surface.
    pub point: DVec3,
    /// Unit normal out of the ring, toward the sphere's centre.
    pub normal: DVec3,
    /// Overlap \[m\].
    pub depth: f64,
}

impl Ring {
    /// Whether a sphere of `radius` at `p` (body frame) touches the ring, and how.
    pub fn touch(&self, p: DVec3, radius: f64) -> Option<Hit> {
        let rho = p.truncate().length();
        // The quickest rejection: outside the ring's bounding cylinder by more than a radius.
        if p.z > self.top + radius || p.z < self.bottom - radius || rho > self.outer + radius {
            return None;
        }
        let e = if rho > 1e-12 { DVec3::new(p.x / rho, p.y / rho, 0.0) } else { DVec3::X };
        // max then min, not clamp: a ring built inside out does not panic (it touches less).
        let (cr, cz) = (rho.max(self.inner).min(self.outer), p.z.max(self.bottom).min(self.top));
        let (dr, dz) = (rho - cr, p.z - cz);
        let d = dr.hypot(dz);
        if d > 0.0 {
            if d >= radius {
                return None;
            }
            let normal = e * (dr / d) + DVec3::Z * (dz / d);
            return Some(Hit { point: e * cr + DVec3::Z * cz, normal, depth: radius - d });
        }
        // The centre is inside the solid: out through the nearest face.
        let faces = [
            (if self.inner > 0.0 { rho - self.inner } else { f64::INFINITY }, -e, e * self.inner + DVec3::Z * p.z),
            (self.outer - rho, e, e * self.outer + DVec3::Z * p.z),
            (p.z - self.bottom, -DVec3::Z, e * rho + DVec3::Z * self.bottom),
            (self.top - p.z, DVec3::Z, e * rho + DVec3::Z * self.top),
        ];
        let (gap, normal, point) = faces.into_iter().min_by(|a, b| a.0.total_cmp(&b.0))?;
        Some(Hit { point, normal, depth: radius + gap })
    }
}

/// An open cup in its own frame (base centre at the origin, axis z, open at `height`):
/// a base of `wall` thickness under the floor and a wall of the same thickness outside
/// `radius`, up to the rim.
pub fn cup(radius: f64, height: f64, wall: f64) -> [Ring; 2] {
    [
        Ring { inner: 0.0, outer: radius + wall, bottom: -wall, top: 0.0 },
        // From the floor up: below it the base's own faces are the cup's (no face twice).
        Ring { inner: radius, outer: radius + wall, bottom: 0.0, top: height },
    ]
}

/// A kinematic body: rings in its frame, its pose now and at the end of the step under
/// way (the walls' velocity is the difference).
#[derive(Debug, Clone)]
pub struct Body {
    /// Its walls.
    pub rings: Vec<Ring>,
    /// Its pose at the start of the substep.
    pub(super) now: DAffine3,
    /// Its pose at the end of the substep.
    pub(super) next: DAffine3,
    /// Where it starts the current move from.
    pub(super) from: DAffine3,
    /// Where the current move ends.
    pub(super) to: DAffine3,
}

impl Body {
    /// A body of `rings` standing at `pose`.
    pub fn new(rings: Vec<Ring>, pose: DAffine3) -> Self {
        Self { rings, now: pose, next: pose, from: pose, to: pose }
    }

    /// Its pose at the start of the substep.
    pub fn pose(&self) -> &DAffine3 {
        &self.now
    }
}

/// The pose a fraction `s` of the way from `a` to `b`: the translation straight, the
/// rotation along the shorter arc.
pub fn between(a: &DAffine3, b: &DAffine3, s: f64) -> DAffine3 {
    let qa = DQuat::from_mat3(&a.matrix3).normalize();
    let qb = DQuat::from_mat3(&b.matrix3).normalize();
    let q = qa.slerp(qb, s);
    DAffine3::from_rotation_translation(q, a.translation.lerp(b.translation, s))
}

/// The angular velocity that turns `a` into `b` in `dt` \[rad/s\].
pub fn angular_velocity(a: &DAffine3, b: &DAffine3, dt: f64) -> DVec3 {
    let qa = DQuat::from_mat3(&a.matrix3).normalize();
    let qb = DQuat::from_mat3(&b.matrix3).normalize();
    let (axis, angle) = (qb * qa.conjugate()).to_axis_angle();
    let angle = if angle > std::f64::consts::PI { angle - 2.0 * std::f64::consts::PI } else { angle };
    axis * (angle / dt)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sphere_in_a_cup_touches_the_floor_and_the_wall_from_inside() {
        let [base, wall] = cup(0.05, 0.1, 0.004);
        let r = 0.004;
        // Resting on the floor, 1 mm deep.
        let h = base.touch(DVec3::new(0.01, 0.0, 0.003), r).unwrap();
        assert!((h.depth - 0.001).abs() < 1e-12 && h.normal.abs_diff_eq(DVec3::Z, 1e-12), "{h:?}");
        assert!(wall.touch(DVec3::new(0.01, 0.0, 0.003), r).is_none());
        // Against the wall from inside: the normal points to the axis.
        let h = wall.touch(DVec3::new(0.0, 0.047, 0.05), r).unwrap();
        assert!((h.depth - 0.001).abs() < 1e-12 && h.normal.abs_diff_eq(-DVec3::Y, 1e-12), "{h:?}");
        // Over the rim's edge: the normal from the rim's inner corner.
        let h = wall.touch(DVec3::new(0.049, 0.0, 0.102), r).unwrap();
        let expect = DVec3::new(-1.0, 0.0, 2.0).normalize();
        assert!(h.normal.abs_diff_eq(expect, 1e-12), "{h:?}");
        // Sunk into the wall's solid: pushed out through the nearer face.
        let h = wall.touch(DVec3::new(0.051, 0.0, 0.05), r).unwrap();
        assert!(h.normal.abs_diff_eq(-DVec3::X, 1e-12) && (h.depth - 0.005).abs() < 1e-12, "{h:?}");
        // Outside the cup, far off.
        assert!(wall.touch(DVec3::new(0.2, 0.0, 0.05), r).is_none());
    }

    #[test]
    fn poses_between_and_the_turn_rate() {
        let a = DAffine3::IDENTITY;
        let b = DAffine3::from_rotation_translation(DQuat::from_rotation_x(0.2), DVec3::new(0.0, 0.0, 0.1));
        let m = between(&a, &b, 0.5);
        assert!(m.translation.abs_diff_eq(DVec3::new(0.0, 0.0, 0.05), 1e-15));
        let w = angular_velocity(&a, &b, 0.1);
        assert!(w.abs_diff_eq(DVec3::X * 2.0, 1e-9), "{w}");
    }
}
