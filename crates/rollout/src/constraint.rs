//! The hard contact constraint of a step, `contact_constraint="rescore"`
//! (`pushrs.predictor.push_out` and `PushPredictor._rescored`): every candidate mode's pose is
//! translated horizontally, by the smallest amount, until the finger's next position is no
//! deeper inside it than the learning data saw; the corrected modes are rescored with the
//! step's conditionals and the best one whose finger is then within the depth wins (when
//! none is, the least penetrating).

use crate::geometry::{BoxShape, Proximity};
use crate::{compose_motion, motion_between};
use poe::Prepared;
use se3::{Motion, Pose, Se3Error};
use std::cmp::Ordering;

/// The constraint's settings (`PushPredictor.contact_depth` and the module's constants).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactConstraint {
    /// Deepest finger-object interpenetration in the learning data (m, >= 0).
    pub depth: f64,
    /// `CONTACT_TOLERANCE`: an excess below this is no penetration (m).
    pub tolerance: f64,
    /// `CONTACT_MAX_ITERATIONS`.
    pub max_iterations: usize,
    /// `CONTACT_MIN_HORIZONTAL`: below this horizontal length of the normal the finger presses
    /// down and the table holds the object (no push-out).
    pub min_horizontal: f64,
}

/// The mode a step keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chosen {
    pub motion: Motion,
    pub score: f64,
    /// The closest points of the finger and the chosen pose.
    pub after: Proximity,
}

/// Ascending, NaN last (NumPy's sort order).
fn nan_last(a: f64, b: f64) -> Ordering {
    match (a.is_nan(), b.is_nan()) {
        (false, false) => a.partial_cmp(&b).unwrap_or(Ordering::Equal),
        (true, true) => Ordering::Equal,
        (true, false) => Ordering::Greater,
        (false, true) => Ordering::Less,
    }
}

impl ContactConstraint {
    /// `push_out` of one pose against the finger at `finger`: the corrected pose, whether it
    /// moved, and the closest points at the pose as given (the first query).
    pub fn push_out(
        &self,
        shape: &BoxShape,
        radius: f64,
        finger: &Pose,
        pose: &Pose,
    ) -> (Pose, bool, Proximity) {
        let mut p = *pose;
        let mut moved = false;
        let mut first = None;
        let min_h2 = self.min_horizontal * self.min_horizontal;
        for _ in 0..self.max_iterations {
            let prox = shape.proximity(radius, finger, &p);
            first.get_or_insert(prox);
            let [nx, ny, _] = prox.normal;
            let excess = -prox.distance - self.depth;
            // The squared length of (n_x, n_y, 0), summed as the Python code sums it.
            let h2 = nx * nx + ny * ny + 0.0 * 0.0;
            if !(excess > self.tolerance && h2 >= min_h2) {
                break;
            }
            let c = excess / h2;
            p[0] -= c * nx;
            p[1] -= c * ny;
            p[2] -= c * 0.0;
            moved = true;
        }
        let first = first.unwrap_or_else(|| shape.proximity(radius, finger, pose));
        (p, moved, first)
    }

    /// `PushPredictor._rescored` and the choice of `_step_finish`: the candidate `modes`
    /// (motions from `b`, best first) pushed out of the finger at `a1`, rescored by `prep`
    /// (the step's conditionals), and the first in the order "within the depth, best score
    /// first; then least penetrating first" (stable: ties keep the modes' order).
    ///
    /// # Errors
    /// [`Se3Error`] for a mode whose pose cannot be formed (not finite, too large a rotation).
    pub fn rescore(
        &self,
        shape: &BoxShape,
        radius: f64,
        b: &Pose,
        a1: &Pose,
        modes: &[Motion],
        prep: &Prepared,
    ) -> Result<Chosen, Se3Error> {
        let k = modes.len();
        let mut fixed = Vec::with_capacity(k);
        let mut moved = Vec::with_capacity(k);
        let mut first = Vec::with_capacity(k);
        for m in modes {
            let pose = compose_motion(b, m)?;
            let (p, mv, f) = self.push_out(shape, radius, a1, &pose);
            fixed.push(if mv { motion_between(b, &p)? } else { *m });
            moved.push(mv);
            first.push(f);
        }
        let scores = prep.log_score(&fixed);
        // The modes that did not move are at the poses push-out queried; the moved ones are
        // queried again at their final pose.
        let mut at = first;
        for i in 0..k {
            if moved[i] {
                at[i] = shape.proximity(radius, a1, &compose_motion(b, &fixed[i])?);
            }
        }
        let limit = -(self.depth + self.tolerance + 1e-9);
        let ok: Vec<bool> = at.iter().map(|p| p.distance >= limit).collect();
        let key: Vec<f64> = (0..k)
            .map(|i| -(if ok[i] { scores[i] } else { at[i].distance }))
            .collect();
        let mut order: Vec<usize> = (0..k).collect();
        order.sort_by(|&i, &j| (!ok[i]).cmp(&!ok[j]).then(nan_last(key[i], key[j])));
        let best = order[0];
        Ok(Chosen {
            motion: fixed[best],
            score: scores[best],
            after: at[best],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::BoxPiece;
    use nalgebra::Matrix3;

    fn setup() -> (BoxShape, ContactConstraint) {
        let shape = BoxShape {
            pieces: vec![BoxPiece {
                half: [0.08, 0.025, 0.06],
                pos: [0.0; 3],
                rot: Matrix3::identity(),
            }],
        };
        let c = ContactConstraint {
            depth: 0.001,
            tolerance: 1e-6,
            max_iterations: 8,
            min_horizontal: 0.1,
        };
        (shape, c)
    }

    #[test]
    fn push_out_leaves_the_finger_at_the_learned_depth() {
        let (shape, c) = setup();
        let finger = [0.1, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0];
        // The finger (radius 0.01) 5 mm inside the box's +x face, its centre outside.
        let pose = [0.015, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0];
        let (p, moved, first) = c.push_out(&shape, 0.01, &finger, &pose);
        assert!(moved);
        assert!((first.distance + 0.005).abs() < 1e-12);
        let after = shape.proximity(0.01, &finger, &p);
        assert!(
            (after.distance + c.depth).abs() < 1e-9,
            "{}",
            after.distance
        );
        assert_eq!(p[1..], pose[1..]);
    }

    #[test]
    fn push_out_keeps_poses_within_the_depth_and_fingers_pressing_down() {
        let (shape, c) = setup();
        let pose = [0.0, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0];
        let apart = [0.2, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0];
        let (p, moved, _) = c.push_out(&shape, 0.01, &apart, &pose);
        assert!(!moved);
        assert_eq!(p, pose);
        // From above: the normal is vertical, the table holds the object.
        let above = [0.0, 0.0, 0.125, 1.0, 0.0, 0.0, 0.0];
        let (p, moved, first) = c.push_out(&shape, 0.01, &above, &pose);
        assert!(!moved && first.distance < -c.depth);
        assert_eq!(p, pose);
    }

    #[test]
    fn numpy_order_puts_nan_last() {
        let mut v = [2.0, f64::NAN, -1.0, 0.5];
        v.sort_by(|a, b| nan_last(*a, *b));
        assert_eq!(v[..3], [-1.0, 0.5, 2.0]);
        assert!(v[3].is_nan());
    }
}
