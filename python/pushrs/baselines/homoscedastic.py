"""A fixed spread around a point predictor: one Gaussian of residuals, the same for every push
(the baseline the predictive distributions' scores are compared against, docs/uncertainty.md).

:class:`HomoscedasticGaussian` wraps a fitted point predictor (``PushPredictor`` or a
``PhysicsPredictor``) and fits, on learning trials, one covariance of

- the one-step residual: ``m_true - m_pred`` (object frame, ``[t, r]``), the predictor's motion
  from the true pose ``B_t`` against the true motion ``log(B_t^-1 B_{t+1})``; and
- the final-pose residual: ``log(P^-1 B_T)``, the true final pose seen from the rollout's
  predicted one ``P``.

Both are zero-mean Gaussians around the prediction. A memory-based model predicts its own
learning trials almost exactly, so :func:`cross_fitted` fits them on trials that the predictor
whose residuals are taken did not learn from (two folds).
"""

from __future__ import annotations

import numpy as np

from pushrs import se3
from pushrs.model.sample import MIN_STD
from pushrs.model.step import motion_at_rest, wrap_motion

# MIN_STD (the smallest standard deviation of a fitted residual, added to its variance so that a
# few exact predictions make no singular covariance) is the Laplace mixture's floor too.


def _cov(residuals: np.ndarray) -> np.ndarray:
    r = np.asarray(residuals, dtype=np.float64).reshape(-1, 6)
    if len(r) == 0:
        raise ValueError("residuals: expected at least one residual, got none")
    return r.T @ r / len(r) + np.diag(MIN_STD**2)


def step_residuals(model, shape, trials, *, seed: int = 0, moving_only: bool = True):
    """(M, 6) one-step residuals of a ``PushPredictor`` on ``trials``: every step the model
    predicts with the product (or, ``moving_only=False``, every step)."""
    out = []
    for k, tr in enumerate(trials):
        at_rest = True
        for t in range(len(tr.finger_pose) - 1):
            st = model.predict_step(shape, tr.object_pose[t], tr.finger_pose[t],
                                    tr.finger_pose[t + 1], seed=seed + 7919 * k + t,
                                    at_rest=at_rest)
            true = wrap_motion(se3.log(se3.relative(tr.object_pose[t], tr.object_pose[t + 1])))
            at_rest = motion_at_rest(true)
            if moving_only and (st.skipped or not np.isfinite(st.log_score)):
                continue
            out.append(true - st.motion)
    return np.array(out).reshape(-1, 6)


def final_residuals(predicted_finals, true_finals) -> np.ndarray:
    """(K, 6) ``log(P_k^-1 B_k)`` of predicted (K, 7) and true (K, 7) final poses."""
    p = np.asarray(predicted_finals, dtype=np.float64)
    b = np.asarray(true_finals, dtype=np.float64)
    return np.array([se3.log(se3.relative(pk, bk)) for pk, bk in zip(p, b)]).reshape(-1, 6)


class HomoscedasticGaussian:
    """One Gaussian spread around a point predictor's steps and final poses.

    Attributes:
        step_cov: (6, 6) covariance of one step's motion residual (None if not fitted).
        final_cov: (6, 6) covariance of the final pose's residual (None if not fitted).
    """

    def __init__(self, step_cov=None, final_cov=None):
        self.step_cov = None if step_cov is None else np.asarray(step_cov, dtype=np.float64)
        self.final_cov = None if final_cov is None else np.asarray(final_cov, dtype=np.float64)

    @classmethod
    def from_residuals(cls, step_residuals=None, final_residuals=None) -> HomoscedasticGaussian:
        return cls(None if step_residuals is None else _cov(step_residuals),
                   None if final_residuals is None else _cov(final_residuals))

    def step_log_density(self, predicted_motions, true_motions) -> np.ndarray:
        """(M,) log density (nats per m^3 rad^3) of true motions (M, 6) under ``N(pred,
        step_cov)``."""
        if self.step_cov is None:
            raise ValueError("step_cov: not fitted")
        d = np.asarray(true_motions, dtype=np.float64) - np.asarray(predicted_motions)
        inv = np.linalg.inv(self.step_cov)
        _, logdet = np.linalg.slogdet(2 * np.pi * self.step_cov)
        return -0.5 * (np.einsum("ni,ij,nj->n", d, inv, d) + logdet)

    def sample_finals(self, predicted_final, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 7) final poses ``P exp(r)``, ``r ~ N(0, final_cov)``, around the predicted one."""
        if self.final_cov is None:
            raise ValueError("final_cov: not fitted")
        chol = np.linalg.cholesky(self.final_cov)
        r = rng.standard_normal((n, 6)) @ chol.T
        return np.array([se3.compose(predicted_final, se3.exp(v)) for v in r])


def cross_fitted(learn, fit, residuals, *, folds: int = 2) -> np.ndarray:
    """Residuals of a predictor on ``learn``'s trials, each fold's from a predictor ``fit(rest)``
    learnt from the other folds' trials: ``residuals(predictor, fold_trials)`` -> (M, 6)."""
    trials = list(learn)
    if len(trials) < folds:
        raise ValueError(f"learn: expected at least {folds} trials, got {len(trials)}")
    out = []
    for f in range(folds):
        held = trials[f::folds]
        rest = [t for i, t in enumerate(trials) if i % folds != f]
        out.append(residuals(fit(rest), held))
    return np.concatenate(out)
