"""Poses and motions on SE(3) (thin wrappers over the Rust core).

Poses are ``(7,)`` or ``(N, 7)`` float64 ``[x, y, z, qw, qx, qy, qz]`` (MuJoCo order); motions
are ``(6,)`` or ``(N, 6)`` ``[tx, ty, tz, rx, ry, rz]`` (translation plus rotation vector,
``|r| <= pi``). Every function returns the rank it was given (``(7,)`` in, ``(7,)`` out);
binary functions broadcast a single row against ``N`` rows. Quaternions within
``QUAT_NORM_TOL`` of unit norm are normalised; others raise ``ValueError``.
"""

from __future__ import annotations

import numpy as np

from pushrs import _core

QUAT_NORM_TOL: float = _core.QUAT_NORM_TOL

__all__ = [
    "QUAT_NORM_TOL",
    "compose",
    "exp",
    "express",
    "inverse",
    "log",
    "relative",
    "transform_points",
]


def exp(v: np.ndarray) -> np.ndarray:
    """Motions ``(N, 6)`` -> poses ``(N, 7)`` with ``R = Rodrigues(r)`` and ``qw >= 0``."""
    return _core.se3_exp(v)


def log(p: np.ndarray) -> np.ndarray:
    """Poses ``(N, 7)`` -> motions ``(N, 6)``; ``q`` and ``-q`` give the same motion."""
    return _core.se3_log(p)


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Composition ``a b`` of poses ``(N, 7)``."""
    return _core.se3_compose(a, b)


def inverse(a: np.ndarray) -> np.ndarray:
    """Inverse ``a^-1`` of poses ``(N, 7)``."""
    return _core.se3_inverse(a)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 b``: the pose of ``b`` in frame ``a``, ``(N, 7)``."""
    return _core.se3_relative(a, b)


def express(m: np.ndarray, l: np.ndarray) -> np.ndarray:
    """Re-expresses motion poses ``m`` given in frame F in frame ``F l``: ``l^-1 m l``."""
    return _core.se3_express(m, l)


def transform_points(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Applies one pose ``(7,)`` to points ``(M, 3)``: ``R p + t``."""
    return _core.se3_transform_points(pose, pts)
