//! Poses and motions on SE(3), built on nalgebra's `Isometry3<f64>`.
//!
//! This crate is the only place where the pose layout and the motion chart are converted:
//!
//! - a **pose** is `[x, y, z, qw, qx, qy, qz]` (MuJoCo order; nalgebra stores `[x, y, z, w]`),
//! - a **motion** is `[tx, ty, tz, rx, ry, rz]`: a translation plus a rotation vector
//!   (axis * angle). [`exp`] maps it to the pose `(R = Rodrigues(r), t)` and [`log`] maps back with
//!   `|r| <= pi`. This is deliberately *not* the coupled se(3) exponential: translation and rotation
//!   stay separate coordinates, so translations stay in metres.
//!
//! Quaternions `q` and `-q` are the same rotation; [`log`] picks the one with `qw >= 0`, so the
//! returned angle lies in `[0, pi]`. Rotation vectors longer than pi are wrapped by [`wrap_rotvec`].

use nalgebra::{Isometry3, Matrix3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use std::f64::consts::PI;

/// A pose `[x, y, z, qw, qx, qy, qz]`.
pub type Pose = [f64; 7];
/// A motion `[tx, ty, tz, rx, ry, rz]`.
pub type Motion = [f64; 6];

/// Largest accepted deviation of a quaternion's norm from 1. Poses within it are normalised
/// silently (float32 round trips and text files leave ~1e-7); beyond it the quaternion is almost
/// certainly not a rotation (wrong order, a zero row, an unnormalised sum) and is rejected.
pub const QUAT_NORM_TOL: f64 = 1e-3;

/// Below this angle (radians) the Taylor series of sin(a/2)/a is used: the relative error of the
/// two-term series is ~a^4/1920, far below f64 resolution at 1e-4.
const SMALL_ANGLE: f64 = 1e-4;

/// Largest rotation-vector norm (radians) that [`try_exp`] accepts. Rotation vectors of real
/// motions are at most pi (or a few turns in a search box); beyond 1e6 rad the angle modulo 2 pi
/// is known to worse than 1e-10 rad in f64, and near 1e154 the norm itself overflows to infinity
/// and the quaternion becomes NaN, so such a motion is refused rather than turned into garbage.
pub const MAX_ROTATION_NORM: f64 = 1e6;

/// Errors for invalid poses or motions.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Se3Error {
    /// A value was NaN or infinite.
    #[error("expected finite values, got {value} at position {index}")]
    NonFinite { index: usize, value: f64 },
    /// A quaternion's norm was not within [`QUAT_NORM_TOL`] of 1.
    #[error("expected a unit quaternion [qw, qx, qy, qz] (|norm - 1| <= {tol}), got norm {norm}")]
    NotUnit { norm: f64, tol: f64 },
    /// A rotation vector's norm exceeded [`MAX_ROTATION_NORM`].
    #[error("expected a rotation vector of norm <= {max} rad, got {norm}")]
    RotationTooLarge { norm: f64, max: f64 },
}

fn check_finite(v: &[f64]) -> Result<(), Se3Error> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(Se3Error::NonFinite {
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

/// Converts a pose `[x, y, z, qw, qx, qy, qz]` to an isometry, normalising the quaternion.
///
/// # Errors
/// [`Se3Error::NonFinite`] for NaN/inf, [`Se3Error::NotUnit`] if `|‖q‖ - 1| > QUAT_NORM_TOL`.
pub fn pose_to_iso(p: &Pose) -> Result<Isometry3<f64>, Se3Error> {
    check_finite(p)?;
    let q = Quaternion::new(p[3], p[4], p[5], p[6]);
    let norm = q.norm();
    if (norm - 1.0).abs() > QUAT_NORM_TOL {
        return Err(Se3Error::NotUnit {
            norm,
            tol: QUAT_NORM_TOL,
        });
    }
    Ok(Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::new_unchecked(q / norm),
    ))
}

/// Converts an isometry to a pose `[x, y, z, qw, qx, qy, qz]` (the quaternion's sign is kept).
pub fn iso_to_pose(t: &Isometry3<f64>) -> Pose {
    let v = t.translation.vector;
    let q = t.rotation.quaternion();
    [v.x, v.y, v.z, q.w, q.i, q.j, q.k]
}

/// Rotation vector `r` (axis * angle) to a unit quaternion with `qw >= 0` when `|r| <= pi`.
pub fn rotvec_to_quat(r: &Vector3<f64>) -> UnitQuaternion<f64> {
    let a = r.norm();
    let (w, s) = if a < SMALL_ANGLE {
        (1.0 - a * a / 8.0, 0.5 - a * a / 48.0)
    } else {
        ((0.5 * a).cos(), (0.5 * a).sin() / a)
    };
    let q = Quaternion::new(w, s * r.x, s * r.y, s * r.z);
    UnitQuaternion::new_normalize(q)
}

/// Unit quaternion to a rotation vector with `|r| <= pi` (q and -q give the same answer,
/// except at exactly pi where `r` and `-r` are the same rotation).
pub fn quat_to_rotvec(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let s = v.norm();
    let a = 2.0 * s.atan2(w);
    if a < SMALL_ANGLE {
        // a / s = 2 atan(s / w) / s = 2 / w * (1 - s^2 / (3 w^2) + ...) for small s.
        v * (2.0 / w) * (1.0 - s * s / (3.0 * w * w))
    } else {
        v * (a / s)
    }
}

/// Wraps a rotation vector to the equivalent one with `|r| <= pi`.
pub fn wrap_rotvec(r: &Vector3<f64>) -> Vector3<f64> {
    let a = r.norm();
    if a <= PI {
        return *r;
    }
    let wrapped = a - 2.0 * PI * (a / (2.0 * PI)).round();
    r * (wrapped / a)
}

/// `exp(r) v`, the vector `v` rotated by the rotation vector `r` of norm `a` (Rodrigues'
/// formula): `v + s (r x v) + c (r x (r x v))` with `s = sin(a) / a` and `c = (1 - cos a) / a^2`,
/// both from the half angle (no cancellation for small `a`); one `sin_cos`, no matrix.
#[inline]
pub fn rotate_by_rotvec(r: &Vector3<f64>, a: f64, v: &Vector3<f64>) -> Vector3<f64> {
    let (s, c) = if a < SMALL_ANGLE {
        (1.0 - a * a / 6.0, 0.5 - a * a / 24.0)
    } else {
        let (sh, ch) = (0.5 * a).sin_cos();
        let k = sh / a;
        (2.0 * k * ch, 2.0 * k * k)
    };
    let rv = r.cross(v);
    v + rv * s + r.cross(&rv) * c
}

/// Rotation matrix of a rotation vector (Rodrigues' formula).
pub fn rotvec_to_matrix(r: &Vector3<f64>) -> Matrix3<f64> {
    rotvec_to_quat(r).to_rotation_matrix().into_inner()
}

/// Motion `[t, r]` to the isometry `(Rodrigues(r), t)`.
pub fn exp(m: &Motion) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(m[0], m[1], m[2]),
        rotvec_to_quat(&Vector3::new(m[3], m[4], m[5])),
    )
}

/// [`exp`] of a checked motion: finite, with a rotation vector of norm at most
/// [`MAX_ROTATION_NORM`], so the result is always finite.
///
/// # Errors
/// [`Se3Error::NonFinite`] for NaN/inf, [`Se3Error::RotationTooLarge`] beyond the bound.
pub fn try_exp(m: &Motion) -> Result<Isometry3<f64>, Se3Error> {
    check_finite(m)?;
    // The largest component bounds the norm from below, and below the bound the norm cannot
    // overflow: no overflowing squares are ever formed.
    let largest = m[3..].iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let norm = if largest > MAX_ROTATION_NORM {
        largest
    } else {
        Vector3::new(m[3], m[4], m[5]).norm()
    };
    if norm > MAX_ROTATION_NORM {
        return Err(Se3Error::RotationTooLarge {
            norm,
            max: MAX_ROTATION_NORM,
        });
    }
    Ok(exp(m))
}

/// Isometry to the motion `[t, r]` with `|r| <= pi`.
pub fn log(t: &Isometry3<f64>) -> Motion {
    let v = t.translation.vector;
    let r = quat_to_rotvec(&t.rotation);
    [v.x, v.y, v.z, r.x, r.y, r.z]
}

/// Composition `a b`.
pub fn compose(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Isometry3<f64> {
    a * b
}

/// Inverse `a^-1`.
pub fn inverse(a: &Isometry3<f64>) -> Isometry3<f64> {
    a.inverse()
}

/// Relative transform `a^-1 b` ("pose of b in frame a").
pub fn relative(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Isometry3<f64> {
    a.inv_mul(b)
}

/// Re-expresses a motion pose `m` given in frame F in the frame `F l`: `l^-1 m l`.
pub fn express(m: &Isometry3<f64>, l: &Isometry3<f64>) -> Isometry3<f64> {
    l.inv_mul(&(m * l))
}

/// Transforms a point by a pose: `R p + t`.
pub fn transform_point(t: &Isometry3<f64>, p: &[f64; 3]) -> [f64; 3] {
    let q = t * Point3::new(p[0], p[1], p[2]);
    [q.x, q.y, q.z]
}

/// A frame offset precomputed for re-expressing many motions: `log(l^-1 exp(x) l)` in closed form.
///
/// With `l = (Rl, tl)` and `exp(x) = (R, t)`: `l^-1 exp(x) l = (Rl^T R Rl, Rl^T (t + (R - I) tl))`,
/// and the rotation vector of `Rl^T R Rl` is `Rl^T r`. No quaternion logarithm is needed, which
/// makes this the fast path of the product-of-experts evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameOffset {
    rt: Matrix3<f64>,
    tl: Vector3<f64>,
    /// `l` is exactly the identity: the map only wraps the rotation vector.
    identity: bool,
}

impl FrameOffset {
    /// Precomputes the offset `l`.
    pub fn new(l: &Isometry3<f64>) -> Self {
        let rt = l.rotation.to_rotation_matrix().into_inner().transpose();
        let tl = l.translation.vector;
        Self {
            identity: rt == Matrix3::identity() && tl == Vector3::zeros(),
            rt,
            tl,
        }
    }

    /// `log(l^-1 exp(x) l)`, with `x`'s rotation vector wrapped to `|r| <= pi` first.
    pub fn express_motion(&self, x: &Motion) -> Motion {
        let r0 = Vector3::new(x[3], x[4], x[5]);
        let a0 = r0.norm();
        // `wrap_rotvec`, keeping the norm for Rodrigues' formula.
        let (r, a) = if a0 <= PI {
            (r0, a0)
        } else {
            let wrapped = a0 - 2.0 * PI * (a0 / (2.0 * PI)).round();
            (r0 * (wrapped / a0), wrapped.abs())
        };
        if self.identity {
            // What the general formula gives when `rt = I` and `tl = 0` (for finite x:
            // `rm * 0 = 0`, `t + 0 - 0 = t`, `I v = v`, exact up to the sign of a zero), without
            // Rodrigues' formula.
            return [x[0], x[1], x[2], r.x, r.y, r.z];
        }
        let t = Vector3::new(x[0], x[1], x[2]);
        let tp = self.rt * (t + rotate_by_rotvec(&r, a, &self.tl) - self.tl);
        let rp = self.rt * r;
        [tp.x, tp.y, tp.z, rp.x, rp.y, rp.z]
    }
}

/// `log(l^-1 exp(x) l)`: a motion given in the common frame re-expressed in frame `l`.
pub fn express_motion(x: &Motion, l: &Isometry3<f64>) -> Motion {
    FrameOffset::new(l).express_motion(x)
}

#[cfg(test)]
mod try_exp_tests {
    use super::*;

    #[test]
    fn huge_rotation_vectors_are_refused_not_nan() {
        for r in [1e154, 1e7, f64::MAX] {
            let err = try_exp(&[0.0, 0.0, 0.0, r, r, 0.0]).expect_err("refused");
            assert!(matches!(err, Se3Error::RotationTooLarge { .. }), "{err}");
        }
        assert!(matches!(
            try_exp(&[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]),
            Err(Se3Error::NonFinite { index: 0, .. })
        ));
        let ok = try_exp(&[1e300, 0.0, 0.0, 1e5, -1e5, 3.0]).expect("finite");
        let p = iso_to_pose(&ok);
        assert!(p.iter().all(|v| v.is_finite()));
        assert_eq!(p, iso_to_pose(&exp(&[1e300, 0.0, 0.0, 1e5, -1e5, 3.0])));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn motion_strategy(max_angle: f64) -> impl Strategy<Value = Motion> {
        (
            prop::array::uniform3(-2.0f64..2.0),
            prop::array::uniform3(-1.0f64..1.0),
            0.0f64..max_angle,
        )
            .prop_map(|(t, axis, angle)| {
                let a = Vector3::from(axis);
                let n = a.norm().max(1e-9);
                let r = a * (angle / n);
                [t[0], t[1], t[2], r.x, r.y, r.z]
            })
    }

    fn iso_close(a: &Isometry3<f64>, b: &Isometry3<f64>, tol: f64) -> bool {
        let dt = (a.translation.vector - b.translation.vector).norm();
        let dr = a.rotation.angle_to(&b.rotation);
        dt < tol && dr < tol
    }

    #[test]
    fn pose_layout_is_wxyz() {
        // 90 degrees about z.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let t = pose_to_iso(&[1.0, 2.0, 3.0, s, 0.0, 0.0, s]).expect("unit pose");
        let p = transform_point(&t, &[1.0, 0.0, 0.0]);
        assert!((p[0] - 1.0).abs() < 1e-12 && (p[1] - 3.0).abs() < 1e-12);
        assert!((p[2] - 3.0).abs() < 1e-12);
        let back = iso_to_pose(&t);
        assert!((back[3] - s).abs() < 1e-15 && (back[6] - s).abs() < 1e-15);
    }

    #[test]
    fn rejects_bad_quaternions() {
        assert!(matches!(
            pose_to_iso(&[0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0]),
            Err(Se3Error::NotUnit { .. })
        ));
        assert!(matches!(
            pose_to_iso(&[f64::NAN, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
            Err(Se3Error::NonFinite { index: 0, .. })
        ));
        let t = pose_to_iso(&[0.0, 0.0, 0.0, 1.0 + 1e-4, 0.0, 0.0, 0.0]).expect("small deviation");
        assert!((t.rotation.quaternion().norm() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn log_handles_negative_w_and_pi() {
        let q = UnitQuaternion::new_normalize(Quaternion::new(-0.5, 0.5, 0.5, 0.5));
        let r = quat_to_rotvec(&q);
        assert!(r.norm() <= PI + 1e-12);
        assert!(rotvec_to_quat(&r).angle_to(&q) < 1e-12);
        // Exactly pi about x.
        let q = UnitQuaternion::new_normalize(Quaternion::new(0.0, 1.0, 0.0, 0.0));
        let r = quat_to_rotvec(&q);
        assert!((r.norm() - PI).abs() < 1e-12);
        let w = wrap_rotvec(&Vector3::new(1.5 * PI, 0.0, 0.0));
        assert!((w.x + 0.5 * PI).abs() < 1e-12);
    }

    #[test]
    fn small_angles_are_accurate() {
        let r = Vector3::new(1e-9, -2e-9, 3e-9);
        let back = quat_to_rotvec(&rotvec_to_quat(&r));
        assert!((back - r).norm() < 1e-22);
        let r = Vector3::new(5e-5, 0.0, 0.0);
        let back = quat_to_rotvec(&rotvec_to_quat(&r));
        assert!((back - r).norm() < 1e-18);
    }

    proptest! {
        #[test]
        fn rodrigues_rotation_matches_the_matrix(
            x in motion_strategy(3.2),
            v in prop::array::uniform3(-2.0f64..2.0),
        ) {
            let r = Vector3::new(x[3], x[4], x[5]);
            let v = Vector3::from(v);
            let want = rotvec_to_matrix(&r) * v;
            let got = rotate_by_rotvec(&r, r.norm(), &v);
            prop_assert!((got - want).norm() <= 1e-13 * (1.0 + v.norm()), "{got} vs {want}");
        }

        #[test]
        fn identity_offset_shortcut_equals_the_formula(x in motion_strategy(6.0)) {
            let fast = FrameOffset::new(&Isometry3::identity());
            prop_assert!(fast.identity);
            let slow = FrameOffset { identity: false, ..fast };
            // `==` on floats: equal values (a zero's sign may differ).
            prop_assert_eq!(fast.express_motion(&x), slow.express_motion(&x));
        }
    }

    proptest! {
        #[test]
        fn exp_log_roundtrip(m in motion_strategy(PI - 1e-6)) {
            let t = exp(&m);
            let back = log(&t);
            for k in 0..6 {
                prop_assert!((back[k] - m[k]).abs() < 1e-9, "{:?} vs {:?}", back, m);
            }
            prop_assert!(iso_close(&exp(&back), &t, 1e-12));
        }

        #[test]
        fn log_exp_roundtrip_any_quaternion(
            t in prop::array::uniform3(-2.0f64..2.0),
            q in prop::array::uniform4(-1.0f64..1.0),
        ) {
            let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
            prop_assume!(n > 0.1);
            let p = [t[0], t[1], t[2], q[0] / n, q[1] / n, q[2] / n, q[3] / n];
            let iso = pose_to_iso(&p).expect("unit");
            let m = log(&iso);
            prop_assert!((m[3] * m[3] + m[4] * m[4] + m[5] * m[5]).sqrt() <= PI + 1e-12);
            prop_assert!(iso_close(&exp(&m), &iso, 1e-9));
        }

        #[test]
        fn inverse_is_identity(m in motion_strategy(PI)) {
            let t = exp(&m);
            let id = compose(&t, &inverse(&t));
            prop_assert!(iso_close(&id, &Isometry3::identity(), 1e-12));
            prop_assert!(iso_close(&relative(&t, &t), &Isometry3::identity(), 1e-12));
        }

        #[test]
        fn conjugation_matches_closed_form(
            x in motion_strategy(PI - 1e-3),
            l in motion_strategy(PI),
        ) {
            let li = exp(&l);
            let via_log = log(&express(&exp(&x), &li));
            let closed = express_motion(&x, &li);
            for k in 0..6 {
                prop_assert!((via_log[k] - closed[k]).abs() < 1e-9, "{:?} vs {:?}", via_log, closed);
            }
            // Expressing in l and then in l^-1 returns the motion.
            let back = express_motion(&closed, &inverse(&li));
            for k in 0..6 {
                prop_assert!((back[k] - x[k]).abs() < 1e-9);
            }
        }

        #[test]
        fn wrapped_rotvec_is_same_rotation(r in prop::array::uniform3(-10.0f64..10.0)) {
            let r = Vector3::from(r);
            let w = wrap_rotvec(&r);
            prop_assert!(w.norm() <= PI + 1e-12);
            prop_assert!(rotvec_to_quat(&w).angle_to(&rotvec_to_quat(&r)) < 1e-9);
        }
    }
}
