"""``follow``: the geometric guess that the object is pushed along by the finger, translating and
never turning (docs/predictor.md, Baselines)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pushrs import pushers, shapes
from pushrs.baselines.common import check_inputs, learning_trials, one_pusher
from pushrs.geometry import proximity_query
from pushrs.model.contact import push_out_pose

#: Penetration (m) that `FollowPredictor` leaves: below a micron, far below any error reported.
FOLLOW_TOLERANCE = 1e-6
#: Translations per step at most; a convex piece needs one, a corner between two pieces (the
#: polyflap's hinge) a few more, since each translation is the first-order one along the normal.
FOLLOW_MAX_ITERATIONS = 8
#: Below this horizontal length of the contact normal the finger presses (nearly) straight down
#: on the object: the table holds the object up and no horizontal translation removes it.
FOLLOW_MIN_HORIZONTAL = 1e-3
#: With ``sweep=True`` the finger moves from one pose to the next in sub-steps of at most this
#: fraction of its half-width (`follow_half_width`), so that it never sinks past its own centre
#: (a sphere's) or axis (a rod's) into the object, where the proximity query's contact normal,
#: taken from the object's closest point to that centre, turns over.
FOLLOW_SUBSTEP_FRACTION = 0.5


def follow_half_width(pusher: pushers.Pusher) -> float:
    """The pusher's half-width across a push (m): a sphere's or rod's radius, half a plate's
    thickness."""
    if pusher.kind == "plate":
        return 0.5 * pusher.params["thickness"]
    return float(pusher.radius)

class FollowPredictor:
    """"Follow the finger": the object is pushed along by the finger, translating, never turning.

    At each step t -> t+1, with the object at its pose P_t and the finger at its next pose
    A_{t+1}: if the finger would penetrate the object (signed distance d < 0, from the proximity
    query the predictor uses), the object is translated horizontally by the smallest amount that
    removes the penetration, -d / |n_h|^2 * n_h, where n_h is the horizontal part of the contact
    normal n (object -> finger); this is repeated (at most `FOLLOW_MAX_ITERATIONS` times) until
    d >= -`FOLLOW_TOLERANCE`. Otherwise P_{t+1} = P_t. The orientation and height never change:
    the table holds the object, and the guess has no notion of torque.

    With ``sweep=True`` (the default) the finger goes from A_t to A_{t+1} in equal sub-steps of
    at most `FOLLOW_SUBSTEP_FRACTION` times its half-width (`follow_half_width`; positions
    linear, orientations slerped), the object pushed out at each, so that a thin pusher moving
    further than its radius in one sample (a 5 mm rod at 1.2 cm per 0.1 s) pushes the object
    along instead of jumping through it. ``sweep=False`` is the one-step rule above.

    Args:
        sweep: sub-step the finger's motion between samples (see above).

    Attributes:
        pusher: the learning trials' pusher, from `fit` (None before); `finger_radius` is a
            sphere's radius.
        n_samples: learning samples seen by `fit` (it learns nothing from them).
    """

    def __init__(self, *, sweep: bool = True) -> None:
        if not isinstance(sweep, bool):
            raise TypeError(f"sweep: expected True or False, got {sweep!r}")
        self.sweep = sweep
        self.pusher: pushers.Pusher | None = None
        self.n_samples = 0

    def __setstate__(self, state: dict[str, Any]) -> None:
        # A pickle without a sweep takes one step per sample.
        self.__dict__.update({"sweep": False, **state})

    @property
    def finger_radius(self) -> float | None:
        """The sphere pusher's radius (None before `fit`, or for a rod or plate)."""
        return None if self.pusher is None else self.pusher.radius

    def fit(self, dataset) -> FollowPredictor:
        """Record the finger geometry of ``dataset`` (a `pushrs.Dataset` or trials); returns self.

        Raises:
            ValueError: if ``dataset`` is empty or mixes finger radii.
        """
        trials = learning_trials(dataset)
        self.pusher = one_pusher(trials)
        self.n_samples = sum(t.n_steps - 1 for t in trials)
        return self

    def predict_trajectory(self, shape, initial_object_pose, finger_pose, *, seed=None,
                           ) -> np.ndarray:
        """Object poses (T, 7) along ``finger_pose`` (T, 7); row 0 is ``initial_object_pose``.

        ``seed`` is accepted for the common interface; the prediction is deterministic.

        Raises:
            RuntimeError: if not fitted.
            ValueError: on malformed poses.
        """
        if self.pusher is None:
            raise RuntimeError("FollowPredictor is not fitted: call fit(dataset) first")
        shape = shapes.as_shape(shape)
        b, fingers = check_inputs(initial_object_pose, finger_pose)
        query = proximity_query(shape, self.pusher)
        poses = np.empty((len(fingers), 7))
        poses[0] = b
        pose = b.copy()
        step = FOLLOW_SUBSTEP_FRACTION * follow_half_width(self.pusher)
        for t in range(len(fingers) - 1):
            for a1 in _sweep(fingers[t], fingers[t + 1], step if self.sweep else np.inf):
                _push_out(query, a1, pose)
            poses[t + 1] = pose
        return poses


def _sweep(a0: np.ndarray, a1: np.ndarray, step: float) -> np.ndarray:
    """(K, 7) finger poses from a0 (excluded) to a1 (included), at most ``step`` apart."""
    k = max(1, math.ceil(float(np.linalg.norm(a1[:3] - a0[:3])) / step))
    if k == 1:
        return a1[None]
    s = np.arange(1, k + 1) / k
    out = np.empty((k, 7))
    out[:, :3] = a0[:3] + s[:, None] * (a1[:3] - a0[:3])
    q0 = a0[3:] / np.linalg.norm(a0[3:])
    q1 = a1[3:] / np.linalg.norm(a1[3:])
    if q0 @ q1 < 0:
        q1 = -q1
    angle = math.acos(min(1.0, float(q0 @ q1)))
    if angle < 1e-9:
        out[:, 3:] = q1
    else:
        out[:, 3:] = (np.sin((1 - s) * angle)[:, None] * q0
                      + np.sin(s * angle)[:, None] * q1) / math.sin(angle)
    out[-1] = a1
    return out


def _push_out(query, finger: np.ndarray, pose: np.ndarray) -> None:
    """Translate ``pose`` (in place) horizontally out of the finger at ``finger`` (7,): the
    predictor's push-out with ``follow``'s tolerance, iterations and threshold."""
    push_out_pose(query, finger, pose, 0.0, FOLLOW_TOLERANCE, FOLLOW_MAX_ITERATIONS,
                  FOLLOW_MIN_HORIZONTAL)
