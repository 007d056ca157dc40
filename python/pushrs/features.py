"""Joint feature vectors of the two experts (Kopicki et al., Section IV, eqs. 6 and 7).

Every quantity is a rigid transform written as a 6-vector ``[tx, ty, tz, rx, ry, rz]``
(translation in metres, rotation vector in radians; see :mod:`pushrs.se3`). With finger pose
``A_t``, object pose ``B_t`` (world frame), contact frames ``A^p_t``, ``B^p_t`` (world frame, see
``docs/frames.md``) and the finger's world motion ``M_A = A_{t+1} A_t^-1``:

Global expert, joint vector of 24 numbers ``[y (18), z (6)]``:

=========  ==========================================  ==================================
columns    quantity                                    frame
=========  ==========================================  ==================================
0-5        ``T^{A_t,B_t}``: pose of the finger          object frame ``B_t`` (``B_t^-1 A_t``)
6-11       ``T^{B_t,O}``: pose of the object            world ``O`` (``B_t``)
12-17      ``T^{A_t,A_t+1}``: finger motion             object frame (``B_t^-1 M_A B_t``)
18-23      ``T^{B_t,B_t+1}``: object motion             object frame (``B_t^-1 B_{t+1}``)
=========  ==========================================  ==================================

Local expert, joint vector of 18 numbers ``[y (12), z (6)]``:

=========  ==========================================  ==================================
columns    quantity                                    frame
=========  ==========================================  ==================================
0-5        ``T^{A^p_t,B^p_t}``: pose of ``B^p_t``       finger contact frame ``A^p_t``
6-11       ``T^{A_t,A_t+1}``: finger motion             object contact frame ``B^p_t``
12-17      ``T^{B_t,B_t+1}``: object motion             object contact frame ``B^p_t``
=========  ==========================================  ==================================

The product of experts searches over the object's motion in the object frame ``x = B_t^-1 B_{t+1}``
(the global expert's own frame in ``"paper"`` and ``"gravity"``, offset identity); the local
expert sees it through the offset ``L = B_t^-1 B^p_t``, because
``(B^p_t)^-1 (B_t x B_t^-1) B^p_t = L^-1 x L``, and the ``"heading"`` global expert through
:func:`global_offset`.

The ``"gravity"`` representation (an improvement over the paper, see ``docs/predictor.md``)
replaces the object's world pose ``T^{B_t,O}``, whose horizontal position and yaw carry no
information on a uniform table and whose rotation vector wraps at pi, by the object's height and
the world's up direction in the object frame (4 numbers), and drops the finger's orientation from
``T^{A_t,B_t}`` and the rotation from its motion (a sphere tip has no orientation that matters; the
arm's wrist turns it in ways unrelated to the push): 3 + 4 + 3 = 10 conditioning numbers.

The ``"heading"`` representation (the default; docs/predictor.md, "The heading
representation") keeps what ``"gravity"`` sees but describes it in the object's *canonical
heading frame*. First the object frame becomes ``B' = B_t Σ``, ``Σ`` one of the shape's rotation
symmetries (:meth:`pushrs.shapes.Shape.symmetries`; :func:`canonical_symmetry` picks it from the
face the object rests on, then the finger's side), so that states which differ by a symmetry of
the shape (a box on its +y or its -y face) get one description and their samples pool. Then
``G_t = B' S(u')`` (:func:`heading_swing`) turns ``B'`` so that its z axis is world up. Its 13
conditioning numbers are the finger's position in ``G_t``, the object's height, world up ``u'``
in ``B'``, the finger's translation in ``G_t`` and the finger's position in ``B'``; the global
expert scores the object's motion in ``G_t`` (offset ``Σ S(u')``, :func:`heading_offset`), where a
turn about the vertical is a rotation about z whichever face the object rests on. In the object
frame it is not: the box resting on +y or -y turns about +y or -y, and a global expert that mixes
the two (as likelihood cross-validated bandwidths did) predicts no turn.

Pushers other than a sphere (:mod:`pushrs.pushers`): the ``"gravity"`` representation appends,
for each axis in ``Pusher.feature_axes``, that axis of the pusher frame ``A_t`` expressed in the
object frame (3 numbers each): for a plate its face normal (13 numbers), which carries the
plate's yaw relative to the object. A vertical rod adds nothing (its axis is world down, already
there as world up, and its spin about that axis changes nothing it touches), and neither does a
sphere, whose vectors are those of the representation without pusher axes. ``"heading"`` appends
the same axes in ``G_t``. The ``"paper"`` representation already holds the finger's full
orientation in ``T^{A_t,B_t}``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pushrs import _core, se3
from pushrs.geometry import quat_to_mat
from pushrs.rotations import mat_to_quat

MOTION_DIM = 6
"""Length of a motion 6-vector: the part of each joint vector the experts predict."""

REPRESENTATIONS = ("paper", "gravity", "heading")

SWING_POLE = 1e-9
"""Below this ``1 + u_z`` world up ``u`` is (nearly) the object's ``-z``, where the smallest
rotation from ``e_z`` is not unique: :func:`heading_swing` then turns half a turn about x."""

HEADING_DIM = 13
"""Conditioning numbers of the ``"heading"`` representation before the pusher's axes."""

CANON_UP = np.array([0.5997301821134201, 0.7496627276417751, 0.27987408498626276])
CANON_FINGER = np.array([0.8004403633330706, 0.5002752270831691, 0.3301816498748916])
CANON_TIE = 0.25
""":func:`canonical_symmetry`'s generic directions (unit vectors on no symmetry axis or mirror
plane of a box) and tie width."""

_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


@dataclass(frozen=True)
class ExpertInputs:
    """Conditioning vectors and frame offsets for one prediction step.

    Attributes:
        global_y: (K_g,) conditioning vector of the global expert.
        local_y: (12,) conditioning vector of the local expert.
        global_offset: (7,) pose mapping the object-frame motion into the global expert's frame
            (identity).
        local_offset: (7,) pose of the object contact frame in the object frame, ``B_t^-1 B^p_t``.
    """

    global_y: np.ndarray
    local_y: np.ndarray
    global_offset: np.ndarray
    local_offset: np.ndarray


def global_cond_dim(representation: str = "paper", pusher=None) -> int:
    """Number of conditioning numbers of the global expert for a representation and pusher
    (default: a sphere)."""
    _check_representation(representation)
    if representation == "paper":
        return 18
    base = HEADING_DIM if representation == "heading" else 10
    return base + 3 * len(pusher.feature_axes if pusher is not None else ())


def heading_swing(up_in_object: np.ndarray) -> np.ndarray:
    """(T, 4) ``[w, x, y, z]`` of the smallest rotation ``S(u)`` taking ``e_z`` to each row of
    ``up_in_object`` (world up in the object frame, normalised here): ``(1 + u_z, -u_y, u_x, 0)``
    normalised; half a turn about x where ``1 + u_z < SWING_POLE`` (the object upside down on
    its own z axis)."""
    u = np.atleast_2d(np.asarray(up_in_object, dtype=np.float64))
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    w = 1.0 + u[:, 2]
    q = np.stack([w, -u[:, 1], u[:, 0], np.zeros(len(u))], axis=1)
    pole = ~(w >= SWING_POLE)
    q[pole] = [0.0, 1.0, 0.0, 0.0]
    q /= np.sqrt(q[:, 0] ** 2 + q[:, 1] ** 2 + q[:, 2] ** 2)[:, None]
    return q


def canonical_symmetry(symmetries, up_in_object: np.ndarray,
                       finger_in_object: np.ndarray) -> np.ndarray:
    """(T, 3, 3) the symmetry ``Σ`` that describes each state in the ``"heading"`` representation.

    ``symmetries`` (G, 3, 3) are rotations of the object frame that map the shape onto itself
    (:meth:`pushrs.shapes.Shape.symmetries`); None is the identity only. A state (world up ``u``
    and the finger's position ``f`` in the object frame) is described in ``B' = B Σ``, where it
    reads ``Σ^T u``, ``Σ^T f``. Of the ``Σ`` whose ``CANON_UP . Σ^T u`` is within
    :data:`CANON_TIE` of the largest (which face the object rests on, told apart first), the one
    with the largest ``CANON_FINGER . Σ^T f`` (which side the finger is on), the first of equals.
    States that differ by a symmetry of the shape so get one description, and their learning
    samples pool."""
    u = np.atleast_2d(np.asarray(up_in_object, dtype=np.float64))
    if symmetries is None:
        return np.broadcast_to(np.eye(3), (len(u), 3, 3)).copy()
    g = np.asarray(symmetries, dtype=np.float64)
    f = np.atleast_2d(np.asarray(finger_in_object, dtype=np.float64))
    # CANON . Σ^T v = (Σ CANON) . v, summed in the core's order.
    cu, cf = g @ CANON_UP, g @ CANON_FINGER  # (G, 3)
    up = u[:, None, 0] * cu[None, :, 0] + u[:, None, 1] * cu[None, :, 1] \
        + u[:, None, 2] * cu[None, :, 2]
    side = f[:, None, 0] * cf[None, :, 0] + f[:, None, 1] * cf[None, :, 1] \
        + f[:, None, 2] * cf[None, :, 2]
    tied = up >= up.max(axis=1, keepdims=True) - CANON_TIE
    return g[np.argmax(np.where(tied, side, -np.inf), axis=1)]


def _heading_frames(finger_pose, object_pose, symmetries):
    """``(R_B, Σ, u' = Σ^T u, R_S = S(u'), f = R_B^T (a - b))`` of each row."""
    a, b = _rows(finger_pose), _rows(object_pose)
    rb = quat_to_mat(b[:, 3:])
    f = np.einsum("nji,nj->ni", rb, a[:, :3] - b[:, :3])
    sigma = canonical_symmetry(symmetries, rb[:, 2, :], f)
    up = np.einsum("nji,nj->ni", sigma, rb[:, 2, :])
    return rb, sigma, up, quat_to_mat(heading_swing(up)), f


def heading_offset(object_pose: np.ndarray, finger_pose: np.ndarray,
                   symmetries=None) -> np.ndarray:
    """(T, 7) the heading frame ``G_t = B_t Σ S(u')`` in the object frame, ``Σ S(u')`` (no
    translation): the global expert's frame in the ``"heading"`` representation."""
    _, sigma, _, rs, _ = _heading_frames(finger_pose, object_pose, symmetries)
    out = np.zeros((len(sigma), 7))
    out[:, 3:] = mat_to_quat(sigma @ rs)
    return out


def global_offset(object_pose: np.ndarray, representation: str, finger_pose=None,
                  symmetries=None) -> np.ndarray:
    """(T, 7) the global expert's frame in the object frame: the identity, or
    :func:`heading_offset` for ``"heading"``."""
    b = _rows(object_pose)
    if representation == "heading":
        return heading_offset(b, finger_pose, symmetries)
    return np.tile(_IDENTITY, (len(b), 1))


LOCAL_COND_DIM = 12
"""Number of conditioning numbers of the local expert."""


def _check_representation(representation: str) -> None:
    if representation not in REPRESENTATIONS:
        raise ValueError(
            f"representation: expected one of {REPRESENTATIONS}, got {representation!r}"
        )


def _rows(pose: np.ndarray) -> np.ndarray:
    return np.atleast_2d(np.asarray(pose, dtype=np.float64))


def global_condition(
    finger_pose: np.ndarray,
    next_finger_pose: np.ndarray,
    object_pose: np.ndarray,
    representation: str = "paper",
    pusher=None,
    symmetries=None,
) -> np.ndarray:
    """Conditioning vectors of the global expert.

    Args:
        finger_pose: (T, 7) finger poses ``A_t``.
        next_finger_pose: (T, 7) finger poses ``A_{t+1}``.
        object_pose: (T, 7) object poses ``B_t``.
        representation: ``"paper"`` (18 numbers), ``"gravity"`` (10 numbers) or ``"heading"``
            (13), the last two plus 3 per axis of ``pusher.feature_axes``.
        pusher: the :class:`pushrs.pushers.Pusher` (default: a sphere).
        symmetries: the object's rotation symmetries for ``"heading"`` (see
            :func:`canonical_symmetry`; None: the identity only).

    Returns:
        (T, K_g) conditioning vectors, K_g = :func:`global_cond_dim`.
    """
    _check_representation(representation)
    a, a1, b = _rows(finger_pose), _rows(next_finger_pose), _rows(object_pose)
    finger_in_object = se3.log(se3.relative(b, a))
    finger_motion = se3.log(se3.express(se3.compose(a1, se3.inverse(a)), b))
    if representation == "paper":
        return np.hstack([finger_in_object, se3.log(b), finger_motion])
    if representation == "heading":
        rb, sigma, up, rs, f = _heading_frames(a, b, symmetries)
        rg = rb @ sigma @ rs
        def to_g(v):  # R_G^T v
            return np.einsum("nji,nj->ni", rg, v)

        cols = [to_g(a[:, :3] - b[:, :3]), b[:, 2:3], up, to_g(a1[:, :3] - a[:, :3]),
                np.einsum("nji,nj->ni", sigma, f)]
        ra = quat_to_mat(a[:, 3:])
        cols += [to_g(ra[:, :, k]) for k in (pusher.feature_axes if pusher is not None else ())]
        return np.hstack(cols)
    # World up (0, 0, 1) in the object frame is the third row of R_B.
    up_in_object = quat_to_mat(b[:, 3:])[:, 2, :]
    cols = [finger_in_object[:, :3], b[:, 2:3], up_in_object, finger_motion[:, :3]]
    axes = pusher.feature_axes if pusher is not None else ()
    if axes:  # the pusher's axes in the object frame: columns of R_B^T R_A
        rot = quat_to_mat(se3.relative(b, a)[:, 3:])
        cols += [rot[:, :, k] for k in axes]
    return np.hstack(cols)


def local_condition(
    finger_pose: np.ndarray,
    next_finger_pose: np.ndarray,
    finger_contact: np.ndarray,
    object_contact: np.ndarray,
) -> np.ndarray:
    """Conditioning vectors of the local expert.

    Args:
        finger_pose: (T, 7) finger poses ``A_t``.
        next_finger_pose: (T, 7) finger poses ``A_{t+1}``.
        finger_contact: (T, 7) finger contact frames ``A^p_t`` (world).
        object_contact: (T, 7) object contact frames ``B^p_t`` (world).

    Returns:
        (T, 12) conditioning vectors.
    """
    a, a1 = _rows(finger_pose), _rows(next_finger_pose)
    ap, bp = _rows(finger_contact), _rows(object_contact)
    contact = se3.log(se3.relative(ap, bp))
    finger_motion = se3.log(se3.express(se3.compose(a1, se3.inverse(a)), bp))
    return np.hstack([contact, finger_motion])


def local_offset(object_pose: np.ndarray, object_contact: np.ndarray) -> np.ndarray:
    """Pose of the object contact frame in the object frame, ``B_t^-1 B^p_t``: (T, 7)."""
    return se3.relative(_rows(object_pose), _rows(object_contact))


def object_motion(object_pose: np.ndarray, next_object_pose: np.ndarray) -> np.ndarray:
    """The object's motion in its own frame, ``log(B_t^-1 B_{t+1})``: (T, 6)."""
    return se3.log(se3.relative(_rows(object_pose), _rows(next_object_pose)))


def trial_features(trial, representation: str = "paper",
                   symmetries=None) -> tuple[np.ndarray, np.ndarray]:
    """Joint learning samples of one trial, one per step ``t -> t+1``.

    Args:
        trial: a :class:`pushrs.Trial` with T poses.
        representation: the global expert's representation.

    Returns:
        ``(global_samples (T-1, K_g + 6), local_samples (T-1, 18))``.
    """
    a, b = trial.finger_pose, trial.object_pose
    ap, bp = trial.finger_contact_frame, trial.object_contact_frame
    x = object_motion(b[:-1], b[1:])
    gy = global_condition(a[:-1], a[1:], b[:-1], representation, getattr(trial, "pusher", None),
                          symmetries)
    ly = local_condition(a[:-1], a[1:], ap[:-1], bp[:-1])
    lz = se3.log(se3.express(se3.exp(x), local_offset(b[:-1], bp[:-1])))
    gz = x if representation != "heading" else se3.log(se3.express(
        se3.exp(x), heading_offset(b[:-1], a[:-1], symmetries)))
    return np.hstack([gy, gz]), np.hstack([ly, lz])


def dataset_features(dataset, representation: str = "paper",
                     symmetries=None) -> tuple[np.ndarray, np.ndarray]:
    """Stacked :func:`trial_features` of every trial: ``(global (N, K_g+6), local (N, 18))``."""
    parts = [trial_features(trial, representation, symmetries) for trial in dataset]
    if not parts:
        raise ValueError("dataset: expected at least one trial, got none")
    return np.vstack([g for g, _ in parts]), np.vstack([lo for _, lo in parts])


def step_inputs(
    finger_pose: np.ndarray,
    next_finger_pose: np.ndarray,
    object_pose: np.ndarray,
    finger_contact: np.ndarray,
    object_contact: np.ndarray,
    representation: str = "paper",
    pusher=None,
    symmetries=None,
) -> ExpertInputs:
    """Conditioning vectors and offsets of both experts for a single step (all poses (7,));
    ``pusher`` and ``symmetries`` as in :func:`global_condition`."""
    gy = global_condition(finger_pose, next_finger_pose, object_pose, representation, pusher,
                          symmetries)[0]
    ly = local_condition(finger_pose, next_finger_pose, finger_contact, object_contact)[0]
    return ExpertInputs(
        global_y=gy,
        local_y=ly,
        global_offset=global_offset(object_pose, representation, finger_pose, symmetries)[0],
        local_offset=local_offset(object_pose, object_contact)[0],
    )


def step_inputs_batch(finger_pose, next_finger_pose, object_pose, proximity,
                      representation: str = "paper", pusher=None,
                      symmetries=None) -> list[ExpertInputs]:
    """:func:`step_inputs` of K steps at once, the contact frames made from ``proximity`` (a
    :class:`pushrs.geometry.Proximity` of K rows between ``finger_pose`` and ``object_pose``) as
    :func:`pushrs.geometry.local_frames` makes them, in one call of the Rust core (the same
    numbers as the NumPy functions of this module, to rounding; a rollout's steps need them one
    at a time, where NumPy's per-call overhead was most of the step).

    Args:
        finger_pose, next_finger_pose, object_pose: (K, 7) poses ``A_t``, ``A_{t+1}``, ``B_t``.
        proximity: the closest points of ``A_t`` and ``B_t``, K rows.
        representation: the global expert's representation.
        pusher: the :class:`pushrs.pushers.Pusher` (default: a sphere).
        symmetries: the object's rotation symmetries for ``"heading"``.

    Returns:
        K :class:`ExpertInputs`.
    """
    _check_representation(representation)
    a, a1, b = _rows(finger_pose), _rows(next_finger_pose), _rows(object_pose)
    axes = list(pusher.feature_axes) if (pusher is not None and representation != "paper") \
        else []
    gy, ly, lo, go = _core.step_features(a, a1, b, proximity.finger_point,
                                         proximity.object_point, proximity.normal,
                                         representation, axes,
                                         None if symmetries is None
                                         else np.asarray(symmetries, dtype=np.float64))
    return [ExpertInputs(global_y=gy[i], local_y=ly[i], global_offset=go[i],
                         local_offset=lo[i]) for i in range(len(a))]
