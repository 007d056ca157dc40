"""Kinematic replay: a recorded finger path pushes the object with no arm in the loop.

`ReplayWorld` is the push world of `pushrs.sim.world` (same table, object, contacts and solver
options, built from `world_xml`) with the arm removed and its colliding fingertip geoms moved onto
one free "pusher" body whose frame is the fingertip frame A_t. `replay` drives that body along a
recorded finger trajectory: before every physics step the pusher's position and velocity are set
to the trajectory's (a cubic spline through the recorded positions, orientations slerped), so the
object meets a finger that moves exactly as recorded, with the right contact velocities, whatever
the forces. The pusher is made very heavy and gravity-compensated so that, within a step, contact
impulses do not move it either; its contacts keep the arm finger's impedance (the hand's inverse
weights).

With the world's true `PhysicsParams` the replay reproduces the recorded trial (tests/
test_baselines.py checks E < 1 mm); with other parameters it is the physics-engine baseline of
`pushrs.baselines.PhysicsPredictor`.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from pushrs.data import validate_poses
from pushrs.errors import SimulationError
from pushrs.shapes import Shape, as_shape
from pushrs.sim.params import PhysicsParams
from pushrs.sim.world import RUNAWAY_DISTANCE, world_xml

__all__ = ["PUSHER_MASS", "ReplayWorld", "replay"]

#: Mass (kg) of the replayed pusher body: ~1e4 times the objects' (tens of grams to ~0.5 kg), so
#: within one step a contact impulse changes its velocity by well under a micron per second.
PUSHER_MASS = 1000.0

_GEOM_FIELDS = ("type", "size", "pos", "quat", "friction", "solref", "solimp", "condim", "priority",
                "contype", "conaffinity", "margin", "gap", "solmix")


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
            # MuJoCo 4 has no solmix (geom_solmix went with it); copy it where it exists.
            if hasattr(arm, "geom_solmix"):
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
            for k in _GEOM_FIELDS:
                if k in geom:
                    setattr(g, k, geom[k])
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
