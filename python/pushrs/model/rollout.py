"""Rollouts: steps chained along a finger's path, one trial or many side by side.

Two backends give the same steps. ``"core"`` runs a whole rollout in the Rust core
(``_core.rollouts``, the ``rollout`` crate) where it applies: ``method="poe"`` with the
``"rescore"`` contact rule, a sphere pusher and an object made of boxes (the box and polyflap
presets and their resized variants); every step is the Python loop's, operation for operation,
except the closest points, a closed form there instead of MuJoCo's ``mj_geomDistance``, equal to
rounding (docs/core.md, "Rollouts"). ``"python"`` runs the step loop of
:mod:`pushrs.model.step` everywhere: the reference that ``tests/test_rollout_golden.py`` pins bit
for bit, and the only backend for other shapes and pushers.
"""

from __future__ import annotations

import numpy as np

from pushrs import _core, features
from pushrs.model import contact, step
from pushrs.model.config import (
    CONTACT_MAX_ITERATIONS,
    CONTACT_MIN_HORIZONTAL,
    CONTACT_TOLERANCE,
    REST_DISTANCE_MARGIN,
    REST_ROTATION,
    REST_TRANSLATION,
)

BACKENDS = ("core", "python")
"""Values of the rollouts' ``backend``: ``"core"`` (default; the core where it applies, else the
Python loop) or ``"python"`` (the Python loop everywhere)."""


def check_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    return backend


def trial_seeds(seed: int, n: int) -> list[int]:
    """The per-trial seeds of :meth:`pushrs.model.PushPredictor.predict_trajectories` for a batch
    seed: ``SeedSequence(seed).generate_state(n, uint64) >> 1`` (63-bit ints)."""
    state = np.random.SeedSequence(int(seed)).generate_state(n, np.uint64) >> np.uint64(1)
    return [int(v) for v in state]


def step_seeds(seeds, t_len: int) -> np.ndarray:
    """(K, T) the seeds of every step of K trials of T poses, from their trial seeds."""
    k = len(seeds)
    states = [np.random.SeedSequence(int(s)).generate_state(t_len, np.uint64) for s in seeds]
    return np.array(states, dtype=np.uint64).reshape(k, t_len) >> np.uint64(1)


def core_pieces(cfg, state, shape, backend: str = "core") -> np.ndarray | None:
    """The (P, 15) boxes of ``shape`` when its rollouts can run whole in the core, else None."""
    if not (backend == "core" and cfg.method == "poe" and cfg.contact_constraint == "rescore"
            and state.pusher.kind == "sphere"):
        return None
    return shape.box_pieces()


def core_rollouts(cfg, state, product, pieces, init, fingers, seeds, threads):
    """The poses (K, T, 7) of K rollouts from ``_core.rollouts``: every step as
    :func:`pushrs.model.step.predict` takes it (the same settings, d_max and modes)."""
    kg = state.global_cond_dim
    d_max = [cfg.d_max * float(kg), cfg.d_max * float(features.LOCAL_COND_DIM)]
    config = _core.RolloutConfig(
        cond=step.cond_options(cfg, d_max),
        search=step.search_of(cfg), n_modes=max(cfg.n_modes, cfg.candidate_modes),
        representation=cfg.representation, rest_shortcut=bool(cfg.rest_shortcut),
        rest_threshold=state.rest_distance + REST_DISTANCE_MARGIN,
        rest_translation=REST_TRANSLATION, rest_rotation=float(REST_ROTATION),
        contact_depth=float(state.contact_depth), contact_tolerance=CONTACT_TOLERANCE,
        contact_max_iterations=CONTACT_MAX_ITERATIONS,
        contact_min_horizontal=CONTACT_MIN_HORIZONTAL)
    return _core.rollouts(product, pieces, float(state.pusher.radius), init, fingers,
                          [[int(v) for v in row] for row in seeds], config, threads=threads,
                          symmetries=state.symmetries)


def python_rollout(cfg, state, product, query, b, fingers, seeds):
    """One rollout in the Python step loop: ``(poses (T, 7), steps)``."""
    poses = np.empty((len(fingers), 7))
    poses[0] = b
    steps = []
    at_rest = True
    prox = None
    for t in range(len(fingers) - 1):
        st, prox = step.predict(cfg, state, product, query, poses[t], fingers[t], fingers[t + 1],
                                seeds[t], at_rest, prox)
        poses[t + 1] = st.object_pose
        at_rest = step.motion_at_rest(st.motion)
        steps.append(st)
    return poses, steps


def python_rollouts(cfg, state, product, query, init, fing, seeds, threads):
    """K rollouts in the Python step loop, the steps of all trials at one time predicted in one
    parallel batch (``ProductOfExperts.condition_batch`` and ``search_batch``) and their proximity
    queries in one call.

    With more than one thread the trials form two groups, and one group's batch runs
    (``search_batch_start``, no GIL) while the other group's steps are finished and its next
    steps planned: the Python work of a step overlaps the product's. Each trial's steps are its
    own, so the poses are those of one group (and of one trial at a time). One thread keeps
    everything on the calling thread, one group.

    Args:
        init: (K, 7) initial object poses; fing: (K, T, 7) finger poses; seeds: (K, T) step
            seeds; product: the product of experts (None for the methods without one).

    Returns:
        (K, T, 7) poses.
    """
    k, t_len = fing.shape[:2]
    poses = np.empty((k, t_len, 7))
    poses[:, 0] = init
    at_rest = np.ones(k, dtype=bool)
    known = [None] * k  # each trial's proximity for its next step, when already queried

    def plan(idx, t):
        """The steps ``t`` of the trials ``idx``: their plans and which need the product."""
        prox = contact.gather_proximity(query, fing[idx, t], poses[idx, t],
                                        [known[i] for i in idx])
        for i in idx:
            known[i] = None
        batch = features.step_inputs_batch(fing[idx, t], fing[idx, t + 1], poses[idx, t],
                                           prox, cfg.representation, state.pusher,
                                           state.symmetries)
        plans = [step.plan(cfg, state, poses[i, t], fing[i, t], fing[i, t + 1], bool(at_rest[i]),
                           prox, r, batch[r]) for r, i in enumerate(idx)]
        return plans, [r for r, p in enumerate(plans) if isinstance(p, step.Pending)]

    def start(idx, t, plans, pending, background):
        """The product's batch of the pending steps: their conditioned steps (``Step``s, held
        for the contact rule's scores) and a thunk that gives their Predictions (of a started
        PendingBatch when ``background``)."""
        if not pending:
            return [], list
        first = plans[pending[0]]
        ys = [np.array([plans[r].ys[e] for r in pending]) for e in range(len(first.ys))]
        offsets = np.array([plans[r].offsets for r in pending])
        steps = product.condition_batch(ys, offsets, step.cond_options(cfg, first.d_max),
                                        threads=threads)
        kw = {"seeds": [int(seeds[idx[r], t]) for r in pending], "n_modes": first.n_modes,
              "threads": threads}
        if background:
            return steps, product.search_batch_start(steps, step.search_of(cfg), **kw).wait
        return steps, lambda: product.search_batch(steps, step.search_of(cfg), **kw)

    def finish(idx, t, plans, pending, conditioned, results):
        """The steps ``t`` of the trials ``idx`` from the product's results."""
        for r, c, res in zip(pending, conditioned, results):
            plans[r], known[idx[r]] = step.finish(cfg, state, query, plans[r], c, res)
        for r, i in enumerate(idx):
            poses[i, t + 1] = plans[r].object_pose
            at_rest[i] = step.motion_at_rest(plans[r].motion)

    two = threads != 1 and k > 1
    groups = [np.arange(0, k, 2), np.arange(1, k, 2)] if two else [np.arange(k)]
    n_steps = t_len - 1
    if n_steps == 0:
        return poses
    plans = [plan(groups[0], 0)] + ([plan(groups[1], 0)] if two else [])
    jobs = [start(groups[0], 0, *plans[0], two), None]
    for t in range(n_steps):
        for g, idx in enumerate(groups):
            conditioned, results = jobs[g][0], jobs[g][1]()
            # Start the other group's next batch before finishing this one.
            h, th = (1, t) if g == 0 else (0, t + 1)
            if two and th < n_steps:
                jobs[h] = start(groups[h], th, *plans[h], True)
            finish(idx, t, *plans[g], conditioned, results)
            if t + 1 < n_steps:
                plans[g] = plan(idx, t + 1)
                if not two:
                    jobs[g] = start(idx, t + 1, *plans[g], False)
    return poses
