"""The model file: one current version written, every older one read (docs/data-format.md).

One uncompressed ``.npz`` archive, written atomically: ``meta`` (UTF-8 JSON: the format, the
config, the pusher, the learned scalars, the bandwidths, the symmetries of a heading model) and
the experts' ``global_samples`` and ``local_samples``. Files of older versions are read through
:func:`pushrs.model.legacy.legacy_config`.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from pushrs import features, pushers
from pushrs._core import KernelDensity, __version__
from pushrs._io import atomic_savez
from pushrs._load import Archive, check_format
from pushrs.errors import ModelFormatError
from pushrs.geometry import as_pusher
from pushrs.model.config import make_config
from pushrs.model.legacy import RetiredSetting, legacy_config
from pushrs.model.state import ModelState

MODEL_FORMAT = "pushrs-model"
MODEL_FORMAT_VERSION = 6
"""The version :func:`write` writes; :func:`read` reads versions 1 to this (docs/data-format.md
has the versions' differences)."""


def write(path, config, state: ModelState) -> None:
    """Write a fitted model's ``config`` (a :class:`pushrs.model.config.PredictorConfig`) and
    learned ``state`` to ``path`` (atomic)."""
    pusher = state.pusher
    meta = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "pushrs_version": __version__,
        "config": dataclasses.asdict(config),
        "finger_radius": pusher.radius if pusher.kind == "sphere" else None,
        "pusher": pusher.to_dict(),
        "rest_distance": state.rest_distance,
        "contact_depth": state.contact_depth,
        "training_shapes": state.training_shapes,
        "global_bandwidth": np.asarray(state.global_expert.bandwidth).tolist(),
        "local_bandwidth": np.asarray(state.local_expert.bandwidth).tolist(),
    }
    if state.symmetries is not None:
        meta["symmetries"] = np.asarray(state.symmetries).tolist()
    atomic_savez(
        path,
        meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
        global_samples=np.asarray(state.global_expert.samples),
        local_samples=np.asarray(state.local_expert.samples),
    )


def read(path):
    """The ``(config, state)`` of the model file at ``path``.

    The file is read under the checks of :class:`pushrs._load.Archive` (a regular file only,
    every array's size and shape checked before it is read); the config is validated as the
    predictor's constructor does, and both experts must hold the same number of samples of the
    widths their bandwidths and the representation give.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ModelFormatError: (a ``PushrsError`` and a ``ValueError``) naming the file, if it is not
            a regular file or not a pushrs model, is damaged or inconsistent, holds an invalid
            config or one of a retired setting, or comes from a newer format.
    """
    with Archive(path, ModelFormatError, "pushrs model file") as ar:
        meta = ar.json("meta")
        version = check_format(ar, meta, MODEL_FORMAT, MODEL_FORMAT_VERSION, __version__)
        config = meta.get("config")
        if not isinstance(config, dict):
            ar.damaged("metadata 'config' is not an object")
        if version < MODEL_FORMAT_VERSION:
            try:
                config = legacy_config(config)
            except RetiredSetting as exc:
                raise ModelFormatError(f"{ar.path!r} was written with {exc}; refit") from None
        try:
            cfg = make_config(config)
        except (TypeError, ValueError) as exc:
            raise ModelFormatError(f"{ar.path!r} holds an invalid config: {exc}") from exc
        bws = []
        for name in ("global_bandwidth", "local_bandwidth"):
            bw = meta.get(name)
            if not (isinstance(bw, list) and bw and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in bw)):
                ar.damaged(f"metadata {name!r} is not a list of numbers")
            bws.append(np.asarray(bw, dtype=np.float64))
        if "pusher" in meta:
            try:
                pusher = pushers.from_dict(meta["pusher"])
            except (TypeError, ValueError) as exc:
                ar.damaged(f"metadata 'pusher' is invalid: {exc}")
        else:  # format version 1: a sphere of finger_radius
            radius = meta.get("finger_radius")
            if not (isinstance(radius, (int, float)) and not isinstance(radius, bool)
                    and np.isfinite(radius) and radius > 0):
                ar.damaged(f"metadata 'finger_radius' is {radius!r}, expected a positive "
                           "number")
            pusher = as_pusher(float(radius))
        dims = (features.global_cond_dim(cfg.representation, pusher)
                + features.MOTION_DIM, features.LOCAL_COND_DIM + features.MOTION_DIM)
        for name, bw, dim in zip(("global_bandwidth", "local_bandwidth"), bws, dims):
            if len(bw) != dim:
                ar.damaged(f"{name} has {len(bw)} values, expected "
                           f"{dim} for representation {cfg.representation!r}")
        g = ar.array("global_samples", "<f8", (None, dims[0]))
        lo = ar.array("local_samples", "<f8", (len(g), dims[1]))
        scalars = {}
        for name, default in (("rest_distance", None), ("contact_depth", 0.0)):
            v = meta.get(name, default)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
            if not ok or v < 0:
                ar.damaged(f"metadata {name!r} is {v!r}, expected a non-negative number")
            scalars[name] = float(v)
        symmetries = None
        if cfg.representation == "heading":
            symmetries = _read_symmetries(ar, meta.get("symmetries"))
        shapes_seen = meta.get("training_shapes")
        if not isinstance(shapes_seen, list) or not all(
                isinstance(d, dict) for d in shapes_seen):
            ar.damaged("metadata 'training_shapes' is not a list of objects")
    if len(g) == 0:
        raise ModelFormatError(f"{ar.path!r} is a damaged pushrs model file: no samples")
    try:
        experts = (KernelDensity(g, bandwidth=bws[0]), KernelDensity(lo, bandwidth=bws[1]))
    except ValueError as exc:
        raise ModelFormatError(f"{ar.path!r} is a damaged pushrs model file: {exc}") from exc
    return cfg, ModelState(*experts, pusher, rest_distance=scalars["rest_distance"],
                           contact_depth=scalars["contact_depth"], training_shapes=shapes_seen,
                           symmetries=symmetries)


def _read_symmetries(ar, value) -> np.ndarray:
    """A heading model's metadata ``symmetries``: (G, 3, 3) rotation matrices, the identity
    first."""
    try:
        g = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        g = None
    if g is None or g.ndim != 3 or g.shape[1:] != (3, 3) or len(g) == 0 \
            or not np.all(np.isfinite(g)):
        ar.damaged(f"metadata 'symmetries' is {str(value)[:60]!r}, expected a list of 3 x 3 "
                   "rotation matrices")
    eye = np.eye(3)
    if not (np.allclose(g @ np.transpose(g, (0, 2, 1)), eye, atol=1e-9)
            and np.allclose(np.linalg.det(g), 1.0, atol=1e-9) and np.allclose(g[0], eye)):
        ar.damaged("metadata 'symmetries' are not rotation matrices with the identity first")
    return g
