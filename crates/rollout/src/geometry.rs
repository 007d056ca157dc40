//! Closest points between a spherical finger and an object made of boxes: what
//! `pushrs.geometry.ProximityQuery` asks of MuJoCo's `mj_geomDistance`, in closed form.
//!
//! A rollout queries one finger and one object pose hundreds of times (the step's contact
//! frames, then every candidate mode's push-out); through MuJoCo each query is a `mj_kinematics`
//! and a `mj_geomDistance` per piece from Python. For a sphere against a box the answer has a
//! closed form: the box's closest point to the sphere's centre (the centre clamped to the box,
//! or, from inside, pushed to the nearest face) and the signed distance from it less the
//! radius. The union of pieces answers with its nearest piece (the first of equals, as the
//! Python loop keeps the first strictly smaller distance).
//!
//! The normal and the finger point follow `pushrs.geometry`: the normal points from the
//! object's closest point to the sphere's centre, and the finger point is the centre less one
//! radius along it. The numbers agree with MuJoCo's to rounding (tested from Python against
//! `ProximityQuery`), not bit for bit: MuJoCo composes the piece's frame from quaternions.

use nalgebra::{Matrix3, Vector3};
use se3::Pose;

/// `pushrs.geometry.DISTMAX`: distances are reported up to this many metres.
pub const DISTMAX: f64 = 1.0;

/// One box of a shape, in the object frame: half sizes, centre, and rotation (its columns the
/// box's axes in the object frame, `pushrs.shapes._BoxPiece.rot`).
#[derive(Debug, Clone, PartialEq)]
pub struct BoxPiece {
    pub half: [f64; 3],
    pub pos: [f64; 3],
    pub rot: Matrix3<f64>,
}

/// An object made of boxes.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxShape {
    pub pieces: Vec<BoxPiece>,
}

/// The closest points of finger and object (world frame), `pushrs.geometry.Proximity`'s row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proximity {
    /// Signed distance, negative when they interpenetrate (metres, at most [`DISTMAX`]).
    pub distance: f64,
    pub finger_point: [f64; 3],
    pub object_point: [f64; 3],
    /// Unit normal from the object's point towards the finger.
    pub normal: [f64; 3],
}

impl Proximity {
    /// The contact as the `features` crate takes it.
    pub fn contact(&self) -> features::Contact {
        features::Contact {
            finger_point: self.finger_point,
            object_point: self.object_point,
            normal: self.normal,
        }
    }
}

/// The face of a box (half sizes `h`, box frame) nearest to `q` inside it: its axis and the
/// depth of `q` below it (the first of equals).
fn nearest_face(h: &[f64; 3], q: &Vector3<f64>) -> (usize, f64) {
    let mut axis = 0;
    let mut depth = f64::INFINITY;
    for i in 0..3 {
        let d = h[i] - q[i].abs();
        if d < depth {
            depth = d;
            axis = i;
        }
    }
    (axis, depth)
}

/// The closest point of a box (half sizes `h`, box frame) to `q`, and the signed distance of
/// `q` from the box's surface (negative inside).
fn closest_on_box(h: &[f64; 3], q: &Vector3<f64>) -> (Vector3<f64>, f64) {
    let outside = (0..3).any(|i| q[i].abs() > h[i]);
    if outside {
        let c = Vector3::new(
            q[0].clamp(-h[0], h[0]),
            q[1].clamp(-h[1], h[1]),
            q[2].clamp(-h[2], h[2]),
        );
        return (c, (q - c).norm());
    }
    // Inside (or on the surface): pushed to the nearest face.
    let (axis, depth) = nearest_face(h, q);
    let mut c = *q;
    c[axis] = if q[axis] < 0.0 { -h[axis] } else { h[axis] };
    (c, -depth)
}

impl BoxShape {
    /// The closest points of a sphere of `radius` centred at the finger pose's origin and the
    /// object at `object` (poses `[x, y, z, qw, qx, qy, qz]`, unit quaternions).
    pub fn proximity(&self, radius: f64, finger: &Pose, object: &Pose) -> Proximity {
        let q = nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
            object[3], object[4], object[5], object[6],
        ));
        let rb = q.to_rotation_matrix().into_inner();
        let tb = Vector3::new(object[0], object[1], object[2]);
        let centre = Vector3::new(finger[0], finger[1], finger[2]);
        let local = rb.transpose() * (centre - tb);
        // The nearest piece (the first of equals) and its closest point, in its box frame.
        let mut best = f64::INFINITY;
        let mut nearest = (0, Vector3::zeros());
        for (i, piece) in self.pieces.iter().enumerate() {
            let qb = piece.rot.transpose() * (local - Vector3::from(piece.pos));
            let (cp, d) = closest_on_box(&piece.half, &qb);
            if d - radius < best {
                best = d - radius;
                nearest = (i, cp);
            }
        }
        let (i, cp) = nearest;
        let piece = &self.pieces[i];
        let o = rb * (piece.rot * cp + Vector3::from(piece.pos)) + tb;
        let v = centre - o;
        let norm = v.norm();
        let n = if norm > 1e-12 {
            v / norm
        } else {
            // A centre exactly on the surface: the face's outward normal.
            let (axis, _) = nearest_face(&piece.half, &cp);
            let mut face = Vector3::zeros();
            face[axis] = if cp[axis] < 0.0 { -1.0 } else { 1.0 };
            rb * (piece.rot * face)
        };
        let f = centre - radius * n;
        Proximity {
            distance: best.min(DISTMAX),
            finger_point: [f.x, f.y, f.z],
            object_point: [o.x, o.y, o.z],
            normal: [n.x, n.y, n.z],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box() -> BoxShape {
        BoxShape {
            pieces: vec![BoxPiece {
                half: [0.08, 0.025, 0.06],
                pos: [0.0; 3],
                rot: Matrix3::identity(),
            }],
        }
    }

    #[test]
    fn sphere_beside_a_face() {
        let s = unit_box();
        let obj = [0.0, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0];
        let p = s.proximity(0.01, &[0.2, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0], &obj);
        assert!((p.distance - (0.2 - 0.08 - 0.01)).abs() < 1e-15);
        assert!((p.normal[0] - 1.0).abs() < 1e-15);
        assert!((p.object_point[0] - 0.08).abs() < 1e-15);
        assert!((p.finger_point[0] - 0.19).abs() < 1e-15);
    }

    #[test]
    fn penetrating_sphere_has_negative_distance_and_outward_normal() {
        let s = unit_box();
        let obj = [0.0; 7];
        let obj = [obj[0], obj[1], obj[2], 1.0, 0.0, 0.0, 0.0];
        let p = s.proximity(0.01, &[0.0, 0.03, 0.0, 1.0, 0.0, 0.0, 0.0], &obj);
        assert!((p.distance - (0.03 - 0.025 - 0.01)).abs() < 1e-15);
        assert!((p.normal[1] - 1.0).abs() < 1e-15);
    }

    #[test]
    fn corner_and_rotated_object() {
        let s = unit_box();
        // Object turned 90 degrees about z: its x axis is world y.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let obj = [0.0, 0.0, 0.0, h, 0.0, 0.0, h];
        let p = s.proximity(0.0, &[0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0], &obj);
        assert!((p.distance - (0.5 - 0.08)).abs() < 1e-12);
        let c = s.proximity(0.0, &[0.1, 0.1, 0.0, 1.0, 0.0, 0.0, 0.0], &obj);
        let want = ((0.1f64 - 0.025).powi(2) + (0.1f64 - 0.08).powi(2)).sqrt();
        assert!((c.distance - want).abs() < 1e-12);
    }

    #[test]
    fn nearest_piece_wins() {
        let mut s = unit_box();
        s.pieces.push(BoxPiece {
            half: [0.01, 0.01, 0.01],
            pos: [0.5, 0.0, 0.0],
            rot: Matrix3::identity(),
        });
        let obj = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
        let p = s.proximity(0.0, &[0.6, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], &obj);
        assert!((p.distance - 0.09).abs() < 1e-12);
        let far = s.proximity(0.0, &[5.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], &obj);
        assert_eq!(far.distance, DISTMAX);
    }
}
