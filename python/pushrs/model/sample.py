"""The model's predictive distributions: each step's modes with weights and a Laplace covariance,
and trajectories drawn step by step from them (docs/uncertainty.md).

A step's product of experts is a density over the object's motion. Around each of its modes
``mu_k`` (those the contact rule kept, :func:`pushrs.model.step.finish`) the Laplace approximation
is the Gaussian ``N(mu_k, c^2 S_k)`` with ``S_k = (-H_k)^-1``, ``H_k`` the Hessian of the log
score there (``Step.hessian``, the one the Newton search computes), and the mode's weight is its
Laplace evidence ``exp(score_k) |S_k|^(1/2)``, normalised. ``c`` is the inflation, one factor
per motion coordinate on the standard deviations (:data:`DEFAULT_INFLATION`, chosen on the
validation seeds).

A drawn trajectory picks each step's motion from that mixture given the *drawn* pose and the
finger's path: the next step's experts are conditioned on where the draw put the object. Steps
the model decides without the product (the rest shortcut, ``static``) stay deterministic.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from pushrs import features, se3, shapes
from pushrs._check import check_seed
from pushrs.geometry import proximity_query
from pushrs.model import contact, rollout, step
from pushrs.model.config import REST_ROTATION, REST_TRANSLATION

DEFAULT_INFLATION = 1.0
"""Factor on the Laplace standard deviations of every mode: 1, the Laplace approximation itself,
had the best Brier score and an energy score within 0.01 cm of the best on the validation seeds;
wider draws cover more but topple the box (docs/uncertainty.md, "Choices on validation")."""

MAX_STD = np.array([0.01, 0.01, 0.01, 0.05, 0.05, 0.05])
"""Largest standard deviation (m, m, m, rad, rad, rad) along a direction where the log score is
not concave at a mode (a pushed-out mode of the contact rule need not be a maximum): the
precision's eigenvalues are floored at ``1 / MAX_STD^2`` in these units, about a bandwidth of the
learning data, so that such a direction spreads like the kernels, not without bound."""

MIN_STD = np.array([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3])
"""Smallest standard deviation (m, m, m, rad, rad, rad) of a mode's Laplace covariance, before
the inflation, and of the fixed spread's residual covariance
(:mod:`pushrs.baselines.homoscedastic`): the same floor for both, so that a motion the kernels
pin to a sharp width (``tz``, ``rx``, ``ry`` of a planar slide) is not scored against a width
finer than the simulation's own creep."""

STILL_STD = np.array([REST_TRANSLATION / 5] * 3 + [REST_ROTATION / 5] * 3)
"""Standard deviation (m, m, m, rad, rad, rad) of a mode at rest
(:func:`pushrs.model.step.motion_at_rest`): a fifth of the rest thresholds, so that a draw from
it is at rest too (chi-square of 3 degrees of freedom beyond 25: about 1e-5), and both the draws
and the density see the same narrow Gaussian."""


@dataclass
class StepDistribution:
    """One step's predictive distribution over the motion (object frame, ``[t, r]``).

    Attributes:
        means: (k, 6) the modes.
        covariances: (k, 6, 6) their Laplace covariances (inflation applied).
        weights: (k,) mixture weights, summing to 1.
        deterministic: True when the step was decided without the product (then ``means[0]``
            with weight 1 and zero covariance).
    """

    means: np.ndarray
    covariances: np.ndarray
    weights: np.ndarray
    deterministic: bool = False

    def sample(self, rng: np.random.Generator, n: int = 1) -> np.ndarray:
        """(n, 6) motions drawn from the mixture (the distribution :meth:`log_density`
        evaluates)."""
        if self.deterministic:
            return np.repeat(self.means[:1], n, axis=0)
        k = rng.choice(len(self.weights), size=n, p=self.weights)
        z = rng.standard_normal((n, 6))
        chol = np.linalg.cholesky(self.covariances)
        return self.means[k] + np.einsum("nij,nj->ni", chol[k], z)

    def log_density(self, motions) -> np.ndarray:
        """(M,) log density (nats, per m^3 rad^3) of the motions (M, 6) under the mixture
        (-inf for a deterministic step, except at its motion, where it is +inf)."""
        x = np.atleast_2d(np.asarray(motions, dtype=np.float64))
        if self.deterministic:
            at = np.all(x == self.means[0], axis=1)
            return np.where(at, np.inf, -np.inf)
        return gaussian_mixture_logpdf(x, self.means, self.covariances, self.weights)


def gaussian_mixture_logpdf(x, means, covs, weights) -> np.ndarray:
    """(M,) log density of points (M, d) under sum_k w_k N(means_k, covs_k)."""
    x = np.atleast_2d(x)
    d = x.shape[1]
    chol = np.linalg.cholesky(covs)                                   # (k, d, d)
    diff = x[:, None, :] - means[None]                                # (M, k, d)
    sol = np.linalg.solve(chol[None], diff[..., None])[..., 0]        # (M, k, d)
    maha = np.sum(sol * sol, axis=2)
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
    with np.errstate(divide="ignore"):
        lw = np.log(weights)
    comp = lw[None] - 0.5 * (maha + logdet[None] + d * np.log(2 * np.pi))
    m = comp.max(axis=1, keepdims=True)
    return (m + np.log(np.exp(comp - m).sum(axis=1, keepdims=True)))[:, 0]


def check_inflation(value) -> np.ndarray:
    """``value`` (one factor, or six, one per motion coordinate ``[tx, ty, tz, rx, ry, rz]``) as
    a (6,) array of factors on the Laplace standard deviations.

    Raises:
        ValueError: naming ``inflation`` unless it is one or six positive finite numbers.
    """
    arr = np.asarray(DEFAULT_INFLATION if value is None else value, dtype=np.float64)
    if arr.shape == ():
        arr = np.full(6, float(arr))
    if arr.shape != (6,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"inflation: expected one or six positive numbers, got {value!r}")
    return arr


def check_defensive(value):
    """``value``, None or ``(weight, covariance)``, as None or ``(float, (6, 6) array)``.

    Raises:
        ValueError: naming ``defensive`` unless the weight is in [0, 1) and the covariance a
            finite symmetric positive definite (6, 6) matrix.
    """
    if value is None:
        return None
    try:
        weight, cov = value
        weight, cov = float(weight), np.asarray(cov, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"defensive: expected None or (weight, (6, 6) covariance), got "
                         f"{value!r}") from None
    if not 0.0 <= weight < 1.0:
        raise ValueError(f"defensive: expected a weight in [0, 1), got {weight!r}")
    if cov.shape != (6, 6) or not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T):
        raise ValueError(f"defensive: expected a finite symmetric (6, 6) covariance, got shape "
                         f"{cov.shape}")
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError("defensive: the covariance is not positive definite") from None
    return weight, cov


def with_defensive(dist: StepDistribution, point, defensive) -> StepDistribution:
    """``dist`` mixed with a Gaussian ``N(point, cov)`` of weight ``w``, ``defensive = (w,
    cov)`` (:func:`check_defensive`): a floor under the density far from every mode, so that one
    true motion the modes miss costs ``-log(w N)`` nats, not an unbounded amount. A
    deterministic step, and ``w = 0``, stay as they are."""
    if defensive is None or dist.deterministic or defensive[0] == 0.0:
        return dist
    w, cov = defensive
    return StepDistribution(np.vstack([dist.means, np.asarray(point, dtype=np.float64)[None]]),
                            np.concatenate([dist.covariances, cov[None]]),
                            np.append((1.0 - w) * dist.weights, w))


def laplace(means, scores, hessians, inflation=DEFAULT_INFLATION, *, min_std=MIN_STD):
    """Covariances (k, 6, 6) and weights (k,) of the Laplace mixture at modes ``means`` (k, 6)
    of log scores ``scores`` and Hessians ``hessians`` (k, 6, 6); ``inflation``: see
    :func:`check_inflation` (the weights do not depend on it). The covariance's eigenvalues lie
    between ``min_std^2`` and ``MAX_STD^2`` (each in the units that make that bound isotropic);
    a mode at rest gets ``diag(STILL_STD^2)`` (:func:`still_narrowed`), its weight unchanged."""
    c = check_inflation(inflation)
    lo = np.asarray(min_std, dtype=np.float64)
    scale = MAX_STD  # in units of MAX_STD the floor on the precision's eigenvalues is 1
    h = np.asarray(hessians, dtype=np.float64)
    prec = -0.5 * (h + np.swapaxes(h, 1, 2)) * np.outer(scale, scale)
    bad = ~np.all(np.isfinite(prec), axis=(1, 2))
    prec[bad] = np.eye(6)
    val, vec = np.linalg.eigh(prec)
    val = np.maximum(val, 1.0)
    cov = np.einsum("kij,kj,klj->kil", vec, 1.0 / val, vec)
    # In units of min_std the floor on the covariance's eigenvalues is 1.
    cov = cov * np.outer(scale / lo, scale / lo)
    val, vec = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, 1, 2)))
    val = np.maximum(val, 1.0)
    cov = np.einsum("kij,kj,klj->kil", vec, val, vec)
    covs = still_narrowed(means, cov * np.outer(lo * c, lo * c))
    logw = np.asarray(scores, dtype=np.float64) + 0.5 * np.sum(np.log(val), axis=1)
    finite = np.isfinite(logw)
    if not finite.any():
        logw, finite = np.zeros(len(logw)), np.ones(len(logw), dtype=bool)
    w = np.where(finite, np.exp(logw - logw[finite].max()), 0.0)
    return covs, w / w.sum()


def still_narrowed(means, covs) -> np.ndarray:
    """``covs`` (k, 6, 6) with the covariance of every mode at rest (``means`` (k, 6),
    :func:`pushrs.model.step.motion_at_rest`) replaced by ``diag(STILL_STD^2)``: the learning
    samples of a still object all have zero motion, so its Laplace width, which the kernels'
    bandwidths set, would make a still object creep."""
    out = np.array(covs, dtype=np.float64, copy=True)
    for j, m in enumerate(np.asarray(means, dtype=np.float64)):
        if step.motion_at_rest(m):
            out[j] = np.diag(STILL_STD**2)
    return out


def _wide(cfg):
    """The config that keeps every candidate mode the contact rule examined."""
    return dataclasses.replace(cfg, n_modes=max(cfg.n_modes, cfg.candidate_modes))


def distribution_of(wide, pending, conditioned, res, query, state, inflation, defensive=None):
    """The :class:`StepDistribution` of a pending step from its conditioned step and search
    result, and the step's point prediction (:func:`pushrs.model.step.finish` under ``wide``,
    the config of :func:`_wide`); ``defensive``: see :func:`with_defensive` (around the point
    prediction)."""
    st, _ = step.finish(wide, state, query, pending, conditioned, res)
    modes = np.asarray(st.modes, dtype=np.float64)
    keep = np.isfinite(st.mode_scores)
    if not keep.any():
        return StepDistribution(st.motion[None], np.zeros((1, 6, 6)), np.ones(1), True), st
    modes, scores = modes[keep], np.asarray(st.mode_scores)[keep]
    hess = np.asarray(conditioned.hessian(modes))
    covs, w = laplace(modes, scores, hess, inflation)
    return with_defensive(StepDistribution(modes, covs, w), st.motion, defensive), st


def step_distribution(model, shape, object_pose, finger_pose, next_finger_pose, *, seed=None,
                      at_rest: bool = False, inflation: float = DEFAULT_INFLATION,
                      defensive=None):
    """The predictive distribution of one step (:class:`StepDistribution`) and its point
    prediction, as :meth:`PushPredictor.predict_step` takes the step; ``defensive``: see
    :func:`with_defensive`."""
    defensive = check_defensive(defensive)
    model._require_fitted()
    cfg, state = model.config, model.state
    shape = shapes.as_shape(shape)
    b = step.as_pose(object_pose, "object_pose")
    a = step.as_pose(finger_pose, "finger_pose")
    a1 = step.as_pose(next_finger_pose, "next_finger_pose")
    seed = cfg.seed if seed is None else check_seed(seed)
    query = proximity_query(shape, state.pusher)
    prox = query.query(a[None], b[None])
    pending = step.plan(_wide(cfg), state, b, a, a1, at_rest, prox, 0)
    if not isinstance(pending, step.Pending):
        return StepDistribution(pending.motion[None], np.zeros((1, 6, 6)), np.ones(1), True), \
            pending
    product = model._method_product()
    conditioned = product.condition(pending.ys, pending.offsets,
                                    step.cond_options(cfg, pending.d_max), threads=1)
    res = conditioned.search(step.search_of(cfg), int(seed), n_modes=pending.n_modes, threads=1)
    return distribution_of(_wide(cfg), pending, conditioned, res, query, state, inflation,
                           defensive)


def sample_rollouts(cfg, state, product, query, init, fingers, n, seed, threads,
                    inflation=DEFAULT_INFLATION, defensive=None):
    """(n, T, 7) trajectories drawn from the model along one finger path (each step's
    distribution mixed with ``defensive``, :func:`with_defensive`, when given).

    Draw ``i`` searches its steps with the seeds of trial ``i`` of
    :func:`pushrs.model.rollout.trial_seeds` and draws its motions from
    ``np.random.default_rng([seed, i])``; the product's batches give the same answers whatever
    ``threads``, so the draws do not depend on it.
    """
    t_len = len(fingers)
    poses = np.empty((n, t_len, 7))
    poses[:, 0] = init
    if t_len == 1 or n == 0:
        return poses
    seeds = rollout.step_seeds(rollout.trial_seeds(seed, n), t_len)
    rngs = [np.random.default_rng([int(seed), i]) for i in range(n)]
    at_rest = np.ones(n, dtype=bool)
    wide = _wide(cfg)
    for t in range(t_len - 1):
        a = np.repeat(fingers[t][None], n, axis=0)
        a1 = np.repeat(fingers[t + 1][None], n, axis=0)
        prox = contact.gather_proximity(query, a, poses[:, t], [None] * n)
        batch = features.step_inputs_batch(a, a1, poses[:, t], prox, cfg.representation,
                                           state.pusher, state.symmetries)
        plans = [step.plan(wide, state, poses[i, t], a[i], a1[i], bool(at_rest[i]), prox, i,
                           batch[i]) for i in range(n)]
        pending = [i for i, p in enumerate(plans) if isinstance(p, step.Pending)]
        motions = np.zeros((n, 6))
        for i, p in enumerate(plans):
            if not isinstance(p, step.Pending):
                motions[i] = p.motion
        if pending:
            first = plans[pending[0]]
            ys = [np.array([plans[i].ys[e] for i in pending]) for e in range(len(first.ys))]
            offsets = np.array([plans[i].offsets for i in pending])
            cond = product.condition_batch(ys, offsets, step.cond_options(cfg, first.d_max),
                                           threads=threads)
            results = product.search_batch(cond, step.search_of(cfg),
                                           seeds=[int(seeds[i, t]) for i in pending],
                                           n_modes=first.n_modes, threads=threads)
            for i, c, res in zip(pending, cond, results):
                dist, _ = distribution_of(wide, plans[i], c, res, query, state, inflation,
                                          defensive)
                motions[i] = step.wrap_motion(dist.sample(rngs[i], 1)[0])
        for i in range(n):
            poses[i, t + 1] = se3.compose(poses[i, t], se3.exp(motions[i]))
            at_rest[i] = step.motion_at_rest(motions[i])
    return poses
