"""Replays: a recorded finger path pushes the object, with or without the arm in the loop.

Two replays of a trial's recorded finger poses against an object (`REPLAYS`):

- `arm_replay` drives the push world itself (`pushrs.sim.World`: arm, servos, pusher) along the
  recorded path, the servos' references the closed-form IK (`pushrs.sim.world.pushing_ik`) of a
  spline through the recorded positions with their lag fed forward, as `simulate_push` drives a
  commanded line. The fingertip so meets the object with the arm's effective mass on its position
  servos and yields at an impact as the recorded one did. It needs a path the arm can follow
  (`arm_can_follow`).
- `replay` is kinematic: `ReplayWorld` is the push world of `pushrs.sim.world` (same table,
  object, contacts and solver options, built from `world_xml`) with the arm removed and its
  colliding fingertip geoms moved onto one free "pusher" body whose frame is the fingertip frame
  A_t. Before every physics step the pusher's position and velocity are set to the trajectory's
  (a cubic spline through the recorded positions, orientations slerped), so the object meets a
  finger that moves exactly as recorded, with the right contact velocities, whatever the forces.
  The pusher is made very heavy and gravity-compensated so that, within a step, contact impulses
  do not move it either; its contacts keep the arm finger's impedance (the hand's inverse
  weights). Any path, reachable or not.

With the world's true `PhysicsParams` either reproduces the recorded trial (tests/
test_baselines.py checks E < 1 mm for the arm replay, the default of
`pushrs.baselines.PhysicsPredictor`; docs/predictor.md has both replays' fidelity); with other
parameters it is the physics-engine baseline.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from pushrs.data import validate_poses
from pushrs.errors import SimulationError
from pushrs.rotations import quat_angle
from pushrs.shapes import Shape, as_shape
from pushrs.sim.params import PhysicsParams
from pushrs.sim.world import RUNAWAY_DISTANCE, World, pushing_ik, world_xml

__all__ = ["ARM_JOINT_TOLERANCE", "ARM_ORIENTATION_TOLERANCE", "PUSHER_MASS", "REPLAYS", "ReplayWorld", "arm_can_follow",
           "arm_replay", "replay"]

#: The two replays: "arm" drives the arm world itself along the recorded path (`arm_replay`),
#: "kinematic" moves a pusher body exactly along it (`replay`).
REPLAYS = ("arm", "kinematic")
#: Radians by which the closed-form IK may pass a joint's range and the path still count as one
#: the arm can follow: the servos' references are clipped to the ranges, which moves the
#: fingertip by at most ~0.4 mm there. Recorded trials start with the elbow at its 165° limit
#: now and then (the numerical IK tilts a sphere's finger to stay inside it).
ARM_JOINT_TOLERANCE = math.radians(0.1)
#: A rod or plate path whose recorded orientation is further than this (radians) from the one
#: the arm holds at the same point (`World.pusher_quat_for`) is not one the arm can follow.
ARM_ORIENTATION_TOLERANCE = math.radians(2.0)

#: Mass (kg) of the replayed pusher body: ~1e4 times the objects' (tens of grams to ~0.5 kg), so
#: within one step a contact impulse changes its velocity by well under a micron per second.
PUSHER_MASS = 1000.0

#: MuJoCo 4 removed the geoms' solmix (the world leaves it at its default, which every geom
#: shares, so it never decided a contact's parameters); it is copied where it exists.
_HAS_SOLMIX = hasattr(mujoco.MjModel, "geom_solmix")


def _quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.asarray(q)[..., [1, 2, 3, 0]]


class ReplayWorld:
    """The push world without the arm, its fingertip geoms carried by a free "pusher" body.

    Args:
        shape: the object (or a preset name).
        physics: the world's parameters (default `PhysicsParams()`); arm settings are unused.

    Attributes:
        model, data: the MuJoCo model and data.
        shape, physics: as given.
        object_body, pusher_body: body ids.
    """

    def __init__(self, shape: Shape | str, physics: PhysicsParams | None = None, *,
                 pusher=None) -> None:
        self.shape = as_shape(shape)
        self.physics = physics or PhysicsParams()
        spec = mujoco.MjSpec.from_string(world_xml(self.shape, self.physics, pusher=pusher))
        arm = spec.compile()
        hand = mujoco.mj_name2id(arm, mujoco.mjtObj.mjOBJ_BODY, "hand")
        tip = mujoco.mj_name2id(arm, mujoco.mjtObj.mjOBJ_SITE, "fingertip")
        tip_pos = arm.site_pos[tip].copy()
        tip_inv = np.empty(4)
        mujoco.mju_negQuat(tip_inv, arm.site_quat[tip])
        hand_invweight = arm.body_invweight0[hand].copy()
        pusher_geoms = []
        for g in range(arm.ngeom):
            if arm.geom_bodyid[g] != hand or not (arm.geom_contype[g] or arm.geom_conaffinity[g]):
                continue
            # The geom in the fingertip frame: p' = R_tip^T (p - p_tip), q' = q_tip^-1 q.
            pos = np.empty(3)
            mujoco.mju_rotVecQuat(pos, arm.geom_pos[g] - tip_pos, tip_inv)
            quat = np.empty(4)
            mujoco.mju_mulQuat(quat, tip_inv, arm.geom_quat[g])
            pusher_geoms.append({
                "type": mujoco.mjtGeom(int(arm.geom_type[g])), "size": arm.geom_size[g].copy(),
                "pos": pos, "quat": quat, "friction": arm.geom_friction[g].copy(),
                "solref": arm.geom_solref[g].copy(), "solimp": arm.geom_solimp[g].copy(),
                "condim": int(arm.geom_condim[g]), "priority": int(arm.geom_priority[g]),
                "contype": int(arm.geom_contype[g]), "conaffinity": int(arm.geom_conaffinity[g]),
                "margin": float(arm.geom_margin[g]), "gap": float(arm.geom_gap[g]),
            })
            if _HAS_SOLMIX:
                pusher_geoms[-1]["solmix"] = float(arm.geom_solmix[g])
        if not pusher_geoms:
            raise ValueError("physics: the arm world's hand carries no colliding geom to replay")
        for s in list(spec.sensors):
            spec.delete(s)
        for a in list(spec.actuators):
            spec.delete(a)
        spec.delete(spec.body("yaw_link"))
        body = spec.worldbody.add_body(name="pusher", pos=[0.35, 0.0, 0.5], gravcomp=1.0)
        body.explicitinertial = True
        body.mass = PUSHER_MASS
        body.inertia = [PUSHER_MASS * 1e-3] * 3
        body.add_freejoint(name="pusher")
        for i, geom in enumerate(pusher_geoms):
            g = body.add_geom(name=f"pusher_{i}")
            for k, v in geom.items():
                setattr(g, k, v)
            g.mass = 0.0
            g.rgba = [0.8, 0.1, 0.1, 1.0]
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.object_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        self.pusher_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pusher")
        obj_j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")
        pus_j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "pusher")
        self.obj_qpos = int(m.jnt_qposadr[obj_j])
        self.obj_dof = int(m.jnt_dofadr[obj_j])
        self.pusher_qpos = int(m.jnt_qposadr[pus_j])
        self.pusher_dof = int(m.jnt_dofadr[pus_j])
        # The contacts' impedance (MuJoCo scales a contact's regulariser by the bodies' inverse
        # weights at qpos0) as in the arm world: the pusher's are the hand's, not a 1000 kg
        # body's, so a contact is as soft as the arm finger's (E 1.0 -> 0.6 mm on 10 box trials).
        m.body_invweight0[self.pusher_body] = hand_invweight
        _apply_com_offset(m, self.object_body, self.physics)


def _apply_com_offset(model: mujoco.MjModel, body: int, physics: PhysicsParams) -> None:
    offset = np.asarray(physics.object_com_offset, dtype=np.float64)
    if np.any(offset):
        model.body_ipos[body] += offset


def _finger_motion(finger_pose: np.ndarray, dt: float, times: np.ndarray):
    """The pusher's state at `times` (N,) from samples every `dt`: positions (N, 3) and linear
    velocities (N, 3) of a cubic spline, orientations (N, 4) [w, x, y, z] of a slerp and
    body-frame angular velocities (N, 3), constant within each sample interval."""
    t = np.arange(len(finger_pose)) * dt
    times = np.clip(times, 0.0, t[-1])
    spline = CubicSpline(t, finger_pose[:, :3], axis=0)
    rot = Rotation.from_quat(_quat_wxyz_to_xyzw(finger_pose[:, 3:]))
    quat = Slerp(t, rot)(times).as_quat()[:, [3, 0, 1, 2]]
    omega = (rot[:-1].inv() * rot[1:]).as_rotvec() / dt
    k = np.minimum((times / dt).astype(int), len(omega) - 1)
    return spline(times), spline.derivative()(times), quat, omega[k]


def replay(
    shape: Shape | str,
    initial_object_pose: np.ndarray,
    finger_pose: np.ndarray,
    dt: float,
    *,
    physics: PhysicsParams | None = None,
    world: ReplayWorld | None = None,
    seed: int | None = None,
) -> np.ndarray:
    """Replay a recorded finger trajectory kinematically and return the object's trajectory.

    The object starts at rest at `initial_object_pose`; the pusher follows `finger_pose` (a cubic
    spline through the samples for the position, slerp for the orientation, held at the last
    sample after the end); the object's pose is recorded at the samples' times.

    Args:
        shape: the object or a preset name.
        initial_object_pose: (7,) the object's pose at t = 0 [x, y, z, qw, qx, qy, qz].
        finger_pose: (T, 7) the finger poses A_t, sampled every `dt` seconds.
        dt: seconds between samples; a multiple of the physics timestep.
        physics: parameters (default `PhysicsParams()`); ignored when `world` is given.
        world: a `ReplayWorld` of the same shape to reuse (its physics are the replay's).
        seed: carried by a SimulationError.

    Returns:
        (T, 7) object poses, row 0 the initial pose.

    Raises:
        ValueError: on malformed poses or a `dt` that is not a multiple of the timestep.
        SimulationError: if the simulation diverges.
    """
    fp = validate_poses("finger_pose", finger_pose)
    op = np.asarray(initial_object_pose, dtype=np.float64)
    if op.shape != (7,) or not np.all(np.isfinite(op)):
        raise ValueError(f"initial_object_pose: expected 7 finite numbers, got shape {op.shape}")
    if world is None:
        world = ReplayWorld(shape, physics)
    m, d = world.model, world.data
    h = float(m.opt.timestep)
    per_sample = round(dt / h)
    if per_sample < 1 or abs(per_sample * h - dt) > 1e-9 * max(1.0, dt):
        raise ValueError(f"dt: {dt} s is not a multiple of the timestep {h} s")
    n_steps = (len(fp) - 1) * per_sample
    pos, vel, quat, omega = _finger_motion(fp, dt, np.arange(n_steps) * h)
    mujoco.mj_resetData(m, d)
    pq, pd = world.pusher_qpos, world.pusher_dof
    oq = world.obj_qpos
    q = op.copy()
    q[3:] /= np.linalg.norm(q[3:])
    d.qpos[oq:oq + 7] = q
    out = np.empty_like(fp)
    out[0] = q
    qpos, qvel = d.qpos, d.qvel
    for k in range(1, len(fp)):
        for i in range((k - 1) * per_sample, k * per_sample):
            qpos[pq:pq + 3] = pos[i]
            qpos[pq + 3:pq + 7] = quat[i]
            qvel[pd:pd + 3] = vel[i]
            qvel[pd + 3:pd + 6] = omega[i]
            mujoco.mj_step(m, d)
        out[k] = d.qpos[oq:oq + 7]
        _check(world, seed)
    return out


_FATAL_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL,
                   mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_CONTACTFULL,
                   mujoco.mjtWarning.mjWARN_CNSTRFULL)


def _check(world: ReplayWorld, seed: int | None) -> None:
    d = world.data
    for w in _FATAL_WARNINGS:
        if d.warning[w].number > 0:
            raise SimulationError(f"MuJoCo warning {mujoco.mjtWarning(w).name} at "
                                  f"t={d.time:.3f} s in the replay", seed=seed)
    pos = d.qpos[world.obj_qpos:world.obj_qpos + 3]
    if not np.all(np.isfinite(d.qpos)) or np.linalg.norm(pos) > RUNAWAY_DISTANCE or pos[2] < -0.05:
        raise SimulationError(f"object ran away in the replay at t={d.time:.3f} s", seed=seed)


def _arm_world(shape, physics, world, pusher) -> World:
    if world is None:
        return World(as_shape(shape), physics, pusher=pusher)
    if not isinstance(world, World):
        raise TypeError(f"world: expected a pushrs.sim.World, got {type(world).__name__}")
    if physics is not None and physics != world.physics:
        raise ValueError("physics: differs from the physics of the given world; pass one of them")
    if pusher is not None and pusher != world.pusher:
        raise ValueError("pusher: differs from the pusher of the given world; pass one of them")
    return world


def arm_can_follow(world: World, finger_pose: np.ndarray) -> bool:
    """Whether the arm of ``world`` can follow ``finger_pose`` (T, 7) as `arm_replay` drives it:
    every sample within reach and the joint ranges (`pushing_ik`, give or take
    `ARM_JOINT_TOLERANCE`), and, for a rod or a plate, the
    recorded orientation within `ARM_ORIENTATION_TOLERANCE` of the one the arm holds there (a
    sphere's orientation changes nothing it touches)."""
    fp = validate_poses("finger_pose", finger_pose)
    q, ok = pushing_ik(fp[:, :3], joint_margin=-ARM_JOINT_TOLERANCE)
    yaw = np.unwrap(q[:, 0])  # the base turns continuously: no jump across its range's gap
    if not ok.all() or np.any(np.abs(yaw) > world.joint_range[0, 1] + ARM_JOINT_TOLERANCE):
        return False
    if world.pusher.kind == "sphere":
        return True
    held = world.pusher_quat_for(fp[:, :3])
    q = fp[:, 3:] / np.linalg.norm(fp[:, 3:], axis=1, keepdims=True)
    return bool(np.all(quat_angle(held, q) <= ARM_ORIENTATION_TOLERANCE))


def arm_replay(
    shape: Shape | str,
    initial_object_pose: np.ndarray,
    finger_pose: np.ndarray,
    dt: float,
    *,
    physics: PhysicsParams | None = None,
    world: World | None = None,
    pusher=None,
    passes: int = 1,
    seed: int | None = None,
) -> np.ndarray:
    """Replay a recorded finger trajectory with the arm itself and return the object's trajectory.

    The push world of the trial (`pushrs.sim.World`: arm, servos, pusher, object) is driven as a
    trial drives it (`simulate_push`), with the recorded path in place of the commanded line: at
    every physics step the servos' references are the closed-form IK (`pushing_ik`) of a cubic
    spline through the recorded positions, plus the servos' lag times the references' rate (fed
    forward). The fingertip so yields at an impact as the arm's does (its effective mass on its
    position servos) instead of moving exactly as recorded. With ``passes=2`` the path is run
    again with its references moved by the first run's fingertip error at the samples, which
    brings the fingertip from within ~0.3 mm of the recording to within ~0.07 mm (twice the cost).

    Args:
        shape: the object or a preset name.
        initial_object_pose: (7,) the object's pose at t = 0 [x, y, z, qw, qx, qy, qz].
        finger_pose: (T, 7) the finger poses A_t, sampled every `dt` seconds; positions the arm
            can reach (`arm_can_follow`). Their orientations are the arm's own.
        dt: seconds between samples; a multiple of the physics timestep.
        physics: parameters (default `PhysicsParams()`); must match `world`'s when both given.
        world: a `World` of the same shape to reuse (its physics and pusher are the replay's).
        pusher: what the arm carries (default: a sphere of `physics.finger_radius`).
        passes: 1, or 2 to correct the references by the first run's fingertip error.
        seed: carried by a SimulationError.

    Returns:
        (T, 7) object poses, row 0 the initial pose.

    Raises:
        ValueError: on malformed poses, a path outside the arm's reach, a `dt` that is not a
            multiple of the timestep, or `passes` other than 1 or 2.
        SimulationError: if the simulation diverges.
    """
    fp = validate_poses("finger_pose", finger_pose)
    op = np.asarray(initial_object_pose, dtype=np.float64)
    if op.shape != (7,) or not np.all(np.isfinite(op)):
        raise ValueError(f"initial_object_pose: expected 7 finite numbers, got shape {op.shape}")
    if isinstance(passes, bool) or passes not in (1, 2):
        raise ValueError(f"passes: expected 1 or 2, got {passes!r}")
    world = _arm_world(shape, physics, world, pusher)
    h = float(world.model.opt.timestep)
    per_sample = round(dt / h)
    if per_sample < 1 or abs(per_sample * h - dt) > 1e-9 * max(1.0, dt):
        raise ValueError(f"dt: {dt} s is not a multiple of the timestep {h} s")
    if not arm_can_follow(world, fp):
        raise ValueError("finger_pose: the arm cannot follow this path (a position out of its "
                         "reach or joint ranges, or an orientation it does not hold); replay it "
                         "kinematically (pushrs.sim.replay.replay)")
    target = fp[:, :3]
    out, tip = _arm_run(world, op, target, per_sample, seed)
    if passes == 2:
        out, _ = _arm_run(world, op, target - (tip - target), per_sample, seed)
    return out


def _arm_run(world: World, op: np.ndarray, target: np.ndarray, per_sample: int,
             seed: int | None) -> tuple[np.ndarray, np.ndarray]:
    """One arm replay towards fingertip positions ``target`` (T, 3): the object's poses and the
    fingertip's positions at the samples."""
    m, d = world.model, world.data
    h = float(m.opt.timestep)
    n_steps = (len(target) - 1) * per_sample
    spline = CubicSpline(np.arange(len(target)) * per_sample * h, target, axis=0)
    q, _ = pushing_ik(spline(np.arange(n_steps + 1) * h))
    q[:, 0] = np.unwrap(q[:, 0])
    q = np.clip(q, world.joint_range[:, 0], world.joint_range[:, 1])
    ctrl = q + world.servo_lead * np.gradient(q, h, axis=0)
    mujoco.mj_resetData(m, d)
    world.set_arm(q[0])
    world.set_object_pose(op)
    out = np.empty((len(target), 7))
    tip = np.empty((len(target), 3))
    out[0] = world.object_pose()
    tip[0] = d.site_xpos[world.tip_site]
    for k in range(1, len(target)):
        for i in range((k - 1) * per_sample, k * per_sample):
            d.ctrl[:] = ctrl[i]
            mujoco.mj_step(m, d)
        world.check(seed)
        mujoco.mj_kinematics(m, d)
        out[k] = world.object_pose()
        tip[k] = d.site_xpos[world.tip_site]
    return out, tip
