//! KUKA LWR 4+ kinematics (facts §3.2): modified DH (Craig), `a_{i−1} = 0` for every joint,
//! `T_i = Rx(α_{i−1}) · Rz(θ_i) · Tz(d_i)`.
//!
//! **Base frame: the S11/S12/S13 convention** of the facts doc (pitch axes A2, A3, A5 =
//! −y, +y, −y), the frame its sanity poses are given in. The S7/S14 (and ROS-Industrial)
//! frame differs by a 180° rotation about the base z axis: negate x and y. The simulator and
//! the daemon use this one FK.

use glam::{DAffine3, DMat3, DVec3};

/// Joints.
pub const JOINTS: usize = 7;
/// `α_{i−1}` \[rad\].
pub const ALPHA: [f64; JOINTS] = {
    use std::f64::consts::FRAC_PI_2 as H;
    [0.0, H, -H, -H, H, H, -H]
};
/// `d_i` \[m\].
pub const D: [f64; JOINTS] = [0.3105, 0.0, 0.4, 0.0, 0.39, 0.0, 0.078];

/// Joint `i`'s frame in joint `i − 1`'s (the base's for `i = 0`) at joint angle `q`:
/// `Rx(α_{i−1}) · Rz(q) · Tz(d_i)`.
pub fn link_transform(i: usize, q: f64) -> DAffine3 {
    DAffine3::from_rotation_x(ALPHA[i])
        * DAffine3::from_rotation_z(q)
        * DAffine3::from_translation(DVec3::new(0.0, 0.0, D[i]))
}

/// The frames of every joint and the flange, in the base frame: `frames[i]` is joint i's
/// frame (its z axis is the joint axis), `frames[7]` the flange.
pub fn frames(q: &[f64; JOINTS]) -> [DAffine3; JOINTS + 1] {
    let mut out = [DAffine3::IDENTITY; JOINTS + 1];
    let mut t = DAffine3::IDENTITY;
    for i in 0..JOINTS {
        t *= link_transform(i, q[i]);
        out[i] = t;
    }
    out[JOINTS] = t;
    out
}

/// Flange pose in the base frame \[m\].
pub fn forward(q: &[f64; JOINTS]) -> DAffine3 {
    frames(q)[JOINTS]
}

/// The pose as FRI's 3×4 row-major frame `[r11 r12 r13 px, r21 r22 r23 py, r31 r32 r33 pz]`.
pub fn to_fri_frame(t: &DAffine3) -> [f32; 12] {
    let m: DMat3 = t.matrix3;
    let p = t.translation;
    let mut f = [0.0f32; 12];
    for r in 0..3 {
        let row = m.row(r);
        f[r * 4] = row.x as f32;
        f[r * 4 + 1] = row.y as f32;
        f[r * 4 + 2] = row.z as f32;
        f[r * 4 + 3] = p[r] as f32;
    }
    f
}

/// Geometric Jacobian of the flange in the base frame, 6×7 row-major, rows
/// `[vx, vy, vz, ωx, ωy, ωz]`: column i is `[z_i × (p − p_i); z_i]`.
pub fn jacobian(q: &[f64; JOINTS]) -> [[f64; JOINTS]; 6] {
    let f = frames(q);
    let p = f[JOINTS].translation;
    let mut j = [[0.0; JOINTS]; 6];
    for i in 0..JOINTS {
        let zv: DVec3 = f[i].matrix3.z_axis;
        let v = zv.cross(p - f[i].translation);
        for r in 0..3 {
            j[r][i] = v[r];
            j[r + 3][i] = zv[r];
        }
    }
    j
}

/// FRI's Jacobian layout: 6×7 row-major with rows X, Y, Z, RZ, RY, RX.
pub fn to_fri_jacobian(j: &[[f64; JOINTS]; 6]) -> [f32; 42] {
    let mut out = [0.0f32; 42];
    for (row_out, row_in) in [0usize, 1, 2, 5, 4, 3].iter().enumerate() {
        for c in 0..JOINTS {
            out[row_out * JOINTS + c] = j[*row_in][c] as f32;
        }
    }
    out
}

/// Damped least-squares inverse kinematics for the flange *position* only: from `q0`,
/// iterate `Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e` until the position error is below `tol` \[m\] or
/// `iterations` run out. Returns the joints and the final error \[m\]. Not for the RT path.
/// Joint limits are not considered: see [`ik_position_within`].
pub fn ik_position(target: DVec3, q0: &[f64; JOINTS], tol: f64, iterations: usize) -> ([f64; JOINTS], f64) {
    ik_iterate(target, q0, tol, iterations, None)
}

/// As [`ik_position`], but every iterate is projected into `±limit_rad` per joint, so the
/// solution is a valid pose. Returns the joints and the final error \[m\].
pub fn ik_position_within(
    target: DVec3,
    q0: &[f64; JOINTS],
    limit_rad: &[f64; JOINTS],
    tol: f64,
    iterations: usize,
) -> ([f64; JOINTS], f64) {
    ik_iterate(target, q0, tol, iterations, Some(limit_rad))
}

fn ik_iterate(
    target: DVec3,
    q0: &[f64; JOINTS],
    tol: f64,
    iterations: usize,
    limits: Option<&[f64; JOINTS]>,
) -> ([f64; JOINTS], f64) {
    let mut q = *q0;
    let lambda2 = 1e-4;
    for _ in 0..iterations {
        let e = target - forward(&q).translation;
        if e.length() < tol {
            break;
        }
        let j = jacobian(&q);
        // A = J_v J_vᵀ + λ² I (3×3)
        let mut a = DMat3::ZERO;
        for r in 0..3 {
            for c in 0..3 {
                let s: f64 = (0..JOINTS).map(|k| j[r][k] * j[c][k]).sum();
                a.col_mut(c)[r] = s + if r == c { lambda2 } else { 0.0 };
            }
        }
        let y = a.inverse() * e;
        for k in 0..JOINTS {
            q[k] += j[0][k] * y.x + j[1][k] * y.y + j[2][k] * y.z;
            if let Some(l) = limits {
                q[k] = q[k].clamp(-l[k], l[k]);
            }
        }
    }
    let err = (target - forward(&q).translation).length();
    (q, err)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deg(a: [f64; 7]) -> [f64; 7] {
        a.map(f64::to_radians)
    }

    #[test]
    fn sanity_poses_of_the_facts_doc() {
        let cases: [([f64; 7], [f64; 3]); 5] = [
            ([0.0; 7], [0.0, 0.0, 1.1785]),
            ([0.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0], [-0.868, 0.0, 0.3105]),
            ([0.0, 0.0, 0.0, 90.0, 0.0, 0.0, 0.0], [0.468, 0.0, 0.7105]),
            ([90.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, -0.868, 0.3105]),
            ([0.0, 0.0, 0.0, 0.0, 0.0, 90.0, 0.0], [-0.078, 0.0, 1.1005]),
        ];
        for (q, p) in cases {
            let t = forward(&deg(q)).translation;
            assert!((t - DVec3::from_array(p)).length() < 1e-6, "{q:?}: {t} vs {p:?}");
        }
        // Rotations of the table.
        let r: DMat3 = forward(&deg([0.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0])).matrix3;
        let want = DMat3::from_cols_array(&[0.0, 0.0, 1.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0]); // rows [0 0 −1; 0 1 0; 1 0 0]
        assert!((r - want).to_cols_array().iter().all(|d| d.abs() < 1e-12), "{r}");
        let r0: DMat3 = forward(&[0.0; 7]).matrix3;
        assert!((r0 - DMat3::IDENTITY).to_cols_array().iter().all(|d| d.abs() < 1e-12));
        // The facts doc's rad (0.1, …, 0.7) pose is given to 4 digits.
        let t = forward(&[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]).translation;
        assert!((t - DVec3::new(-0.0292, 0.0188, 1.1555)).length() < 1e-4, "{t}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let q = [0.3, -0.5, 0.7, 1.1, -0.4, 0.9, 0.2];
        let j = jacobian(&q);
        let h = 1e-7;
        for i in 0..JOINTS {
            let (mut qp, mut qm) = (q, q);
            qp[i] += h;
            qm[i] -= h;
            let (tp, tm) = (forward(&qp), forward(&qm));
            let dv = (tp.translation - tm.translation) / (2.0 * h);
            // Angular: ω from dR Rᵀ (skew-symmetric part).
            let (rp, rm, r0): (DMat3, DMat3, DMat3) = (tp.matrix3, tm.matrix3, forward(&q).matrix3);
            let w = ((rp - rm) * (1.0 / (2.0 * h))) * r0.transpose();
            let omega = DVec3::new(w.y_axis.z, w.z_axis.x, w.x_axis.y);
            for r in 0..3 {
                assert!((j[r][i] - dv[r]).abs() < 1e-6, "v[{r}] joint {i}");
                assert!((j[r + 3][i] - omega[r]).abs() < 1e-6, "ω[{r}] joint {i}");
            }
        }
    }

    #[test]
    fn ik_reaches_table_positions() {
        let home = deg([0.0, 30.0, 0.0, -70.0, 0.0, 35.0, 0.0]);
        for (x, y) in [(0.6, -0.1), (0.5, 0.2), (0.7, 0.0)] {
            let target = DVec3::new(x, y, 0.2);
            let (q, err) = ik_position(target, &home, 1e-9, 200);
            assert!(err < 1e-9, "({x}, {y}): {err}");
            assert!((forward(&q).translation - target).length() < 1e-8);
        }
    }
}
