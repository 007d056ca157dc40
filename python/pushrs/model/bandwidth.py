"""Bandwidths of the experts' kernels: the rules of thumb, and likelihood cross-validation
(:func:`cv_bandwidth`, ``bandwidth="lcv"``)."""

from __future__ import annotations

import numpy as np

from pushrs import features
from pushrs._core import KernelDensity


def bandwidths(rule, g: np.ndarray, lo: np.ndarray) -> tuple:
    """Bandwidths of both experts for the joint samples ``g`` (global) and ``lo`` (local): a
    rule name of :data:`pushrs.model.config.BANDWIDTH_RULES` (a rule of thumb is passed on to
    the core by name), or an array of the global expert's then the local expert's.

    Raises:
        ValueError: naming ``bandwidth`` for an array of the wrong length.
    """
    if isinstance(rule, str):
        if rule == "lcv":
            return (cv_bandwidth(g, g.shape[1] - features.MOTION_DIM),
                    cv_bandwidth(lo, features.LOCAL_COND_DIM))
        return rule, rule
    arr = np.asarray(rule, dtype=np.float64)
    want = g.shape[1] + lo.shape[1]
    if arr.shape != (want,):
        raise ValueError(f"bandwidth: expected {want} values, got shape {arr.shape}")
    return arr[: g.shape[1]], arr[g.shape[1] :]


LCV_HELD_OUT = 400
"""Held-out samples of :func:`cv_bandwidth`'s likelihood (a fixed random subset)."""

LCV_BLOCK = 50
"""Samples on either side of a held-out one (in the order stored, i.e. time within a trial) that
:func:`cv_bandwidth` leaves out with it (h-block cross-validation)."""

LCV_NEIGHBOURS = 1024
"""Samples, nearest in the conditioning columns under Silverman's bandwidths, that make each
held-out sample's conditional in :func:`cv_bandwidth` (the predictor's own cap,
``max_samples``)."""

LCV_RANGE = 10.0
""":func:`cv_bandwidth` keeps every bandwidth within this factor of Silverman's."""


def cv_bandwidth(samples: np.ndarray, n_cond: int, *, held_out: int = LCV_HELD_OUT,
                 block: int = LCV_BLOCK, neighbours: int = LCV_NEIGHBOURS,
                 seed: int = 0) -> np.ndarray:
    """Per-dimension bandwidths that maximise the cross-validated likelihood of the conditional.

    The predictor uses each expert through its conditional ``p(z | y)`` (eqs. 11-14): weights
    ``exp(-d_i / 2)`` from the conditioning bandwidths, Gaussian kernels of the motion
    bandwidths. This fits all ``D`` bandwidths (one per dimension) to maximise
    ``sum_m log p(z_m | y_m)`` over ``held_out`` learning samples ``m`` (a fixed random subset),
    each predicted from the other samples without the ``block`` samples stored on either side of
    it: consecutive samples of a trial are near-duplicates, and plain leave-one-out would shrink
    the kernels onto them (h-block cross-validation, Burman, Chow and Nolan 1994). Each
    conditional keeps the ``neighbours`` samples nearest in the conditioning columns under
    Silverman's bandwidths (as the predictor caps its conditionals), chosen once. L-BFGS-B over
    log bandwidths from Silverman's rule, within a factor :data:`LCV_RANGE` of it; a constant
    column keeps its floor.

    Args:
        samples: (N, D) joint samples, the ``n_cond`` conditioning columns first.
        n_cond: number of conditioning columns.
        held_out: held-out samples in the likelihood (all when N is smaller).
        block: samples left out on either side of each held-out one.
        neighbours: samples in each held-out sample's conditional.
        seed: seed of the held-out subset.

    Returns:
        (D,) kernel standard deviations.
    """
    from scipy.optimize import minimize

    x = np.asarray(samples, dtype=np.float64)
    n, d = x.shape
    h0 = np.asarray(KernelDensity(x, bandwidth="silverman").bandwidth, dtype=np.float64)
    free = x.std(axis=0) > 0
    rng = np.random.default_rng(seed)
    rows = np.sort(rng.choice(n, size=min(held_out, n), replace=False))
    far = np.abs(rows[:, None] - np.arange(n)[None]) > block
    k = min(neighbours, int(far.sum(axis=1).min()))
    if k < 2:
        return h0
    scaled = x[:, :n_cond] / h0[:n_cond]
    # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b: (held_out, N) memory, not (held_out, N, n_cond).
    sq_norm = np.einsum("ij,ij->i", scaled, scaled)
    dist = sq_norm[rows, None] + sq_norm[None, :] - 2.0 * (scaled[rows] @ scaled.T)
    dist[~far] = np.inf
    near = np.argpartition(dist, k - 1, axis=1)[:, :k]  # (m, k)
    diff2 = ((x[rows][:, None, :] - x[near]) ** 2).astype(np.float32)  # (m, k, D)
    cond = np.arange(d) < n_cond
    m = len(rows)
    # Squared differences dimension-major, (D_part, m * k): each evaluation is then four
    # matrix-vector products over them (the weighted distances, and the gradient), as einsum's
    # plain loops (a multithreaded BLAS was 20x slower on a loaded 2-core machine).
    d2_cond = np.ascontiguousarray(diff2[:, :, cond].reshape(m * k, -1).T)
    d2_motion = np.ascontiguousarray(diff2[:, :, ~cond].reshape(m * k, -1).T)
    del diff2

    def objective(u: np.ndarray):
        h = h0.copy()
        h[free] = np.exp(u)
        w = (1.0 / (h * h)).astype(np.float32)
        dy = np.einsum("j,jn->n", w[cond], d2_cond).reshape(m, k)
        la = -0.5 * (dy + np.einsum("j,jn->n", w[~cond], d2_motion).reshape(m, k))
        lb = -0.5 * dy
        ma, mb = la.max(axis=1, keepdims=True), lb.max(axis=1, keepdims=True)
        ea, eb = np.exp(la - ma), np.exp(lb - mb)
        sa, sb = ea.sum(axis=1, keepdims=True), eb.sum(axis=1, keepdims=True)
        total = float(np.sum(np.log(sa) + ma - np.log(sb) - mb))
        total -= m * float(np.sum(np.log(h[~cond])))
        a, b = ea / sa, eb / sb
        grad = np.zeros(d)
        grad[cond] = np.einsum("jn,n->j", d2_cond, (a - b).ravel()) * w[cond]
        grad[~cond] = np.einsum("jn,n->j", d2_motion, a.ravel()) * w[~cond] - m
        return -total / m, -grad[free] / m

    u0 = np.log(h0[free])
    span = np.log(LCV_RANGE)
    res = minimize(objective, u0, jac=True, method="L-BFGS-B",
                   bounds=list(zip(u0 - span, u0 + span)), options={"maxiter": 100})
    h = h0.copy()
    h[free] = np.exp(res.x)
    return h
