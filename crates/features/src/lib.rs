//! The experts' conditioning vectors of one prediction step, from the poses and the closest
//! points (Kopicki et al., Section IV; the layout of `pushrs.features`, frames of
//! docs/frames.md).
//!
//! `pushrs.features` computes the same numbers with NumPy for the learning samples (whole
//! trials at once); a rollout needs them one step at a time, where NumPy's per-call overhead
//! was most of the step. [`step_features`] follows the NumPy code operation for operation,
//! including the round trips through the `[x, y, z, qw, qx, qy, qz]` layout that the Python
//! `pushrs.se3` wrappers make, so the two agree to the last bits or close to it.

use nalgebra::{Isometry3, Vector3};
use se3::{Pose, Se3Error};

/// Below this `|c - (c . n) n| / |c|` a candidate direction is (nearly) parallel to the contact
/// normal and cannot fix the contact frame's x axis (`pushrs.geometry.DEGENERATE_SIN`).
pub const DEGENERATE_SIN: f64 = 1e-3;

/// The global expert's representation (`pushrs.features.REPRESENTATIONS`).
#[derive(Debug, Clone, PartialEq)]
pub enum Representation {
    /// 18 numbers: the finger's pose in the object frame, the object's world pose, the finger's
    /// motion in the object frame.
    Paper,
    /// 10 numbers (finger position in the object frame, object height, world up in the object
    /// frame, finger translation in the object frame) plus 3 per pusher axis in `axes` (that
    /// axis of the pusher frame in the object frame).
    Gravity { axes: Vec<usize> },
    /// 13 numbers plus 3 per pusher axis, in the object's canonical heading frame (the object's
    /// symmetries pooled, the vertical one frame axis; `pushrs.features`, "heading"):
    /// - `B' = B_t Σ`, where `Σ` is the element of `symmetries` (rotations of the object frame
    ///   that map the shape onto itself; none means the identity only) that [`canonical_symmetry`]
    ///   picks, so states that differ by a symmetry of the shape get one description;
    /// - `G_t = B' S(u')` ([`heading_swing`], `u'` world up in `B'`), whose z axis is world up.
    ///
    /// Numbers: the finger's position in `G_t` (3), the object's height, `u'` (3), the finger's
    /// translation in `G_t` (3), the finger's position in `B'` (3), then each pusher axis in
    /// `G_t`. The global expert scores the object's motion in `G_t` (offset `Σ S(u')`): a turn
    /// about the vertical is the same rotation about `G_t`'s z whichever face the object rests on.
    Heading {
        axes: Vec<usize>,
        symmetries: Vec<[[f64; 3]; 3]>,
    },
}

impl Representation {
    /// Number of the global expert's conditioning numbers.
    pub fn global_dim(&self) -> usize {
        match self {
            Self::Paper => 18,
            Self::Gravity { axes } => 10 + 3 * axes.len(),
            Self::Heading { axes, .. } => HEADING_DIM + 3 * axes.len(),
        }
    }
}

/// One step's closest points between pusher and object (world frame; `pushrs.geometry.Proximity`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    pub finger_point: [f64; 3],
    pub object_point: [f64; 3],
    /// Unit normal from the object towards the finger.
    pub normal: [f64; 3],
}

/// The inputs of both experts for one step (`pushrs.features.ExpertInputs` less the global
/// offset, which is the identity).
#[derive(Debug, Clone, PartialEq)]
pub struct StepFeatures {
    pub global_y: Vec<f64>,
    pub local_y: [f64; 12],
    /// `B_t^-1 B^p_t`, the object contact frame in the object frame.
    pub local_offset: Pose,
    /// The global expert's frame in the object frame: the identity, except for
    /// [`Representation::Heading`] (`Σ S(u')`, no translation).
    pub global_offset: Pose,
}

/// Conditioning numbers of [`Representation::Heading`] before the pusher's axes
/// (`pushrs.features.HEADING_DIM`).
pub const HEADING_DIM: usize = 13;

/// [`canonical_symmetry`]'s generic directions and tie width (`pushrs.features.CANON_UP`,
/// `CANON_FINGER`, `CANON_TIE`): unit vectors on no symmetry axis or mirror plane of a box.
pub const CANON_UP: [f64; 3] = [0.5997301821134201, 0.7496627276417751, 0.27987408498626276];
pub const CANON_FINGER: [f64; 3] = [0.8004403633330706, 0.5002752270831691, 0.3301816498748916];
pub const CANON_TIE: f64 = 0.25;

/// The symmetry `Σ` of `symmetries` that describes a state: world up `u` and the finger's
/// position `f` in the object frame become `Σ^T u`, `Σ^T f`. Of the `Σ` whose `CANON_UP . Σ^T u`
/// is within `CANON_TIE` of the largest (the faces the object rests on, told apart first), the
/// one with the largest `CANON_FINGER . Σ^T f` (the side the finger is on), the first of equals.
/// The identity where `symmetries` is empty.
pub fn canonical_symmetry(
    symmetries: &[[[f64; 3]; 3]],
    u: &[f64; 3],
    f: &[f64; 3],
) -> [[f64; 3]; 3] {
    let up: Vec<f64> = symmetries
        .iter()
        .map(|m| dot(&CANON_UP, &mul_t(m, u)))
        .collect();
    let top = up.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let mut best: Option<(usize, f64)> = None;
    for (i, m) in symmetries.iter().enumerate() {
        if up[i] >= top - CANON_TIE {
            let side = dot(&CANON_FINGER, &mul_t(m, f));
            if best.is_none_or(|(_, b)| side > b) {
                best = Some((i, side));
            }
        }
    }
    match best {
        Some((i, _)) => symmetries[i],
        None => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    }
}

/// `m^T v` for a row-major 3 x 3 `m`: a world vector in the frame of rotation `m`.
fn mul_t(m: &[[f64; 3]; 3], v: &[f64; 3]) -> [f64; 3] {
    std::array::from_fn(|k| m[0][k] * v[0] + m[1][k] * v[1] + m[2][k] * v[2])
}

/// `(B^-1 A, log(B^-1 A), log(B^-1 M_A B))`.
type InObject = (Isometry3<f64>, [f64; 6], [f64; 6]);

/// [`InObject`] as the `"paper"` and `"gravity"` numbers take it, each read back as Python reads
/// it.
fn in_object_frame(
    ia: &Isometry3<f64>,
    ib: &Isometry3<f64>,
    m_a: &Isometry3<f64>,
) -> Result<InObject, Se3Error> {
    let finger_in_object = se3::relative(ib, ia);
    let fio = se3::log(&round_trip(&finger_in_object)?);
    let finger_motion = se3::log(&round_trip(&se3::express(m_a, ib))?);
    Ok((finger_in_object, fio, finger_motion))
}

/// Below this `1 + u_z` the world's up is (nearly) the object's `-z`, where the smallest
/// rotation from `e_z` is not unique: [`heading_swing`] then turns half a turn about x
/// (`pushrs.features.SWING_POLE`).
pub const SWING_POLE: f64 = 1e-9;

/// `[w, x, y, z]` of the smallest rotation taking `e_z` to `u` (world up in the object frame,
/// normalised here): `(1 + u_z, -u_y, u_x, 0)` normalised; half a turn about x where
/// `1 + u_z / |u| < SWING_POLE` (`pushrs.features.heading_swing`).
pub fn heading_swing(u: &[f64; 3]) -> [f64; 4] {
    let n = dot(u, u).sqrt();
    let w = 1.0 + u[2] / n;
    if w.is_nan() || w < SWING_POLE {
        return [0.0, 1.0, 0.0, 0.0];
    }
    let q = [w, -u[1] / n, u[0] / n, 0.0];
    let m = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
    [q[0] / m, q[1] / m, q[2] / m, 0.0]
}

/// What `pushrs.se3` returns to Python and reads back: a pose array, normalised on reading.
fn round_trip(t: &Isometry3<f64>) -> Result<Isometry3<f64>, Se3Error> {
    se3::pose_to_iso(&se3::iso_to_pose(t))
}

/// The rotation matrix of a `[w, x, y, z]` quaternion, row-major, as
/// `pushrs.rotations.quat_to_mat` computes it (no normalisation).
fn quat_to_mat(q: &[f64]) -> [[f64; 3]; 3] {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// MuJoCo's `mju_mat2Quat` (then `qw >= 0`, as `pushrs.rotations.mat_to_quat`); `m` row-major.
pub fn mat_to_quat(m: &[[f64; 3]; 3]) -> [f64; 4] {
    let mut q = [0.0; 4];
    if m[0][0] + m[1][1] + m[2][2] > 0.0 {
        q[0] = 0.5 * (1.0 + m[0][0] + m[1][1] + m[2][2]).sqrt();
        q[1] = 0.25 * (m[2][1] - m[1][2]) / q[0];
        q[2] = 0.25 * (m[0][2] - m[2][0]) / q[0];
        q[3] = 0.25 * (m[1][0] - m[0][1]) / q[0];
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        q[1] = 0.5 * (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt();
        q[0] = 0.25 * (m[2][1] - m[1][2]) / q[1];
        q[2] = 0.25 * (m[0][1] + m[1][0]) / q[1];
        q[3] = 0.25 * (m[0][2] + m[2][0]) / q[1];
    } else if m[1][1] > m[2][2] {
        q[2] = 0.5 * (1.0 - m[0][0] + m[1][1] - m[2][2]).sqrt();
        q[0] = 0.25 * (m[0][2] - m[2][0]) / q[2];
        q[1] = 0.25 * (m[0][1] + m[1][0]) / q[2];
        q[3] = 0.25 * (m[1][2] + m[2][1]) / q[2];
    } else {
        q[3] = 0.5 * (1.0 - m[0][0] - m[1][1] + m[2][2]).sqrt();
        q[0] = 0.25 * (m[1][0] - m[0][1]) / q[3];
        q[1] = 0.25 * (m[0][2] + m[2][0]) / q[3];
        q[2] = 0.25 * (m[1][2] + m[2][1]) / q[3];
    }
    // mju_normalize4
    let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if norm < 1e-15 {
        q = [1.0, 0.0, 0.0, 0.0];
    } else if (norm - 1.0).abs() > 1e-15 {
        let inv = 1.0 / norm;
        for v in &mut q {
            *v *= inv;
        }
    }
    if q[0] < 0.0 {
        for v in &mut q {
            *v = -*v;
        }
    }
    q
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The rotation shared by the contact frames A^p and B^p (`pushrs.geometry.local_frames`): z
/// along the normal `n`; x along world up made orthogonal to `n`, or where that is degenerate
/// the finger's motion direction `mdir`, then world x, then world y; y = z x x. As `[w, x, y, z]`.
pub fn contact_rotation(n: &[f64; 3], mdir: &[f64; 3]) -> [f64; 4] {
    let nan0 = |v: f64| {
        if v.is_nan() {
            0.0
        } else {
            v.clamp(f64::MIN, f64::MAX)
        }
    };
    let cands = [
        [0.0, 0.0, 1.0],
        [nan0(mdir[0]), nan0(mdir[1]), nan0(mdir[2])],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
    ];
    let mut x = [0.0; 3];
    for c in &cands {
        let s = dot(c, n);
        let proj = [c[0] - s * n[0], c[1] - s * n[1], c[2] - s * n[2]];
        let pn = dot(&proj, &proj).sqrt();
        let cn = dot(c, c).sqrt();
        if pn > DEGENERATE_SIN * cn.max(1e-300) && cn > 0.0 {
            x = [proj[0] / pn, proj[1] / pn, proj[2] / pn];
            break;
        }
    }
    let y = [
        n[1] * x[2] - n[2] * x[1],
        n[2] * x[0] - n[0] * x[2],
        n[0] * x[1] - n[1] * x[0],
    ];
    // Columns are the frame's axes.
    mat_to_quat(&[[x[0], y[0], n[0]], [x[1], y[1], n[1]], [x[2], y[2], n[2]]])
}

/// The conditioning vectors and the local offset of one step: finger `a` -> `a1`, object `b`
/// (poses `[x, y, z, qw, qx, qy, qz]`), closest points `contact` between `a` and `b`.
///
/// # Errors
/// [`Se3Error`] for a pose that is not finite or whose quaternion is not unit.
pub fn step_features(
    a: &Pose,
    a1: &Pose,
    b: &Pose,
    contact: &Contact,
    rep: &Representation,
) -> Result<StepFeatures, Se3Error> {
    let (ia, ia1, ib) = (
        se3::pose_to_iso(a)?,
        se3::pose_to_iso(a1)?,
        se3::pose_to_iso(b)?,
    );
    let mdir = [a1[0] - a[0], a1[1] - a[1], a1[2] - a[2]];
    let q = contact_rotation(&contact.normal, &mdir);
    let frame = |p: &[f64; 3]| se3::pose_to_iso(&[p[0], p[1], p[2], q[0], q[1], q[2], q[3]]);
    let (ap, bp) = (frame(&contact.finger_point)?, frame(&contact.object_point)?);
    // M_A = A_{t+1} A_t^-1, each product read back as Python reads it.
    let m_a = round_trip(&se3::compose(&ia1, &round_trip(&se3::inverse(&ia))?))?;

    let mut global_y = Vec::with_capacity(rep.global_dim());
    let mut global_offset = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
    match rep {
        Representation::Paper => {
            let (_, fio, finger_motion) = in_object_frame(&ia, &ib, &m_a)?;
            global_y.extend_from_slice(&fio);
            global_y.extend_from_slice(&se3::log(&ib));
            global_y.extend_from_slice(&finger_motion);
        }
        Representation::Gravity { axes } => {
            let (finger_in_object, fio, finger_motion) = in_object_frame(&ia, &ib, &m_a)?;
            global_y.extend_from_slice(&fio[..3]);
            global_y.push(b[2]);
            global_y.extend_from_slice(&quat_to_mat(&b[3..])[2]);
            global_y.extend_from_slice(&finger_motion[..3]);
            if !axes.is_empty() {
                let rot = quat_to_mat(&se3::iso_to_pose(&finger_in_object)[3..]);
                for &k in axes {
                    global_y.extend((0..3).map(|r| rot[r][k.min(2)]));
                }
            }
        }
        Representation::Heading { axes, symmetries } => {
            let rb = quat_to_mat(&b[3..]);
            // The finger's position in the object frame, R_B^T (a - b), then in B', Σ^T R_B^T.
            let f = mul_t(&rb, &[a[0] - b[0], a[1] - b[1], a[2] - b[2]]);
            let sigma = canonical_symmetry(symmetries, &rb[2], &f);
            let f_b = mul_t(&sigma, &f);
            let up = mul_t(&sigma, &rb[2]);
            let rs = quat_to_mat(&heading_swing(&up));
            // A world vector in G_t: S^T Σ^T R_B^T v.
            let to_g = |v: &[f64; 3]| mul_t(&rs, &mul_t(&sigma, &mul_t(&rb, v)));
            global_y.extend(mul_t(&rs, &f_b));
            global_y.push(b[2]);
            global_y.extend_from_slice(&up);
            global_y.extend(to_g(&mdir));
            global_y.extend(f_b);
            if !axes.is_empty() {
                let ra = quat_to_mat(&a[3..]);
                for &k in axes {
                    global_y.extend(to_g(&std::array::from_fn(|r| ra[r][k.min(2)])));
                }
            }
            // Σ S(u') as a rotation of the object frame.
            let off: [[f64; 3]; 3] = std::array::from_fn(|r| {
                std::array::from_fn(|c| (0..3).map(|k| sigma[r][k] * rs[k][c]).sum())
            });
            let q = mat_to_quat(&off);
            global_offset = [0.0, 0.0, 0.0, q[0], q[1], q[2], q[3]];
        }
    }
    let contact_pose = se3::log(&round_trip(&se3::relative(&ap, &bp))?);
    let local_motion = se3::log(&round_trip(&se3::express(&m_a, &bp))?);
    let mut local_y = [0.0; 12];
    local_y[..6].copy_from_slice(&contact_pose);
    local_y[6..].copy_from_slice(&local_motion);
    Ok(StepFeatures {
        global_y,
        local_y,
        local_offset: se3::iso_to_pose(&se3::relative(&ib, &bp)),
        global_offset,
    })
}

/// Unit vector along `v` (for tests and callers that build normals).
pub fn unit(v: [f64; 3]) -> [f64; 3] {
    let n = Vector3::from(v).normalize();
    [n.x, n.y, n.z]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn yaw(x: f64, y: f64, z: f64, angle: f64) -> Pose {
        [x, y, z, (angle / 2.0).cos(), 0.0, 0.0, (angle / 2.0).sin()]
    }

    #[test]
    fn mat_to_quat_round_trips_every_branch() {
        for q in [
            [1.0, 0.0, 0.0, 0.0],
            [0.1, 0.99, 0.0, 0.0],
            [0.1, 0.0, 0.99, 0.0],
            [0.1, 0.0, 0.0, 0.99],
            [0.5, -0.5, 0.5, -0.5],
        ] {
            let n = (q.iter().map(|v| v * v).sum::<f64>()).sqrt();
            let q = q.map(|v| v / n);
            let back = mat_to_quat(&quat_to_mat(&q));
            for i in 0..4 {
                assert!((back[i] - q[i]).abs() < 1e-12, "{q:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn contact_frame_z_is_the_normal() {
        for n in [
            unit([1.0, 0.2, 0.1]),
            [0.0, 0.0, 1.0],
            unit([0.0, -1.0, 1e-5]),
        ] {
            let q = contact_rotation(&n, &[1.0, 0.0, 0.0]);
            let m = quat_to_mat(&q);
            for (r, nr) in n.iter().enumerate() {
                assert!((m[r][2] - nr).abs() < 1e-12);
            }
            assert!(q[0] >= 0.0);
        }
    }

    #[test]
    fn gravity_features_of_a_finger_beside_the_object() {
        let b = yaw(0.5, 0.0, 0.05, 0.3);
        let a = [0.4, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0];
        let a1 = [0.41, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0];
        let contact = Contact {
            finger_point: [0.45, 0.0, 0.05],
            object_point: [0.46, 0.0, 0.05],
            normal: [-1.0, 0.0, 0.0],
        };
        let rep = Representation::Gravity { axes: vec![] };
        let f = step_features(&a, &a1, &b, &contact, &rep).expect("features");
        assert_eq!(f.global_y.len(), 10);
        assert!((f.global_y[3] - 0.05).abs() < 1e-15); // height
        assert!((f.global_y[6] - 1.0).abs() < 1e-12); // up is the object's z
        let motion = (f.global_y[7].powi(2) + f.global_y[8].powi(2)).sqrt();
        assert!((motion - 0.01).abs() < 1e-12); // the finger's 1 cm, in the object frame
        let with_axis = Representation::Gravity { axes: vec![2] };
        let g = step_features(&a, &a1, &b, &contact, &with_axis).expect("features");
        assert_eq!(g.global_y.len(), 13);
        assert!(step_features(&a, &a1, &[0.0; 7], &contact, &rep).is_err());
    }

    #[test]
    fn heading_swing_takes_e_z_to_world_up_even_at_the_pole() {
        for u in [
            [0.0, 0.0, 1.0],
            [0.0, 1.0, 0.0],
            unit([0.7, 0.1, -0.7]),
            [0.0, 0.0, -1.0],
            unit([1e-12, 0.0, -1.0]),
        ] {
            let r = quat_to_mat(&heading_swing(&u));
            for k in 0..3 {
                assert!((r[k][2] - u[k]).abs() < 1e-9, "{u:?}: {r:?}");
            }
        }
    }

    #[test]
    fn canonical_symmetry_picks_the_face_then_the_finger_side() {
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let rx = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
        let ry = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];
        let rz = [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]];
        let box_group = [id, rx, ry, rz];
        assert_eq!(
            canonical_symmetry(&[], &[0.0, -1.0, 0.0], &[0.1, 0.0, 0.0]),
            id
        );
        // Resting on -y: the half turns about x or z read it as +y; the finger on -x picks z's.
        assert_eq!(
            canonical_symmetry(&box_group, &[0.0, -1.0, 0.0], &[-0.1, 0.0, 0.0]),
            rz
        );
        assert_eq!(
            canonical_symmetry(&box_group, &[0.0, -1.0, 0.0], &[0.1, 0.0, 0.0]),
            rx
        );
        assert_eq!(
            canonical_symmetry(&box_group, &[0.0, 1.0, 0.0], &[0.1, 0.0, 0.0]),
            id
        );
        let rep = Representation::Heading {
            axes: vec![2],
            symmetries: box_group.to_vec(),
        };
        assert_eq!(rep.global_dim(), HEADING_DIM + 3);
    }
}
