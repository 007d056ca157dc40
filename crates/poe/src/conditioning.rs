//! Conditioning: each expert's conditional for one step (selected through the k-d index and
//! capped, [`crate::CondOptions`]) and its scorer, gathered in a [`Prepared`] step that the
//! searches score hypotheses against.

use crate::kernels::{ExpertScorer, SCORE_GROUP};
use crate::{CondOptions, EmptyPolicy, PoeError, Precision, ProductOfExperts, MOTION_DIM};
use kde::{Conditional, Fallback};
use nalgebra::Isometry3;
use rayon::prelude::*;
use se3::Motion;

/// The experts' conditionals for one prediction step, ready to score hypotheses.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Every expert's conditional (without samples for an expert that abstains).
    pub(crate) conds: Vec<Conditional>,
    pub(crate) offsets: Vec<Isometry3<f64>>,
    /// The scorers of the experts whose conditional has samples, in expert order.
    pub(crate) scorers: Vec<ExpertScorer>,
}

impl Prepared {
    /// Sum of the contributing experts' conditional log densities at `x` (common frame).
    pub fn score(&self, x: &Motion) -> f64 {
        self.scorers.iter().fold(0.0, |acc, s| acc + s.score(x))
    }

    /// Scores of the hypotheses `xs` (row-major, `n x 6`, common frame) into `out` (`n`), in
    /// parallel over groups of [`SCORE_GROUP`]; bit-identical to [`Prepared::score`] for each
    /// row, whatever the thread count.
    ///
    /// # Panics
    /// If `xs.len() != 6 * out.len()`.
    pub fn score_batch(&self, xs: &[f64], out: &mut [f64]) {
        self.score_batch_with(xs, out, Precision::F64);
    }

    /// As [`Prepared::score_batch`] in the given precision ([`Precision::F32`]: within 1e-4
    /// nats plus 1e-6 relative of the f64 scores; still the same bits for every thread count).
    ///
    /// # Panics
    /// If `xs.len() != 6 * out.len()`.
    pub fn score_batch_with(&self, xs: &[f64], out: &mut [f64], precision: Precision) {
        assert_eq!(xs.len(), MOTION_DIM * out.len(), "score_batch: xs is n x 6");
        if crate::par::is_serial() {
            return self.score_serial(xs, out, precision);
        }
        xs.par_chunks(MOTION_DIM * SCORE_GROUP)
            .zip(out.par_chunks_mut(SCORE_GROUP))
            .for_each(|(x, o)| self.score_serial(x, o, precision));
    }

    /// As [`Prepared::score_batch_with`] on the calling thread (groups of [`SCORE_GROUP`]).
    ///
    /// # Panics
    /// If `xs.len() != 6 * out.len()`.
    pub fn score_serial(&self, xs: &[f64], out: &mut [f64], precision: Precision) {
        assert_eq!(
            xs.len(),
            MOTION_DIM * out.len(),
            "score_serial: xs is n x 6"
        );
        for (x, o) in xs
            .chunks(MOTION_DIM * SCORE_GROUP)
            .zip(out.chunks_mut(SCORE_GROUP))
        {
            // A short last group is padded with its last row (the padding is discarded).
            let k = o.len();
            let group: [Motion; SCORE_GROUP] = std::array::from_fn(|g| {
                let r = g.min(k - 1) * MOTION_DIM;
                std::array::from_fn(|j| x[r + j])
            });
            let mut acc = [0.0f64; SCORE_GROUP];
            for s in &self.scorers {
                let v = s.score_group(&group, precision);
                for g in 0..SCORE_GROUP {
                    acc[g] += v[g];
                }
            }
            o.copy_from_slice(&acc[..k]);
        }
    }

    /// Log scores of the motions `xs` (common frame): [`Prepared::score_batch`] of their rows,
    /// what [`ProductOfExperts::log_score`] gives for this step's inputs.
    pub fn log_score(&self, xs: &[Motion]) -> Vec<f64> {
        let flat: Vec<f64> = xs.iter().flatten().copied().collect();
        let mut out = vec![0.0; xs.len()];
        self.score_batch(&flat, &mut out);
        out
    }

    /// The experts whose conditional has samples (the order of the scorers).
    pub fn active(&self) -> Vec<usize> {
        (0..self.conds.len())
            .filter(|&i| !self.conds[i].is_empty())
            .collect()
    }

    /// Per-group scale of the searches (steps, merges, modes): the largest bandwidth over the
    /// contributing experts, translation and rotation separately (frames rotate the axes within
    /// a group, never across).
    pub fn scale(&self) -> [f64; MOTION_DIM] {
        let mut scale = [0.0f64; MOTION_DIM];
        for c in self.conds.iter().filter(|c| !c.is_empty()) {
            let h = c.bandwidth();
            let ht = h[..3].iter().copied().fold(0.0, f64::max);
            let hr = h[3..].iter().copied().fold(0.0, f64::max);
            for j in 0..3 {
                scale[j] = scale[j].max(ht);
                scale[j + 3] = scale[j + 3].max(hr);
            }
        }
        scale
    }

    /// Which experts had no sample within `d_max`.
    pub fn empty(&self) -> Vec<bool> {
        self.conds.iter().map(Conditional::is_empty_match).collect()
    }

    /// How many samples each expert's conditional holds (0 for a skipped expert).
    pub fn n_selected(&self) -> Vec<usize> {
        self.conds.iter().map(Conditional::len).collect()
    }
}

impl ProductOfExperts {
    /// Computes every expert's conditional for one step.
    ///
    /// # Errors
    /// [`PoeError::CountMismatch`], [`PoeError::Kde`], [`PoeError::EmptyConditional`] (policy
    /// `Error`), [`PoeError::AllExpertsEmpty`] (policy `Skip`, every expert empty).
    pub fn prepare(
        &self,
        ys: &[Vec<f64>],
        offsets: &[Isometry3<f64>],
        cond: &CondOptions,
    ) -> Result<Prepared, PoeError> {
        let fallback = cond.fallback;
        let e = self.experts.len();
        for (what, got) in [("ys", ys.len()), ("offsets", offsets.len())] {
            if got != e {
                return Err(PoeError::CountMismatch {
                    what,
                    expected: e,
                    got,
                });
            }
        }
        cond.d_max.check(e)?;
        if cond.max_samples == Some(0) {
            return Err(PoeError::Option(
                "max_samples: expected at least 1, got 0".into(),
            ));
        }
        let kfb = match fallback {
            EmptyPolicy::Nearest(k) => Fallback::Nearest(k),
            EmptyPolicy::Skip | EmptyPolicy::Error => Fallback::Empty,
        };
        // The experts' conditionals and scorers, in parallel (one task each).
        let build = |i: usize| -> Result<(Conditional, Option<ExpertScorer>), PoeError> {
            let (ex, y, l) = (&self.experts[i], &ys[i], &offsets[i]);
            let (d_max, cap) = (cond.d_max.get(i), cond.max_samples);
            let mut c = if cond.use_index {
                ex.kde
                    .conditional_indexed(y, &ex.cond_dims, d_max, kfb, cap)
            } else {
                ex.kde.conditional_capped(y, &ex.cond_dims, d_max, kfb, cap)
            }
            .map_err(|source| PoeError::Kde { expert: i, source })?;
            if let Some(lambda) = self.local_linear[i] {
                c.shift_local_linear(&ex.kde, y, &ex.cond_dims, lambda, crate::is_moving)
                    .map_err(|source| PoeError::Kde { expert: i, source })?;
            }
            let scorer = (!c.is_empty()).then(|| ExpertScorer::new(&c, l));
            Ok((c, scorer))
        };
        let built: Vec<_> = if crate::par::is_serial() {
            (0..e).map(build).collect()
        } else {
            (0..e).into_par_iter().map(build).collect()
        };
        let mut conds = Vec::with_capacity(e);
        let mut scorers = Vec::new();
        for (i, b) in built.into_iter().enumerate() {
            let (c, scorer) = b?;
            match scorer {
                None if fallback == EmptyPolicy::Error => {
                    return Err(PoeError::EmptyConditional { expert: i });
                }
                None => {}
                Some(sc) => scorers.push(sc),
            }
            conds.push(c);
        }
        if scorers.is_empty() {
            return Err(PoeError::AllExpertsEmpty);
        }
        Ok(Prepared {
            conds,
            offsets: offsets.to_vec(),
            scorers,
        })
    }

    /// Log scores of the hypotheses `xs` (common frame), one per motion.
    ///
    /// # Errors
    /// As [`ProductOfExperts::prepare`].
    pub fn log_score(
        &self,
        ys: &[Vec<f64>],
        offsets: &[Isometry3<f64>],
        xs: &[Motion],
        cond: &CondOptions,
    ) -> Result<Vec<f64>, PoeError> {
        Ok(self.prepare(ys, offsets, cond)?.log_score(xs))
    }
}
