//! Whole rollouts of the product of experts in the core: the loop of
//! `pushrs.PushPredictor.predict_trajectory` for a spherical finger and an object made of boxes,
//! with the default contact constraint (`"rescore"`).
//!
//! A step of the Python loop spends about as long in Python (its proximity queries, features,
//! the push-out of every candidate mode, their rescoring and order) as in the product's search,
//! and holds the GIL all that time, so batches of rollouts scale badly on two cores. Here every
//! part of a step is Rust: the contact frames ([`geometry`], closed form instead of MuJoCo's
//! `mj_geomDistance`), the experts' inputs (the `features` crate, the same code the Python
//! features call), the search ([`poe::ProductOfExperts::predict_kept`]), and the contact
//! constraint ([`constraint`]): each mode pushed out of the finger, rescored with the step's
//! own conditionals, and ordered as `PushPredictor._rescored` orders them. [`rollouts`] runs
//! many trials side by side on rayon's pool, each trial's steps in order on one thread, so a
//! trial's poses do not depend on the thread count.
//!
//! Exactness: every operation follows the Python loop's, including the round trips through
//! the `[x, y, z, qw, qx, qy, qz]` layout of the `pushrs.se3` wrappers. Only the closest points
//! differ, at rounding level (MuJoCo builds the box's frame from quaternions); a rollout that
//! reaches a knife-edge decision (a sample at the cap's edge, a mode at the contact depth's
//! limit) may then take the other branch. tests/test_core_rollout.py and
//! tests/test_rollout_golden.py measure the differences.

pub mod constraint;
pub mod geometry;

use features::Representation;
use nalgebra::Isometry3;
use poe::{PoeError, PredictOptions, ProductOfExperts};
use rayon::prelude::*;
use se3::{Motion, Pose, Se3Error};

pub use constraint::ContactConstraint;
pub use geometry::{BoxPiece, BoxShape, Proximity};

/// What can go wrong in a rollout.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    #[error("step {step}: {source}")]
    Poe {
        step: usize,
        #[source]
        source: PoeError,
    },
    #[error("step {step}: {source}")]
    Se3 {
        step: usize,
        #[source]
        source: Se3Error,
    },
    #[error("{0}")]
    Input(String),
}

/// Settings of a rollout: `PushPredictor`'s, as its Python loop uses them.
#[derive(Debug, Clone)]
pub struct RolloutConfig {
    /// The product's options of every step (the seed is each step's own; `n_modes` the
    /// candidate modes of the constraint; `d_max` per expert).
    pub opts: PredictOptions,
    pub representation: Representation,
    /// The finger sphere's radius (metres).
    pub radius: f64,
    /// `rest_shortcut`, and the distance beyond which a resting object stays at rest
    /// (`rest_distance + REST_DISTANCE_MARGIN`).
    pub rest_shortcut: bool,
    pub rest_threshold: f64,
    /// `REST_TRANSLATION` (m) and `REST_ROTATION` (rad): a motion below both is at rest.
    pub rest_translation: f64,
    pub rest_rotation: f64,
    pub constraint: ContactConstraint,
}

/// The pose `b exp(m)` as `se3.compose(b, se3.exp(m))` gives it (each through the pose layout).
///
/// # Errors
/// [`Se3Error`] for a motion or pose that is not finite, or a rotation too large.
pub fn compose_motion(b: &Pose, m: &Motion) -> Result<Pose, Se3Error> {
    let e = se3::iso_to_pose(&se3::try_exp(m)?);
    Ok(se3::iso_to_pose(&se3::compose(
        &se3::pose_to_iso(b)?,
        &se3::pose_to_iso(&e)?,
    )))
}

/// `se3.log(se3.relative(b, p))`: the motion from `b` to `p` in `b`'s frame.
///
/// # Errors
/// [`Se3Error`] for a pose that is not finite or not unit.
pub fn motion_between(b: &Pose, p: &Pose) -> Result<Motion, Se3Error> {
    let r = se3::iso_to_pose(&se3::relative(&se3::pose_to_iso(b)?, &se3::pose_to_iso(p)?));
    Ok(se3::log(&se3::pose_to_iso(&r)?))
}

impl RolloutConfig {
    /// `_motion_at_rest`: both the translation and the rotation below their thresholds.
    pub fn at_rest(&self, m: &Motion) -> bool {
        (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt() < self.rest_translation
            && (m[3] * m[3] + m[4] * m[4] + m[5] * m[5]).sqrt() < self.rest_rotation
    }
}

/// One predicted step: the new pose, the motion, and the closest points of the next finger and
/// the new pose when the step queried them (the next step's contact).
struct Step {
    pose: Pose,
    motion: Motion,
    after: Option<Proximity>,
}

/// What every step of a rollout uses.
struct Roller<'a> {
    poe: &'a ProductOfExperts,
    shape: &'a BoxShape,
    cfg: &'a RolloutConfig,
}

impl Roller<'_> {
    /// Step `t` of a rollout: object `b`, finger `a` -> `a1`, their closest points `prox`.
    fn step(
        &self,
        t: usize,
        (b, a, a1): (&Pose, &Pose, &Pose),
        seed: u64,
        at_rest: bool,
        prox: &Proximity,
    ) -> Result<Step, RolloutError> {
        let cfg = self.cfg;
        let se3_err = |source| RolloutError::Se3 { step: t, source };
        if cfg.rest_shortcut && at_rest && prox.distance > cfg.rest_threshold {
            let motion = [0.0; 6];
            return Ok(Step {
                pose: compose_motion(b, &motion).map_err(se3_err)?,
                motion,
                after: None,
            });
        }
        let f = features::step_features(a, a1, b, &prox.contact(), &cfg.representation)
            .map_err(se3_err)?;
        let ys = vec![f.global_y, f.local_y.to_vec()];
        let offsets: Vec<Isometry3<f64>> = vec![
            se3::pose_to_iso(&f.global_offset).map_err(se3_err)?,
            se3::pose_to_iso(&f.local_offset).map_err(se3_err)?,
        ];
        let opts = PredictOptions {
            seed,
            ..cfg.opts.clone()
        };
        let (pred, _, prep) = self
            .poe
            .predict_kept(&ys, &offsets, &opts)
            .map_err(|source| RolloutError::Poe { step: t, source })?;
        let chosen = cfg
            .constraint
            .rescore(self.shape, cfg.radius, b, a1, &pred.modes, &prep)
            .map_err(se3_err)?;
        Ok(Step {
            pose: compose_motion(b, &chosen.motion).map_err(se3_err)?,
            motion: chosen.motion,
            after: Some(chosen.after),
        })
    }
}

/// One trial: the object's poses along the finger poses `fingers` (T rows) from `initial`, step
/// `t` seeded by `seeds[t]` (`predict_trajectory`'s per-step seeds). Row 0 is `initial`.
///
/// # Errors
/// [`RolloutError`] naming the step that failed.
pub fn rollout(
    poe: &ProductOfExperts,
    shape: &BoxShape,
    cfg: &RolloutConfig,
    initial: &Pose,
    fingers: &[Pose],
    seeds: &[u64],
) -> Result<Vec<Pose>, RolloutError> {
    if seeds.len() + 1 < fingers.len() {
        return Err(RolloutError::Input(format!(
            "seeds: expected at least {} step seeds, got {}",
            fingers.len().saturating_sub(1),
            seeds.len()
        )));
    }
    let mut poses = Vec::with_capacity(fingers.len());
    if fingers.is_empty() {
        return Ok(poses);
    }
    poses.push(*initial);
    let roller = Roller { poe, shape, cfg };
    let mut at_rest = true;
    let mut known: Option<Proximity> = None;
    for t in 0..fingers.len() - 1 {
        let b = poses[t];
        let prox = match known.take() {
            Some(p) => p,
            None => shape.proximity(cfg.radius, &fingers[t], &b),
        };
        let s = roller.step(
            t,
            (&b, &fingers[t], &fingers[t + 1]),
            seeds[t],
            at_rest,
            &prox,
        )?;
        at_rest = cfg.at_rest(&s.motion);
        known = s.after;
        poses.push(s.pose);
    }
    Ok(poses)
}

/// Many trials side by side (rayon over the trials, each trial's steps serial on one thread:
/// the product's own loops run inline, [`poe::par::serial`]). Trial `k` is exactly
/// `rollout(.., &initial[k], &fingers[k], &seeds[k])`, whatever the thread count.
///
/// # Errors
/// The first failing trial's error, prefixed with its index.
pub fn rollouts(
    poe: &ProductOfExperts,
    shape: &BoxShape,
    cfg: &RolloutConfig,
    initial: &[Pose],
    fingers: &[Vec<Pose>],
    seeds: &[Vec<u64>],
) -> Result<Vec<Vec<Pose>>, RolloutError> {
    if initial.len() != fingers.len() || initial.len() != seeds.len() {
        return Err(RolloutError::Input(format!(
            "expected as many finger paths and seed rows as initial poses ({}), got {} and {}",
            initial.len(),
            fingers.len(),
            seeds.len()
        )));
    }
    (0..initial.len())
        .into_par_iter()
        .map(|k| {
            poe::par::serial(|| rollout(poe, shape, cfg, &initial[k], &fingers[k], &seeds[k]))
                .map_err(|e| RolloutError::Input(format!("trial {k}: {e}")))
        })
        .collect()
}
