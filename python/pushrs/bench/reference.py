"""NumPy/SciPy reference implementation of the pushrs algorithm: the slow path.

This module re-implements, independently of the Rust core (it never imports ``pushrs._core``),
everything a prediction step needs (Kopicki et al., Sections III-IV, eqs. 5 and 8-14):

- ``se3``-style functions on poses ``[x, y, z, qw, qx, qy, qz]`` (MuJoCo order) and motions
  ``[tx, ty, tz, rx, ry, rz]`` (translation + rotation vector, *not* the coupled se(3) exponential),
  built on :class:`scipy.spatial.transform.Rotation`;
- rule-of-thumb bandwidths (Silverman, Scott) with the floor :data:`MIN_BANDWIDTH`;
- :class:`ReferenceKDE`, a diagonal-Gaussian kernel density (eq. 9, properly normalised) with
  conditionals (eqs. 11-14) that can be evaluated and sampled;
- :class:`ReferenceProductOfExperts`, which maximises the sum of the experts' conditional log
  densities (eq. 5) over motions with :func:`scipy.optimize.differential_evolution` and a
  vectorised objective.

It has two jobs: the oracle that the Rust densities, conditionals and scores must agree with in
tests, and the baseline in the speed benchmark. It is written as a competent researcher would write
it in NumPy (vectorised over samples and candidates, BLAS for the kernel sums, chunked so that
N = 1,000,000 samples fit in memory), so that the benchmark's ratios are honest.

All densities are computed in log space: a product of 18 kernels underflows ``float64`` long
before it stops mattering.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import differential_evolution
from scipy.spatial.transform import Rotation

__all__ = [
    "BOUNDS_MARGIN",
    "DEFAULT_D_MAX",
    "DEFAULT_K_NEAREST",
    "DEFAULT_MAX_SAMPLES",
    "DEFAULT_TOL",
    "MIN_BANDWIDTH",
    "MODE_SEPARATION",
    "QUAT_NORM_TOL",
    "EmptyConditionalError",
    "ReferenceConditional",
    "ReferenceKDE",
    "ReferencePrediction",
    "ReferenceProductOfExperts",
    "compose",
    "exp",
    "express",
    "inverse",
    "log",
    "relative",
    "scott_bandwidth",
    "silverman_bandwidth",
    "transform_points",
]

# Floor on every rule-of-thumb bandwidth. Constant columns (planar pushes never move in z) have
# sigma = 0, which would give a zero-width kernel and infinite densities; 1e-6 (a micrometre, a
# microradian) is far below any physical resolution of the data. Must equal the Rust core's value.
MIN_BANDWIDTH = 1e-6

# Largest accepted deviation of a quaternion's norm from 1 before it is called malformed (rather
# than renormalised): float32 round trips and text files stay well inside it, a typo or a zero
# quaternion does not. Equal to the Rust core's se3::QUAT_NORM_TOL.
QUAT_NORM_TOL = 1e-3

# Default cut-off on the squared Mahalanobis distance (eq. 11) of a conditioning sample. A sample at
# the cut-off has weight exp(-25) ~ 1e-11 relative to a perfect match, so it cannot matter.
DEFAULT_D_MAX = 50.0

# Samples kept by the "nearest" fallback when no sample lies within d_max (the Rust core's
# DEFAULT_K_NEAREST is the same).
DEFAULT_K_NEAREST = 32

# Most samples a product-of-experts conditional keeps: the closest ones in the conditioning space
# (an adaptive d_max). It bounds the cost of a step whatever N, and on the benchmark's synthetic
# data the prediction error is no worse than with every sample (docs/benchmarks.md). Equal to the
# Rust core's poe::DEFAULT_MAX_SAMPLES.
DEFAULT_MAX_SAMPLES = 256

# Default absolute tolerance on the spread (standard deviation) of the population's log scores at
# which differential evolution stops early: 0.01 nats is a 1% density difference.
DEFAULT_TOL = 1e-2

# Margin, in kernel bandwidths of the motion dimensions, by which the search box is widened beyond
# the spread of the seed population, so that the optimum may lie a little outside every seed.
BOUNDS_MARGIN = 3.0

# Two motions are distinct modes when their difference, in units of the motion bandwidths, has a
# Euclidean norm above this: closer than that, two kernels' bumps merge into one.
MODE_SEPARATION = 3.0

# Elements per temporary (rows x samples) block in the kernel sums: 2**22 float64 = 32 MiB.
_CHUNK_ELEMS = 1 << 22

_LOG_2PI = math.log(2.0 * math.pi)


class EmptyConditionalError(RuntimeError):
    """Raised when an empty conditional (no sample within ``d_max``) is sampled or averaged."""


# --------------------------------------------------------------------------------------------
# Argument checks
# --------------------------------------------------------------------------------------------


def _as_rows(a: object, width: int, name: str) -> tuple[np.ndarray, bool]:
    """Return ``a`` as a finite float64 ``(N, width)`` array and whether it was a single row."""
    arr = np.asarray(a, dtype=np.float64)
    single = arr.ndim == 1
    if single:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name}: expected shape (N, {width}) or ({width},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return arr, single


def _as_matrix(a: object, cols: int | None, name: str) -> np.ndarray:
    """Return ``a`` as a finite float64 2-D array, with ``cols`` columns when given."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or (cols is not None and arr.shape[1] != cols):
        want = f"(M, {cols})" if cols is not None else "(N, D)"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return arr


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


# --------------------------------------------------------------------------------------------
# SE(3): poses [x, y, z, qw, qx, qy, qz] and motions [tx, ty, tz, rx, ry, rz]
# --------------------------------------------------------------------------------------------


def _split(poses: np.ndarray, name: str) -> tuple[np.ndarray, Rotation]:
    """Split checked ``(N, 7)`` poses into translations ``(N, 3)`` and a ``Rotation``.

    The one place where MuJoCo's scalar-first quaternion order becomes SciPy's scalar-last one.
    """
    q = poses[:, 3:7]
    norm = np.linalg.norm(q, axis=1)
    if np.any(np.abs(norm - 1.0) > QUAT_NORM_TOL):
        worst = float(norm[np.argmax(np.abs(norm - 1.0))])
        raise ValueError(f"{name}: expected unit quaternions [qw, qx, qy, qz], got norm {worst}")
    return poses[:, :3], Rotation.from_quat(q[:, [1, 2, 3, 0]])


def _join(t: np.ndarray, rot: Rotation) -> np.ndarray:
    """Join translations ``(N, 3)`` and a ``Rotation`` into ``(N, 7)`` poses with ``qw >= 0``."""
    q = rot.as_quat(canonical=True).reshape(-1, 4)
    out = np.empty((t.shape[0], 7))
    out[:, :3] = t
    out[:, 3] = q[:, 3]
    out[:, 4:] = q[:, :3]
    return out


def _ret(a: np.ndarray, single: bool) -> np.ndarray:
    return a[0] if single else a


def exp(v: np.ndarray) -> np.ndarray:
    """Map motions to poses: ``R = Rodrigues(r)``, translation unchanged.

    Args:
        v: (N, 6) or (6,) motions [tx, ty, tz, rx, ry, rz]; any rotation-vector length.

    Returns:
        (N, 7) or (7,) poses [x, y, z, qw, qx, qy, qz] with ``qw >= 0``.

    Raises:
        ValueError: wrong shape or non-finite values.
    """
    v, single = _as_rows(v, 6, "v")
    return _ret(_join(v[:, :3], Rotation.from_rotvec(v[:, 3:])), single)


def log(p: np.ndarray) -> np.ndarray:
    """Map poses to motions, the inverse of :func:`exp`; rotation vectors have ``|r| <= pi``.

    ``q`` and ``-q`` give the same motion.

    Args:
        p: (N, 7) or (7,) poses [x, y, z, qw, qx, qy, qz].

    Returns:
        (N, 6) or (6,) motions [tx, ty, tz, rx, ry, rz].

    Raises:
        ValueError: wrong shape, non-finite values or a quaternion far from unit norm.
    """
    p, single = _as_rows(p, 7, "p")
    t, rot = _split(p, "p")
    return _ret(np.hstack([t, rot.as_rotvec()]), single)


def _broadcast(a: np.ndarray, b: np.ndarray, names: tuple[str, str]):
    """Broadcast two (N, 7) pose arrays to a common row count (equal, or one of them 1)."""
    if a.shape[0] != b.shape[0] and a.shape[0] != 1 and b.shape[0] != 1:
        raise ValueError(
            f"{names[0]}, {names[1]}: expected equal row counts or one row, "
            f"got {a.shape[0]} and {b.shape[0]}"
        )
    n = max(a.shape[0], b.shape[0])
    if a.shape[0] != n:
        a = np.repeat(a, n, axis=0)
    if b.shape[0] != n:
        b = np.repeat(b, n, axis=0)
    return a, b


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Compose poses, ``a b`` (apply ``b`` first, then ``a``); rows broadcast.

    Args:
        a: (N, 7) or (7,) poses.
        b: (N, 7) or (7,) poses.

    Returns:
        (N, 7) poses, or (7,) when both inputs are single rows.

    Raises:
        ValueError: bad shapes, non-finite values, non-unit quaternions.
    """
    a, sa = _as_rows(a, 7, "a")
    b, sb = _as_rows(b, 7, "b")
    a, b = _broadcast(a, b, ("a", "b"))
    ta, ra = _split(a, "a")
    tb, rb = _split(b, "b")
    return _ret(_join(ta + ra.apply(tb), ra * rb), sa and sb)


def inverse(a: np.ndarray) -> np.ndarray:
    """Invert poses: ``a^-1 = (R^T, -R^T t)``.

    Args:
        a: (N, 7) or (7,) poses.

    Returns:
        (N, 7) or (7,) poses.

    Raises:
        ValueError: bad shape, non-finite values, non-unit quaternions.
    """
    a, single = _as_rows(a, 7, "a")
    t, r = _split(a, "a")
    ri = r.inv()
    return _ret(_join(-ri.apply(t), ri), single)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose of ``b`` in frame ``a``: ``a^-1 b``; rows broadcast.

    Args:
        a: (N, 7) or (7,) poses of the reference frames.
        b: (N, 7) or (7,) poses.

    Returns:
        (N, 7) poses, or (7,) when both inputs are single rows.

    Raises:
        ValueError: bad shapes, non-finite values, non-unit quaternions.
    """
    return compose(inverse(a), b)


def _express_tr(t: np.ndarray, r: Rotation, tl: np.ndarray, rl: Rotation):
    """``L^-1 M L`` on split poses: ``(R_L^T R R_L, R_L^T (R t_L + t - t_L))``."""
    rli = rl.inv()
    return rli.apply(r.apply(tl) + t - tl), rli * r * rl


def express(m: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Re-express motion poses ``m`` given in frame F in the frame ``F L``: ``L^-1 m L``.

    Args:
        m: (N, 7) or (7,) motion poses in frame F.
        frame: (N, 7) or (7,) poses ``L`` of the new frame in F; rows broadcast with ``m``.

    Returns:
        (N, 7) poses, or (7,) when both inputs are single rows.

    Raises:
        ValueError: bad shapes, non-finite values, non-unit quaternions.
    """
    m, sm = _as_rows(m, 7, "m")
    frame, sl = _as_rows(frame, 7, "frame")
    m, frame = _broadcast(m, frame, ("m", "frame"))
    t, r = _split(m, "m")
    tl, rl = _split(frame, "frame")
    return _ret(_join(*_express_tr(t, r, tl, rl)), sm and sl)


def transform_points(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points from a frame to its parent: ``R p + t``.

    Args:
        pose: (7,) pose of the frame.
        pts: (M, 3) points in the frame.

    Returns:
        (M, 3) points in the parent frame.

    Raises:
        ValueError: bad shapes, non-finite values, non-unit quaternion.
    """
    pose_arr = np.asarray(pose, dtype=np.float64)
    if pose_arr.shape != (7,):
        raise ValueError(f"pose: expected shape (7,), got {pose_arr.shape}")
    p, _ = _as_rows(pose_arr, 7, "pose")
    x = _as_matrix(pts, 3, "pts")
    t, r = _split(p, "pose")
    return r.apply(x).reshape(-1, 3) + t


# --------------------------------------------------------------------------------------------
# Bandwidths
# --------------------------------------------------------------------------------------------


def _sample_std(samples: np.ndarray) -> np.ndarray:
    if samples.shape[0] < 2:
        raise ValueError(
            f"samples: a rule-of-thumb bandwidth needs at least 2 samples, got {samples.shape[0]}"
        )
    return samples.std(axis=0, ddof=1)


def silverman_bandwidth(samples: np.ndarray) -> np.ndarray:
    """Silverman's multivariate rule of thumb, ``h_j = sigma_j (4 / ((D + 2) N))^(1 / (D + 4))``.

    ``sigma_j`` is the sample standard deviation (ddof=1); each ``h_j`` is floored at
    :data:`MIN_BANDWIDTH`.

    Args:
        samples: (N, D) samples, N >= 2.

    Returns:
        (D,) kernel standard deviations.

    Raises:
        ValueError: bad shape, non-finite values or fewer than 2 samples.
    """
    x = _as_matrix(samples, None, "samples")
    n, d = x.shape
    h = _sample_std(x) * (4.0 / ((d + 2) * n)) ** (1.0 / (d + 4))
    return np.maximum(h, MIN_BANDWIDTH)


def scott_bandwidth(samples: np.ndarray) -> np.ndarray:
    """Scott's rule, ``h_j = sigma_j N^(-1 / (D + 4))``, floored at :data:`MIN_BANDWIDTH`.

    Args:
        samples: (N, D) samples, N >= 2.

    Returns:
        (D,) kernel standard deviations.

    Raises:
        ValueError: bad shape, non-finite values or fewer than 2 samples.
    """
    x = _as_matrix(samples, None, "samples")
    n, d = x.shape
    h = _sample_std(x) * n ** (-1.0 / (d + 4))
    return np.maximum(h, MIN_BANDWIDTH)


# --------------------------------------------------------------------------------------------
# Kernel sums
# --------------------------------------------------------------------------------------------


def _logsumexp_rows(a: np.ndarray) -> np.ndarray:
    """``log(sum(exp(a), axis=1))`` for finite ``a`` (R, C); overwrites ``a`` to save memory."""
    m = a.max(axis=1)
    a -= m[:, None]
    np.exp(a, out=a)
    return np.log(a.sum(axis=1)) + m


def _log_kernel_sum(xs: np.ndarray, centres: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """``log sum_i exp(bias_i - |xs - c_i|^2 / 2)`` per row of ``xs``, in bandwidth units.

    Uses ``-|x - c|^2 / 2 = x.c - |x|^2 / 2 - |c|^2 / 2`` so the (rows x samples) block is one BLAS
    product; ``bias`` already holds ``-|c_i|^2 / 2``. Inputs are centred on the sample set, which
    keeps the cancellation error at ~1e-14 per unit of squared distance. Rows are chunked so the
    block never exceeds :data:`_CHUNK_ELEMS` elements.

    Args:
        xs: (R, L) query points, scaled and centred.
        centres: (M, L) kernel centres, scaled and centred.
        bias: (M,) per-kernel log weight minus ``|c_i|^2 / 2``.

    Returns:
        (R,) log kernel sums.
    """
    r = xs.shape[0]
    out = np.empty(r)
    step = max(1, _CHUNK_ELEMS // max(1, centres.shape[0]))
    half_sq = 0.5 * np.einsum("ij,ij->i", xs, xs)
    for s in range(0, r, step):
        block = xs[s : s + step] @ centres.T
        block += bias
        out[s : s + step] = _logsumexp_rows(block)
    return out - half_sq


# --------------------------------------------------------------------------------------------
# Kernel densities
# --------------------------------------------------------------------------------------------


class ReferenceKDE:
    """Gaussian kernel density with a diagonal bandwidth over a joint sample set (eq. 9).

    ``p(x) = (1/N) sum_i prod_j N(x_j; X_ij, h_j^2)``, where ``h_j`` is the kernel's standard
    deviation in dimension j.

    Args:
        samples: (N, D) joint samples, N >= 1 (N >= 2 for a rule-of-thumb bandwidth).
        bandwidth: ``"silverman"`` (default), ``"scott"`` or a (D,) array of positive values.

    Raises:
        ValueError: bad shape, non-finite or empty samples, unknown rule, bad bandwidth array.
    """

    def __init__(self, samples: np.ndarray, bandwidth: str | np.ndarray = "silverman") -> None:
        x = _as_matrix(samples, None, "samples")
        if x.shape[0] == 0 or x.shape[1] == 0:
            raise ValueError(f"samples: expected at least one sample and dimension, got {x.shape}")
        self._rule: str | None = None
        self._fixed: np.ndarray | None = None
        if isinstance(bandwidth, str):
            if bandwidth not in ("silverman", "scott"):
                raise ValueError(
                    f"bandwidth: expected 'silverman', 'scott' or an array, got {bandwidth!r}"
                )
            self._rule = bandwidth
        else:
            h = np.asarray(bandwidth, dtype=np.float64)
            if h.shape != (x.shape[1],):
                raise ValueError(f"bandwidth: expected shape ({x.shape[1]},), got {h.shape}")
            if not np.all(np.isfinite(h)) or np.any(h <= 0):
                raise ValueError("bandwidth: expected finite positive values")
            self._fixed = h.copy()
        self._set_samples(x.copy())

    def _set_samples(self, x: np.ndarray) -> None:
        self._x = x
        if self._rule == "silverman":
            self._h = silverman_bandwidth(x)
        elif self._rule == "scott":
            self._h = scott_bandwidth(x)
        else:
            assert self._fixed is not None
            self._h = self._fixed
        # Scaled copy X / h: every distance below is a plain Euclidean one in these units.
        self._xs = x / self._h
        self._xs_mean = self._xs.mean(axis=0)
        self._joint: tuple[np.ndarray, np.ndarray] | None = None

    def add(self, samples: np.ndarray) -> None:
        """Append samples; a rule-of-thumb bandwidth is recomputed on the enlarged set.

        Args:
            samples: (N', D) new joint samples.

        Raises:
            ValueError: wrong shape or non-finite values.
        """
        x = _as_matrix(samples, self.dim, "samples")
        self._set_samples(np.vstack([self._x, x]))

    @property
    def bandwidth(self) -> np.ndarray:
        """(D,) kernel standard deviations."""
        return self._h.copy()

    @property
    def samples(self) -> np.ndarray:
        """(N, D) joint samples."""
        return self._x.copy()

    @property
    def n_samples(self) -> int:
        """Number of stored samples N."""
        return self._x.shape[0]

    @property
    def dim(self) -> int:
        """Dimension D of the joint vectors."""
        return self._x.shape[1]

    def log_density(self, x: np.ndarray) -> np.ndarray:
        """Joint log density, ``log((1/N) sum_i prod_j N(x_j; X_ij, h_j^2))``.

        Args:
            x: (M, D) query points.

        Returns:
            (M,) log densities (finite for any finite query).

        Raises:
            ValueError: wrong shape or non-finite values.
        """
        q = _as_matrix(x, self.dim, "x")
        if self._joint is None:
            c = self._xs - self._xs_mean
            self._joint = (c, -0.5 * np.einsum("ij,ij->i", c, c))
        c, bias = self._joint
        qs = q / self._h - self._xs_mean
        const = -math.log(self.n_samples) - np.log(self._h).sum() - 0.5 * self.dim * _LOG_2PI
        return _log_kernel_sum(qs, c, bias) + const

    def sq_mahalanobis(self, y: np.ndarray, dims: Sequence[int]) -> np.ndarray:
        """Squared Mahalanobis distances of every sample to ``y`` over ``dims`` (eq. 11).

        ``d_i = sum_{j in dims} ((y_j - X_ij) / h_j)^2``.

        Args:
            y: (K,) conditioning vector.
            dims: the K conditioning column indices, distinct, in [0, D).

        Returns:
            (N,) distances.

        Raises:
            ValueError: bad ``y`` or ``dims``.
        """
        dims_arr, y_arr = self._check_cond(y, dims)
        return self._distances(y_arr, dims_arr)

    def _check_cond(self, y: np.ndarray, dims: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        dims_arr = np.asarray(dims)
        if dims_arr.ndim != 1 or (dims_arr.size and dims_arr.dtype.kind not in "iu"):
            raise ValueError(f"dims: expected a list of column indices, got {dims!r}")
        dims_arr = dims_arr.astype(np.intp)
        if np.any(dims_arr < 0) or np.any(dims_arr >= self.dim):
            raise ValueError(f"dims: expected indices in [0, {self.dim}), got {dims_arr.tolist()}")
        if len(set(dims_arr.tolist())) != dims_arr.size or dims_arr.size >= self.dim:
            raise ValueError(
                f"dims: expected distinct indices leaving at least one dimension, "
                f"got {dims_arr.tolist()}"
            )
        y_arr = np.asarray(y, dtype=np.float64)
        if y_arr.shape != (dims_arr.size,):
            raise ValueError(f"y: expected shape ({dims_arr.size},), got {y_arr.shape}")
        if not np.all(np.isfinite(y_arr)):
            raise ValueError("y: expected finite values, got NaN or inf")
        return dims_arr, y_arr

    def _distances(self, y: np.ndarray, dims: np.ndarray) -> np.ndarray:
        ys = y / self._h[dims]
        n = self.n_samples
        out = np.empty(n)
        step = max(1, _CHUNK_ELEMS // max(1, dims.size))
        for s in range(0, n, step):
            diff = self._xs[s : s + step, dims] - ys
            out[s : s + step] = np.einsum("ij,ij->i", diff, diff)
        return out

    def conditional(
        self,
        y: np.ndarray,
        dims: Sequence[int],
        d_max: float = DEFAULT_D_MAX,
        fallback: str = "empty",
        k_nearest: int = DEFAULT_K_NEAREST,
        max_samples: int | None = None,
    ) -> ReferenceConditional:
        """Conditional density of the remaining dimensions given ``y`` on ``dims`` (eqs. 11-14).

        Keeps the samples with squared Mahalanobis distance ``d_i <= d_max`` over ``dims`` and
        weights them ``w_i = exp(-d_i / 2)``, normalised. When no sample qualifies, ``fallback``
        decides: ``"empty"`` gives an empty conditional (``.empty`` is True); ``"nearest"`` keeps
        the ``k_nearest`` samples with the smallest ``d_i`` (``.fallback_used`` is True).

        Args:
            y: (K,) conditioning vector.
            dims: the K conditioning column indices (distinct; at least one column must remain).
            d_max: cut-off on ``d_i``, > 0.
            fallback: ``"empty"`` or ``"nearest"``.
            k_nearest: samples kept by the ``"nearest"`` fallback, >= 1.
            max_samples: keep at most this many of the samples within ``d_max``: those with the
                smallest ``d_i`` (ties by index), in increasing index order; None keeps all.

        Returns:
            A :class:`ReferenceConditional` over the remaining dimensions, in ascending order.

        Raises:
            ValueError: bad ``y``, ``dims``, ``d_max``, ``fallback`` or ``k_nearest``.
        """
        dims_arr, y_arr = self._check_cond(y, dims)
        if not (np.isfinite(d_max) and d_max > 0):
            raise ValueError(f"d_max: expected a finite value > 0, got {d_max}")
        if fallback not in ("empty", "nearest"):
            raise ValueError(f"fallback: expected 'empty' or 'nearest', got {fallback!r}")
        if int(k_nearest) != k_nearest or k_nearest < 1:
            raise ValueError(f"k_nearest: expected an integer >= 1, got {k_nearest}")
        if max_samples is not None and (int(max_samples) != max_samples or max_samples < 1):
            raise ValueError(f"max_samples: expected None or an integer >= 1, got {max_samples}")
        d = self._distances(y_arr, dims_arr)
        idx = np.flatnonzero(d <= d_max)
        if max_samples is not None and idx.size > max_samples:
            order = np.lexsort((idx, d[idx]))  # by distance, ties by index
            idx = np.sort(idx[order[: int(max_samples)]])
        used = False
        if idx.size == 0 and fallback == "nearest":
            k = min(int(k_nearest), d.size)
            idx = np.argpartition(d, k - 1)[:k] if k < d.size else np.arange(d.size)
            idx = idx[np.argsort(d[idx], kind="stable")]
            used = True
        rest = np.setdiff1d(np.arange(self.dim), dims_arr)
        return ReferenceConditional(
            self._x[np.ix_(idx, rest)], d[idx], self._h[rest], rest, idx, used
        )


class ReferenceConditional:
    """Weighted-sample conditional density ``p(z | y)`` (eqs. 13-14).

    ``p(z | y) = sum_i w_i prod_j N(z_j; Z_ij, h_j^2)`` with ``w_i`` proportional to
    ``exp(-d_i / 2)`` and summing to one. Built by :meth:`ReferenceKDE.conditional`.

    Attributes:
        samples: (M, L) selected samples of the remaining dimensions.
        distances: (M,) their squared Mahalanobis distances ``d_i``.
        log_weights: (M,) normalised log weights.
        weights: (M,) normalised weights.
        bandwidth: (L,) kernel standard deviations of the remaining dimensions.
        dims: (L,) column indices of the remaining dimensions in the joint vector.
        indices: (M,) row indices of the selected samples in the joint sample set.
        empty: True when no sample was selected.
        fallback_used: True when the "nearest" fallback chose the samples.
    """

    def __init__(
        self,
        samples: np.ndarray,
        distances: np.ndarray,
        bandwidth: np.ndarray,
        dims: np.ndarray,
        indices: np.ndarray,
        fallback_used: bool,
    ) -> None:
        self.samples = samples
        self.distances = distances
        self.bandwidth = bandwidth.copy()
        self.dims = dims
        self.indices = indices
        self.fallback_used = fallback_used
        self.empty = samples.shape[0] == 0
        if self.empty:
            self.log_weights = np.empty(0)
        else:
            lw = -0.5 * distances
            self.log_weights = lw - _logsumexp_rows(lw[None, :].copy())[0]
        self.weights = np.exp(self.log_weights)
        # Hot-path state: centres scaled by the bandwidth and centred on their weighted mean.
        self._zs = samples / self.bandwidth
        self._centre = self.weights @ self._zs if not self.empty else np.zeros(len(dims))
        self._zs -= self._centre
        self._bias = self.log_weights - 0.5 * np.einsum("ij,ij->i", self._zs, self._zs)
        self._const = -np.log(self.bandwidth).sum() - 0.5 * len(dims) * _LOG_2PI

    @property
    def n_samples(self) -> int:
        """Number M of selected samples."""
        return self.samples.shape[0]

    @property
    def dim(self) -> int:
        """Dimension L of the conditional."""
        return self.bandwidth.shape[0]

    def log_density(self, z: np.ndarray) -> np.ndarray:
        """Conditional log density, ``logsumexp_i(log w_i + sum_j log N(z_j; Z_ij, h_j^2))``.

        Args:
            z: (M', L) query points.

        Returns:
            (M',) log densities; all ``-inf`` for an empty conditional.

        Raises:
            ValueError: wrong shape or non-finite values.
        """
        q = _as_matrix(z, self.dim, "z")
        return self._log_density(q)

    def _log_density(self, q: np.ndarray) -> np.ndarray:
        if self.empty:
            return np.full(q.shape[0], -np.inf)
        return (
            _log_kernel_sum(q / self.bandwidth - self._centre, self._zs, self._bias) + self._const
        )

    def sample(self, n: int, seed: int | np.random.Generator | None = None) -> np.ndarray:
        """Draw by importance resampling of the selected samples plus Gaussian kernel noise.

        Args:
            n: number of draws, >= 0.
            seed: an int seed or a ``numpy.random.Generator``.

        Returns:
            (n, L) draws.

        Raises:
            ValueError: negative ``n``.
            EmptyConditionalError: the conditional is empty.
        """
        if int(n) != n or n < 0:
            raise ValueError(f"n: expected an integer >= 0, got {n}")
        if self.empty:
            raise EmptyConditionalError("cannot sample an empty conditional (no sample in d_max)")
        rng = _rng(seed)
        idx = rng.choice(self.n_samples, size=int(n), p=self.weights)
        return self.samples[idx] + rng.standard_normal((int(n), self.dim)) * self.bandwidth

    def mean(self) -> np.ndarray:
        """Weighted mean ``sum_i w_i Z_i``: the kernel-regression answer.

        Returns:
            (L,) mean.

        Raises:
            EmptyConditionalError: the conditional is empty.
        """
        if self.empty:
            raise EmptyConditionalError("an empty conditional has no mean (no sample in d_max)")
        return self.weights @ self.samples


# --------------------------------------------------------------------------------------------
# Product of experts
# --------------------------------------------------------------------------------------------


@dataclass
class ReferencePrediction:
    """Result of :meth:`ReferenceProductOfExperts.predict`.

    Attributes:
        motion: (6,) best motion in the common frame, ``|r| <= pi``.
        log_score: its score, the sum of the experts' conditional log densities.
        nfev: number of candidate motions scored (initial population included).
        nit: generations run.
        modes: (k, 6) best distinct motions among the final population and the seeds, best
            first; distinct means more than :data:`MODE_SEPARATION` motion bandwidths apart.
        mode_scores: (k,) their scores.
        empty: (E,) True for the experts with no sample within ``d_max``.
        n_selected: (E,) samples in each expert's conditional.
        time_conditional: seconds spent building conditionals and seeding.
        time_optimise: seconds spent in differential evolution.
        extra: diagnostics: ``"bounds"`` (6, 2) search box, ``"init"`` (popsize, 6) seeds.
    """

    motion: np.ndarray
    log_score: float
    nfev: int
    nit: int
    modes: np.ndarray
    mode_scores: np.ndarray
    empty: np.ndarray
    n_selected: np.ndarray
    time_conditional: float = 0.0
    time_optimise: float = 0.0
    extra: dict = field(default_factory=dict)


def _motions_in_frame(x: np.ndarray, tl: np.ndarray, rl: Rotation) -> np.ndarray:
    """``log(L^-1 exp(x) L)`` for motions x (S, 6) and one frame ``L`` (t (3,), R): (S, 6)."""
    r = Rotation.from_rotvec(x[:, 3:])
    t2, r2 = _express_tr(x[:, :3], r, tl, rl)
    return np.hstack([t2, r2.as_rotvec()])


class ReferenceProductOfExperts:
    """Product of conditional kernel densities over motions (eq. 5), maximised by SciPy's DE.

    Expert e is a :class:`ReferenceKDE` over joint vectors whose columns ``cond_dims[e]`` hold its
    conditioning vector ``y_e`` and whose 6 remaining columns (ascending order) hold the object's
    motion ``z_e = [t, r]`` expressed in the expert's frame. A hypothesis ``x`` is a motion in the
    common frame; expert e scores ``log p_e(log(express(exp(x), L_e)) | y_e)``.

    Args:
        experts: the E kernel densities.
        cond_dims: per expert, its conditioning column indices (all columns but 6).

    Raises:
        ValueError: no experts, mismatched lengths, or conditioning dims not leaving 6 columns.
    """

    def __init__(self, experts: Sequence[ReferenceKDE], cond_dims: Sequence[Sequence[int]]):
        if len(experts) == 0:
            raise ValueError("experts: expected at least one expert")
        if len(cond_dims) != len(experts):
            raise ValueError(
                f"cond_dims: expected {len(experts)} lists, one per expert, got {len(cond_dims)}"
            )
        for e, (kde, dims) in enumerate(zip(experts, cond_dims)):
            if not isinstance(kde, ReferenceKDE):
                raise TypeError(f"experts[{e}]: expected a ReferenceKDE, got {type(kde)}")
            if kde.dim - len(dims) != 6:
                raise ValueError(
                    f"cond_dims[{e}]: expected {kde.dim - 6} conditioning dims leaving the 6 "
                    f"motion columns, got {len(dims)}"
                )
        self.experts = list(experts)
        self.cond_dims = [list(d) for d in cond_dims]

    def conditionals(
        self,
        ys: Sequence[np.ndarray],
        *,
        d_max: float | Sequence[float] = DEFAULT_D_MAX,
        fallback: str = "nearest",
        k_nearest: int = DEFAULT_K_NEAREST,
        max_samples: int | None = DEFAULT_MAX_SAMPLES,
    ) -> list[ReferenceConditional]:
        """Each expert's conditional given its ``y_e``.

        Args:
            ys: E conditioning vectors, (K_e,) each.
            d_max: one cut-off for every expert or a sequence of E, one per expert.
            fallback, k_nearest, max_samples: as in :meth:`ReferenceKDE.conditional`.

        Returns:
            E conditionals over 6-D motions in the experts' frames.

        Raises:
            ValueError: wrong number or shape of ``ys``, bad ``d_max``/``fallback``/``k_nearest``.
        """
        if len(ys) != len(self.experts):
            raise ValueError(f"ys: expected {len(self.experts)} vectors, got {len(ys)}")
        d = np.asarray(d_max, dtype=np.float64)
        if d.ndim == 0:
            d = np.full(len(self.experts), float(d))
        if d.shape != (len(self.experts),):
            raise ValueError(
                f"d_max: expected a float or {len(self.experts)} values (one per expert), "
                f"got shape {d.shape}"
            )
        return [
            kde.conditional(y, dims, d_max=float(de), fallback=fallback, k_nearest=k_nearest,
                            max_samples=max_samples)
            for kde, y, dims, de in zip(self.experts, ys, self.cond_dims, d)
        ]

    @staticmethod
    def _frames(offsets: Sequence[np.ndarray], n: int) -> list[tuple[np.ndarray, Rotation]]:
        if len(offsets) != n:
            raise ValueError(f"offsets: expected {n} poses, got {len(offsets)}")
        out = []
        for e, off in enumerate(offsets):
            p = np.asarray(off, dtype=np.float64)
            if p.shape != (7,):
                raise ValueError(f"offsets[{e}]: expected shape (7,), got {p.shape}")
            p2, _ = _as_rows(p, 7, f"offsets[{e}]")
            tl, rl = _split(p2, f"offsets[{e}]")
            out.append((tl[0].copy(), rl[0]))
        return out

    @staticmethod
    def _score(conds, frames, x: np.ndarray) -> np.ndarray:
        total = np.zeros(x.shape[0])
        for cond, (tl, rl) in zip(conds, frames):
            if not cond.empty:
                total += cond._log_density(_motions_in_frame(x, tl, rl))
        return total

    def log_score(
        self,
        motions: np.ndarray,
        ys: Sequence[np.ndarray],
        offsets: Sequence[np.ndarray],
        *,
        d_max: float | Sequence[float] = DEFAULT_D_MAX,
        fallback: str = "nearest",
        k_nearest: int = DEFAULT_K_NEAREST,
        max_samples: int | None = DEFAULT_MAX_SAMPLES,
    ) -> np.ndarray:
        """Product-of-experts log score of motions, ``sum_e log p_e(z_e(x) | y_e)``.

        Experts whose conditional is empty are left out of the sum (they abstain).

        Args:
            motions: (S, 6) hypotheses in the common frame.
            ys: E conditioning vectors.
            offsets: E poses (7,) ``L_e`` of the experts' frames in the common frame.
            d_max, fallback, k_nearest, max_samples: as in :meth:`conditionals`.

        Returns:
            (S,) log scores.

        Raises:
            ValueError: bad arguments.
        """
        x = _as_matrix(motions, 6, "motions")
        frames = self._frames(offsets, len(self.experts))
        conds = self.conditionals(ys, d_max=d_max, fallback=fallback, k_nearest=k_nearest,
                                  max_samples=max_samples)
        return self._score(conds, frames, x)

    def predict(
        self,
        ys: Sequence[np.ndarray],
        offsets: Sequence[np.ndarray],
        *,
        seed: int | np.random.Generator | None,
        popsize: int = 90,
        max_generations: int = 100,
        tol: float = DEFAULT_TOL,
        n_modes: int = 1,
        d_max: float | Sequence[float] = DEFAULT_D_MAX,
        fallback: str = "nearest",
        k_nearest: int = DEFAULT_K_NEAREST,
        max_samples: int | None = DEFAULT_MAX_SAMPLES,
        strategy: str = "rand1bin",
        mutation: float | tuple[float, float] = (0.5, 1.0),
        recombination: float = 0.7,
    ) -> ReferencePrediction:
        """Predict the motion maximising the product of the experts' conditionals.

        Seeds: ``popsize`` draws split evenly over the non-empty experts, each drawn from the
        expert's conditional and mapped back to the common frame, ``x = log(L_e exp(z_e) L_e^-1)``.
        Bounds: the seeds' per-dimension range widened by :data:`BOUNDS_MARGIN` times the largest
        motion bandwidth of that dimension over the experts. Then SciPy's differential evolution
        minimises ``-score`` with a vectorised objective, ``updating="deferred"``, ``tol=0`` and
        ``atol=tol`` (stop when the standard deviation of the population's scores is at most
        ``tol``), no polishing. Experts with an empty conditional abstain.

        Args:
            ys: E conditioning vectors, (K_e,) each.
            offsets: E poses (7,) ``L_e`` of the experts' frames in the common frame.
            seed: int seed or ``numpy.random.Generator`` (drives seeding and DE).
            popsize: total population size, >= 5.
            max_generations: generations at most, >= 1.
            tol: absolute tolerance on the spread of the population's log scores, >= 0.
            n_modes: number of distinct modes to return, >= 1.
            d_max, fallback, k_nearest, max_samples: as in :meth:`conditionals`.
            strategy: ``"rand1bin"`` or ``"best1bin"``.
            mutation: differential weight F, or ``(lo, hi)`` for dither.
            recombination: crossover probability CR in [0, 1].

        Returns:
            A :class:`ReferencePrediction`.

        Raises:
            ValueError: bad arguments.
            EmptyConditionalError: every expert's conditional is empty.
        """
        if int(popsize) != popsize or popsize < 5:
            raise ValueError(f"popsize: expected an integer >= 5, got {popsize}")
        if int(max_generations) != max_generations or max_generations < 1:
            raise ValueError(f"max_generations: expected an integer >= 1, got {max_generations}")
        if not (np.isfinite(tol) and tol >= 0):
            raise ValueError(f"tol: expected a finite value >= 0, got {tol}")
        if int(n_modes) != n_modes or n_modes < 1:
            raise ValueError(f"n_modes: expected an integer >= 1, got {n_modes}")
        if strategy not in ("rand1bin", "best1bin"):
            raise ValueError(f"strategy: expected 'rand1bin' or 'best1bin', got {strategy!r}")
        if not 0.0 <= recombination <= 1.0:
            raise ValueError(f"recombination: expected a value in [0, 1], got {recombination}")
        popsize = int(popsize)
        rng = _rng(seed)
        t0 = time.perf_counter()
        frames = self._frames(offsets, len(self.experts))
        conds = self.conditionals(ys, d_max=d_max, fallback=fallback, k_nearest=k_nearest,
                                  max_samples=max_samples)
        active = [e for e, c in enumerate(conds) if not c.empty]
        if not active:
            raise EmptyConditionalError("every expert's conditional is empty (no sample in d_max)")

        counts = np.full(len(active), popsize // len(active))
        counts[: popsize % len(active)] += 1
        seeds = []
        for e, n_e in zip(active, counts):
            z = conds[e].sample(int(n_e), rng)
            tl, rl = frames[e]
            # Back to the common frame: x = log(L exp(z) L^-1) = log(express(exp(z), L^-1)).
            rli = rl.inv()
            seeds.append(_motions_in_frame(z, -rli.apply(tl), rli))
        init = np.vstack(seeds)
        scale = np.max([conds[e].bandwidth for e in active], axis=0)
        lo = init.min(axis=0) - BOUNDS_MARGIN * scale
        hi = init.max(axis=0) + BOUNDS_MARGIN * scale
        init = np.clip(init, lo, hi)
        t1 = time.perf_counter()

        counter = [0]
        init_energy: list[np.ndarray] = []

        def objective(xt: np.ndarray) -> np.ndarray:
            x = np.ascontiguousarray(np.atleast_2d(xt.T))
            counter[0] += x.shape[0]
            energy = -self._score(conds, frames, x)
            if not init_energy:  # SciPy's first call scores the initial population.
                init_energy.append(energy.copy())
            return energy

        res = differential_evolution(
            objective,
            np.column_stack([lo, hi]),
            strategy=strategy,
            maxiter=int(max_generations),
            popsize=1,
            init=init,
            tol=0.0,
            atol=float(tol),
            mutation=mutation,
            recombination=recombination,
            rng=np.random.default_rng(rng.integers(2**63)),
            polish=False,
            updating="deferred",
            vectorized=True,
        )
        t2 = time.perf_counter()

        # Mode candidates: the final population and the seeds, canonical (|r| <= pi).
        pop = log(exp(np.vstack([res.population, init])))
        scores = -np.concatenate([np.asarray(res.population_energies, float), init_energy[0]])
        order = np.argsort(-scores, kind="stable")
        modes: list[int] = []
        for i in order:
            if len(modes) == n_modes:
                break
            sep = [np.linalg.norm((pop[i] - pop[j]) / scale) for j in modes]
            if all(s > MODE_SEPARATION for s in sep):
                modes.append(int(i))
        return ReferencePrediction(
            motion=pop[modes[0]].copy(),
            log_score=float(scores[modes[0]]),
            nfev=counter[0],
            nit=int(res.nit),
            modes=pop[modes].copy(),
            mode_scores=scores[modes].copy(),
            empty=np.array([c.empty or c.fallback_used for c in conds]),
            n_selected=np.array([c.n_samples for c in conds]),
            time_conditional=t1 - t0,
            time_optimise=t2 - t1,
            extra={"bounds": np.column_stack([lo, hi]), "init": init},
        )
