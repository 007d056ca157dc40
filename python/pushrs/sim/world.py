"""The MuJoCo push world: a table, a 5-DOF arm with a sphere-tipped finger, and one free object.

Layout (world frame, metres): the table is the plane z = 0; the arm's base stands at the origin on
a pedestal and reaches along +x; objects are placed in front of it (x ~ 0.25-0.4). The arm is a
Katana-like chain

    base yaw (z) -> shoulder pitch (y) -> upper arm 0.22 -> elbow pitch (y) -> forearm 0.22
    -> wrist pitch (y) -> wrist link 0.05 -> wrist roll (about the finger) -> finger 0.08

with joint position servos (`PhysicsParams.actuator_kp`, critically damped) and gravity
compensation. The finger is a thin rod ending in the pusher (`pushrs.pushers`; by default a sphere
of `PhysicsParams.finger_radius`); only the pusher collides, and only with the object
(contype/conaffinity bits: table 1, pusher 2, object 1|2); arm links and the finger's rod collide
with nothing. A rod pusher hangs vertically and a plate stands upright, facing away from the base,
their working point where the sphere's centre would be (`PUSHER_MOUNT`).

The fingertip frame (the finger pose A_t) has its origin at the sphere's centre and the axes of the
last link: z along the finger from the wrist towards the tip, x and y turning with the wrist roll
(which the IK leaves near 0, so x lies within ~0.5 degrees of the vertical plane through the finger,
pointing down and back towards the base, and y is nearly horizontal). For a rod or a plate the
finger pose is the pusher frame of pushrs.pushers instead: z world down, x horizontal and away
from the base.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from pushrs import pushers as _pushers
from pushrs.errors import SimulationError
from pushrs.rotations import mat_to_quat, quat_mul, quat_to_mat
from pushrs.shapes import Shape, as_shape
from pushrs.sim.params import PhysicsParams

__all__ = [
    "ARM_JOINTS",
    "FINGER_PITCH_DEG",
    "HOME_QPOS",
    "IK_TOLERANCE",
    "PUSHER_MOUNT",
    "World",
    "pushing_ik",
    "world_xml",
]

#: Height of the shoulder above the table (top of the pedestal).
SHOULDER_HEIGHT = 0.20
#: Upper arm and forearm lengths: with the wrist and finger, ~0.57 m from shoulder to fingertip.
UPPER_ARM = 0.22
FOREARM = 0.22
WRIST_LINK = 0.05
#: Wrist-roll axis to the fingertip sphere's centre.
FINGER_LENGTH = 0.08
#: Names of the arm's joints (and servos), in qpos order.
ARM_JOINTS = ("base_yaw", "shoulder", "elbow", "wrist_pitch", "wrist_roll")
#: Joint ranges in degrees (Katana-like; the elbow folds far so the tip reaches near the base).
JOINT_RANGES_DEG = ((-170, 170), (-100, 120), (-165, 165), (-150, 150), (-180, 180))
#: Arm pose while the object settles: straight up, the fingertip 0.77 m above the table.
HOME_QPOS = np.zeros(5)
#: The finger points down by this much below horizontal while pushing, along the arm's azimuth,
#: so the rod comes from above and behind the tip and the pose stays well inside the workspace.
FINGER_PITCH_DEG = 30.0
#: IK succeeds when the fingertip is within this distance of its target (metres).
IK_TOLERANCE = 1e-4
#: For a rod or a plate the IK also runs until the finger's direction is within this angle
#: (radians) of `finger_axis_for`, so the rod hangs vertical and the plate stands upright. A sphere
#: has no orientation that matters: its IK stops once the position is reached.
IK_AXIS_TOLERANCE = math.radians(0.1)
#: Fraction of the finger-direction error corrected per IK iteration (secondary task).
IK_AXIS_GAIN = 0.5
#: Damping of the finger-direction task (radians): keeps it gentle near its singularities.
IK_AXIS_DAMPING = 0.1
#: Damping of the least-squares IK step (the Levenberg-Marquardt lambda, in metres).
IK_DAMPING = 1e-3
#: Object further than this from the origin means the simulation blew up.
RUNAWAY_DISTANCE = 5.0
#: Colour of the optional ghost object (`world_xml(..., ghost=True)`): translucent blue.
GHOST_RGBA = "0.15 0.45 1.0 0.35"
#: Geom group of the ghost's geoms (MuJoCo renders groups 0-2 by default).
GHOST_GROUP = 2
#: MuJoCo warnings that mean the simulation has diverged or lost contacts.
_FATAL_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_CONTACTFULL,
    mujoco.mjtWarning.mjWARN_CNSTRFULL,
)


def _f(*v: float) -> str:
    return " ".join(repr(float(x)) for x in v)


def _table_friction(p: PhysicsParams) -> tuple[float, float, float]:
    """Sliding, torsional and rolling friction of the table's and the object's geoms."""
    return float(p.table_friction), float(p.torsional_friction), 1e-4


def _finger_friction(p: PhysicsParams) -> tuple[float, float, float]:
    """Sliding, torsional and rolling friction of the pusher's geom."""
    return float(p.finger_friction), 0.005, 1e-4


def _pusher_mount() -> np.ndarray:
    # The hand's orientation while pushing straight ahead (base yaw 0, wrist roll 0) is a turn
    # about y by 90 deg + FINGER_PITCH_DEG (its z axis FINGER_PITCH_DEG below horizontal); the
    # rod's and plate's frame is then a half turn about world x (z down, x ahead). The mount is
    # that frame in the hand's: R_y(-(90 + pitch)) R_x(pi).
    th = math.radians(90.0 + FINGER_PITCH_DEG)
    ry = np.array([[math.cos(th), 0, -math.sin(th)], [0, 1, 0], [math.sin(th), 0, math.cos(th)]])
    rx = np.diag([1.0, -1.0, -1.0])
    return mat_to_quat(ry @ rx)


#: (4,) [qw, qx, qy, qz] the frame of a rod or plate pusher in the hand's frame: with the finger
#: FINGER_PITCH_DEG below horizontal (what the IK holds) the rod is vertical and the plate upright,
#: facing along the arm's azimuth. A sphere's frame is the hand's own (identity).
PUSHER_MOUNT = _pusher_mount()


def _hand_quat_for(points: np.ndarray) -> np.ndarray:
    """(K, 4) the hand's orientation while pushing at targets (K, 3): base yaw along the target's
    azimuth, the finger FINGER_PITCH_DEG below horizontal, wrist roll 0."""
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    az = np.arctan2(points[:, 1], points[:, 0])
    zero = np.zeros_like(az)
    yaw = np.stack([np.cos(az / 2), zero, zero, np.sin(az / 2)], axis=1)
    th = math.radians(90.0 + FINGER_PITCH_DEG)
    return quat_mul(yaw, np.array([math.cos(th / 2), 0.0, math.sin(th / 2), 0.0]))


def pushing_ik(points: np.ndarray, *, joint_margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles, in closed form, that put the fingertip frame's origin at ``points`` with the
    hand as `World.solve_ik` holds it while pushing: base yaw along the point's azimuth, the
    finger `FINGER_PITCH_DEG` below horizontal, wrist roll 0, elbow bent upwards.

    This is the orientation the IK of a rod or plate converges to (`_hand_quat_for`); for a
    sphere, whose IK stops once the position is reached, the wrist pitch differs from the
    numerical solution by a few milliradians and the fingertip position not at all.

    Args:
        points: (N, 3) or (3,) fingertip positions in the world.
        joint_margin: radians the angles must keep inside `JOINT_RANGES_DEG` to count as reachable.

    Returns:
        (q (N, 5), reachable (N,) bool): the joint angles (clipped to the elbow's reach where a
        point is too far) and whether each point is within the arm's reach and joint ranges.
    """
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    yaw = np.arctan2(p[:, 1], p[:, 0])
    alpha = math.radians(90.0 + FINGER_PITCH_DEG)  # the hand's z axis turned about y from up
    hand = WRIST_LINK + FINGER_LENGTH  # wrist pitch axis -> fingertip, along the hand's z
    wr = np.hypot(p[:, 0], p[:, 1]) - hand * math.sin(alpha)
    wz = p[:, 2] - hand * math.cos(alpha) - SHOULDER_HEIGHT
    c2 = (wr**2 + wz**2 - UPPER_ARM**2 - FOREARM**2) / (2 * UPPER_ARM * FOREARM)
    elbow = np.arccos(np.clip(c2, -1.0, 1.0))
    shoulder = np.arctan2(wr, wz) - np.arctan2(FOREARM * np.sin(elbow),
                                               UPPER_ARM + FOREARM * np.cos(elbow))
    shoulder = (shoulder + np.pi) % (2 * np.pi) - np.pi
    q = np.stack([yaw, shoulder, elbow, alpha - shoulder - elbow, np.zeros_like(yaw)], axis=1)
    lim = np.radians(np.asarray(JOINT_RANGES_DEG, dtype=np.float64))
    inside = np.all((q >= lim[:, 0] + joint_margin) & (q <= lim[:, 1] - joint_margin), axis=1)
    return q, (np.abs(c2) <= 1.0) & inside


def _world_pusher(physics: PhysicsParams, pusher: _pushers.Pusher | None) -> _pushers.Pusher:
    if pusher is None:
        return _pushers.sphere(physics.finger_radius)
    if not isinstance(pusher, _pushers.Pusher):
        raise TypeError(f"pusher: expected a pushrs.pushers.Pusher, got {pusher!r}")
    return pusher


def _hand_parts(pusher: _pushers.Pusher, attrs: str, touch_margin: float) -> str:
    """The finger's rod, the pusher geom and the fingertip and touch sites, in the hand's frame."""
    if pusher.kind == "sphere":  # exactly the world of the sphere finger
        r = pusher.radius
        return f"""<geom class="link" type="cylinder" size="0.006"
                      fromto="0 0 0 0 0 {FINGER_LENGTH - r!r}" material="finger"/>
                <geom name="fingertip" type="sphere" size="{r!r}" pos="0 0 {FINGER_LENGTH!r}"
                      {attrs}/>
                <site name="fingertip" pos="0 0 {FINGER_LENGTH!r}" size="0.002"/>
                <site name="finger_touch" type="sphere" pos="0 0 {FINGER_LENGTH!r}"
                      size="{r + touch_margin!r}" rgba="0 0 0 0"/>"""
    mount = np.r_[0.0, 0.0, FINGER_LENGTH, PUSHER_MOUNT]
    return f"""<geom class="link" type="cylinder" size="0.006"
                      fromto="0 0 0 0 0 {FINGER_LENGTH!r}" material="finger"/>
                {pusher.mjcf_geom("fingertip", attrs, mount)}
                <site name="fingertip" pos="0 0 {FINGER_LENGTH!r}" quat="{_f(*PUSHER_MOUNT)}"
                      size="0.002"/>
                {pusher.mjcf_site("finger_touch", touch_margin, mount, 'rgba="0 0 0 0"')}"""


def world_xml(shape: Shape, physics: PhysicsParams | None = None, *, ghost: bool = False,
              pusher: _pushers.Pusher | None = None) -> str:
    """MJCF of the push world holding `shape` as the free body "object".

    Args:
        shape: the object.
        physics: parameters (default `PhysicsParams()`).
        pusher: what the arm carries (default: a sphere of `physics.finger_radius`); the geom
            "fingertip", the site "fingertip" at its working point (the pusher frame) and a touch
            sensor over it 3 mm larger.
        ghost: also add a mocap body "ghost": a transparent copy of the object's geoms that
            collides with nothing and has no degrees of freedom (for pictures of a prediction
            beside the simulation; `GHOST_RGBA`, geom group `GHOST_GROUP`).

    Returns:
        An MJCF string for `mujoco.MjModel.from_xml_string`.
    """
    p = physics or PhysicsParams()
    solref = _f(*p.contact_solref)
    solimp = _f(*p.contact_solimp)
    if p.object_mass is None:
        mass_attr: dict = {"density": repr(float(p.object_density))}
    else:
        vols = np.array(shape.piece_volumes())
        mass_attr = {"mass": [repr(float(m)) for m in p.object_mass * vols / vols.sum()]}
    gc = "1" if p.arm_gravity_compensation else "0"
    ranges = [_f(math.radians(a), math.radians(b)) for a, b in JOINT_RANGES_DEG]
    obj_geoms = shape.mjcf_geoms(
        "object", contype=3, conaffinity=3, condim=4, solref=solref, solimp=solimp,
        friction=_f(*_table_friction(p)), rgba="0.85 0.55 0.2 1",
        **mass_attr,
    )
    hand = _hand_parts(
        _world_pusher(p, pusher),
        f'contype="2" conaffinity="2" priority="2" condim="3" density="300" '
        f'friction="{_f(*_finger_friction(p))}" solref="{solref}" solimp="{solimp}" '
        f'material="finger"', 0.003)
    ghost_assets = shape.mjcf_assets("ghost") if ghost else ""
    ghost_body = ""
    if ghost:
        ghost_geoms = shape.mjcf_geoms("ghost", contype=0, conaffinity=0, group=GHOST_GROUP,
                                       rgba=GHOST_RGBA, mass=1e-3)
        ghost_body = f'<body name="ghost" mocap="true" pos="0.35 0 -1">{ghost_geoms}</body>'
    return f"""
<mujoco model="pushrs-world">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{p.timestep!r}" integrator="{p.integrator}" solver="{p.solver}"
          iterations="{int(p.iterations)}" ls_iterations="{int(p.ls_iterations)}"
          tolerance="{p.tolerance!r}" noslip_iterations="{int(p.noslip_iterations)}"
          cone="{p.cone}" impratio="{p.impratio!r}" gravity="0 0 {-p.gravity!r}"/>
  <visual>
    <global offwidth="1600" offheight="1200"/>
    <quality shadowsize="4096"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.8" rgb2="0.72 0.72 0.7"
             width="512" height="512" mark="edge" markrgb="0.6 0.6 0.6"/>
    <material name="table" texture="grid" texrepeat="30 30" reflectance="0" specular="0.1"/>
    <material name="arm" rgba="0.25 0.3 0.4 1"/>
    <material name="joint" rgba="0.15 0.15 0.18 1"/>
    <material name="finger" rgba="0.8 0.1 0.1 1"/>
    {shape.mjcf_assets("object")}
    {ghost_assets}
  </asset>
  <default>
    <joint armature="{p.joint_armature!r}" damping="0"/>
    <default class="link">
      <geom contype="0" conaffinity="0" material="arm" density="300"/>
    </default>
  </default>
  <worldbody>
    <light name="key" pos="0.6 -0.6 1.6" dir="-0.3 0.4 -1" diffuse="0.6 0.6 0.6"
           castshadow="true"/>
    <camera name="overview" mode="targetbody" target="base" pos="0.75 -0.65 0.55"/>
    <geom name="table" type="plane" size="1.5 1.5 0.05" material="table" contype="1"
          conaffinity="1" priority="1" condim="4" solref="{solref}" solimp="{solimp}"
          friction="{_f(*_table_friction(p))}"/>
    <body name="base">
      <geom class="link" type="cylinder" size="0.06 {SHOULDER_HEIGHT / 2!r}"
            pos="0 0 {SHOULDER_HEIGHT / 2!r}" material="joint"/>
      <body name="yaw_link" pos="0 0 {SHOULDER_HEIGHT!r}" gravcomp="{gc}">
        <joint name="base_yaw" type="hinge" axis="0 0 1" range="{ranges[0]}"/>
        <geom class="link" type="cylinder" size="0.05 0.02" material="joint"/>
        <body name="upper_arm" gravcomp="{gc}">
          <joint name="shoulder" type="hinge" axis="0 1 0" range="{ranges[1]}"/>
          <geom class="link" type="capsule" size="0.025" fromto="0 0 0 0 0 {UPPER_ARM!r}"/>
          <body name="forearm" pos="0 0 {UPPER_ARM!r}" gravcomp="{gc}">
            <joint name="elbow" type="hinge" axis="0 1 0" range="{ranges[2]}"/>
            <geom class="link" type="capsule" size="0.02" fromto="0 0 0 0 0 {FOREARM!r}"/>
            <body name="wrist" pos="0 0 {FOREARM!r}" gravcomp="{gc}">
              <joint name="wrist_pitch" type="hinge" axis="0 1 0" range="{ranges[3]}"/>
              <geom class="link" type="capsule" size="0.017" fromto="0 0 0 0 0 {WRIST_LINK!r}"
                    material="joint"/>
              <body name="hand" pos="0 0 {WRIST_LINK!r}" gravcomp="{gc}">
                <joint name="wrist_roll" type="hinge" axis="0 0 1" range="{ranges[4]}"/>
                {hand}
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="object" pos="0.35 0 0.3">
      <freejoint name="object"/>
      {obj_geoms}
    </body>
    {ghost_body}
  </worldbody>
  <actuator>
    {"".join(
        f'<position name="{j}" joint="{j}" kp="{p.actuator_kp!r}" '
        f'dampratio="{p.actuator_dampratio!r}"/>'
        for j in ARM_JOINTS)}
  </actuator>
  <sensor>
    <touch name="finger_touch" site="finger_touch"/>
  </sensor>
</mujoco>"""


class World:
    """A compiled push world: model, data and the ids the simulation loop needs.

    Args:
        shape: the object.
        physics: parameters (default `PhysicsParams()`).
        ghost: add the non-colliding mocap "ghost" copy of the object (see `world_xml`), placed
            with `set_ghost_pose`.
        pusher: what the arm carries (default: a sphere of `physics.finger_radius`).

    Attributes:
        model, data: the MuJoCo model and its simulation data.
        shape, physics, pusher: as given.
        servo_lead: (5,) seconds; the servos' steady-state lag kv/kp, fed forward by the controller.
    """

    def __init__(self, shape: Shape | str, physics: PhysicsParams | None = None, *,
                 ghost: bool = False, pusher: _pushers.Pusher | None = None) -> None:
        shape = as_shape(shape)
        self.shape = shape
        self.physics = physics or PhysicsParams()
        self.pusher = _world_pusher(self.physics, pusher)
        self.model = mujoco.MjModel.from_xml_string(
            world_xml(shape, self.physics, ghost=ghost, pusher=self.pusher))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._ik_data = mujoco.MjData(m)
        self.tip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "fingertip")
        self.hand_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
        self.object_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        if any(self.physics.object_com_offset):  # PhysicsParams.object_com_offset
            m.body_ipos[self.object_body] += self.physics.object_com_offset
        self.fingertip_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "fingertip")
        #: The pusher's geoms: "fingertip", and "fingertip_1" of two rods.
        self.fingertip_geoms = [self.fingertip_geom] + [
            g for g in (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "fingertip_1"),) if g >= 0]
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in ARM_JOINTS]
        self.arm_qpos = np.array([m.jnt_qposadr[j] for j in jid])
        self.arm_dof = np.array([m.jnt_dofadr[j] for j in jid])
        obj_j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")
        self.obj_qpos = int(m.jnt_qposadr[obj_j])
        self.obj_dof = int(m.jnt_dofadr[obj_j])
        self.joint_range = m.jnt_range[jid].copy()
        kp = m.actuator_gainprm[:, 0]
        kv = -m.actuator_biasprm[:, 2]
        self.servo_lead = kv / kp
        ghost_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ghost")
        self.ghost_mocap = int(m.body_mocapid[ghost_body]) if ghost_body >= 0 else None
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self.set_arm(HOME_QPOS)

    def set_friction(self, table_friction: float, finger_friction: float) -> None:
        """Give the object's, the table's and the pusher's geoms these sliding frictions in
        place, as `world_xml` writes them: the same model numbers as a world built with them
        (a MuJoCo compile derives nothing else from friction), without compiling one.

        Raises:
            ValueError: on a friction `PhysicsParams` refuses.
        """
        p = self.physics.replace(table_friction=float(table_friction),
                                 finger_friction=float(finger_friction))
        m = self.model
        # `world_xml`'s values (its `_f` writes repr(float), which reads back to the same float).
        table, finger = _table_friction(p), _finger_friction(p)
        table_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
        for g in range(m.ngeom):
            if g == table_geom or m.geom_bodyid[g] == self.object_body:
                m.geom_friction[g] = table
        for g in self.fingertip_geoms:
            m.geom_friction[g] = finger
        self.physics = p

    # ------------------------------------------------------------------ state access

    def set_arm(self, q: np.ndarray) -> None:
        """Put the arm at joint angles q (5,) at rest, servos holding there; recomputes positions."""
        d = self.data
        d.qpos[self.arm_qpos] = q
        d.qvel[self.arm_dof] = 0.0
        d.ctrl[:] = q
        mujoco.mj_forward(self.model, d)

    def set_object_pose(self, pose: np.ndarray) -> None:
        """Put the object at pose (7,) [x, y, z, qw, qx, qy, qz] at rest; recomputes positions."""
        d = self.data
        q = np.asarray(pose, dtype=np.float64).copy()
        q[3:] /= np.linalg.norm(q[3:])
        d.qpos[self.obj_qpos:self.obj_qpos + 7] = q
        d.qvel[self.obj_dof:self.obj_dof + 6] = 0.0
        mujoco.mj_forward(self.model, d)

    def set_ghost_pose(self, pose: np.ndarray | None) -> None:
        """Put the ghost at pose (7,), or hide it under the table for None; recomputes positions.

        Raises:
            ValueError: if the world was built without `ghost=True`.
        """
        if self.ghost_mocap is None:
            raise ValueError("set_ghost_pose: this World has no ghost; build it with ghost=True")
        d = self.data
        if pose is None:
            d.mocap_pos[self.ghost_mocap] = (0.0, 0.0, -1.0)
            d.mocap_quat[self.ghost_mocap] = (1.0, 0.0, 0.0, 0.0)
        else:
            q = np.asarray(pose, dtype=np.float64)
            d.mocap_pos[self.ghost_mocap] = q[:3]
            d.mocap_quat[self.ghost_mocap] = q[3:] / np.linalg.norm(q[3:])
        mujoco.mj_forward(self.model, d)

    def object_pose(self) -> np.ndarray:
        """(7,) the object's pose now (its body frame = the shape's object frame)."""
        return self.data.qpos[self.obj_qpos:self.obj_qpos + 7].copy()

    def object_speed(self) -> tuple[float, float]:
        """(linear m/s, angular rad/s) speed of the object now."""
        v = self.data.qvel[self.obj_dof:self.obj_dof + 6]
        return float(np.linalg.norm(v[:3])), float(np.linalg.norm(v[3:]))

    def fingertip_pose(self) -> np.ndarray:
        """(7,) the fingertip frame's pose from the last computed kinematics."""
        d = self.data
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, d.site_xmat[self.tip_site])
        return np.concatenate([d.site_xpos[self.tip_site], q])

    def touch_force(self) -> float:
        """Normal force in N on the fingertip from the last step's contacts."""
        return float(self.data.sensordata[0])

    def check(self, seed: int | None = None) -> None:
        """Raise `SimulationError` if MuJoCo warned of divergence or the state is not finite.

        Raises:
            SimulationError: carrying `seed`.
        """
        d = self.data
        for w in _FATAL_WARNINGS:
            if d.warning[w].number > 0:
                name = mujoco.mjtWarning(w).name
                raise SimulationError(f"MuJoCo warning {name} at t={d.time:.3f} s", seed=seed)
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise SimulationError(f"non-finite state at t={d.time:.3f} s", seed=seed)
        pos = d.qpos[self.obj_qpos:self.obj_qpos + 3]
        if np.linalg.norm(pos) > RUNAWAY_DISTANCE or pos[2] < -0.05:
            raise SimulationError(
                f"object ran away to {np.round(pos, 3).tolist()} at t={d.time:.3f} s", seed=seed
            )

    # ------------------------------------------------------------------ inverse kinematics

    def finger_axis_for(self, point: np.ndarray) -> np.ndarray:
        """(3,) the finger direction the IK asks for at a fingertip target: along the target's
        azimuth from the base, `FINGER_PITCH_DEG` below horizontal."""
        az = math.atan2(point[1], point[0])
        ph = math.radians(FINGER_PITCH_DEG)
        return np.array([math.cos(ph) * math.cos(az), math.cos(ph) * math.sin(az), -math.sin(ph)])

    def pusher_quat_for(self, points: np.ndarray) -> np.ndarray:
        """(K, 4) the pusher frame's orientation in the world that the IK gives at fingertip
        targets (K, 3): the hand along `finger_axis_for`, wrist roll 0, then `PUSHER_MOUNT`
        (a sphere's frame is the hand's)."""
        hand = _hand_quat_for(points)
        if self.pusher.kind == "sphere":
            return hand
        q = quat_mul(hand, PUSHER_MOUNT)
        return q * np.where(q[:, :1] < 0, -1.0, 1.0)

    def _ik_step(self, q: np.ndarray, target: np.ndarray, axis: np.ndarray,
                 hand_rot: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        m, d = self.model, self._ik_data
        d.qpos[self.arm_qpos] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        tip = d.site_xpos[self.tip_site]
        e_p = target - tip
        cur = d.xmat[self.hand_body].reshape(3, 3)
        if hand_rot is None:  # the finger's direction only (a sphere)
            e_a = np.cross(cur[:, 2], axis)
        else:  # the hand's whole orientation: no wrist roll creeping in as the base turns
            e_a = 0.5 * np.cross(cur, hand_rot, axis=0).sum(axis=1)
        mujoco.mj_jac(m, d, self._jacp, self._jacr, tip, self.hand_body)
        jp = self._jacp[:, self.arm_dof]
        jr = self._jacr[:, self.arm_dof]
        # Primary task: fingertip position (damped least squares). Secondary: finger direction,
        # in the position task's null space, so it never costs position accuracy.
        jp_pinv = jp.T @ np.linalg.inv(jp @ jp.T + IK_DAMPING**2 * np.eye(3))
        dq = jp_pinv @ e_p
        null = np.eye(5) - jp_pinv @ jp
        jr_n = jr @ null
        dq += null @ (jr_n.T @ np.linalg.solve(jr_n @ jr_n.T + IK_AXIS_DAMPING**2 * np.eye(3),
                                                IK_AXIS_GAIN * e_a - jr @ dq))
        q_new = np.clip(q + dq, self.joint_range[:, 0], self.joint_range[:, 1])
        return q_new, float(np.linalg.norm(e_p)), float(np.linalg.norm(e_a))

    def solve_ik(self, target: np.ndarray, q0: np.ndarray | None = None,
                 max_iter: int = 200) -> tuple[np.ndarray, float]:
        """Joint angles that put the fingertip at `target` with the finger along
        `finger_axis_for(target)` (damped least squares on `mujoco.mj_jac`).

        Args:
            target: (3,) fingertip position in the world.
            q0: (5,) initial guess (default: a forward-reaching pose towards the target).
            max_iter: iteration limit.

        Returns:
            (q (5,), residual): the joint angles and the remaining fingertip position error (m).
        """
        target = np.asarray(target, dtype=np.float64)
        if q0 is None:
            q0 = np.array([math.atan2(target[1], target[0]), 0.6, 1.2, 0.8, 0.0])
        axis = self.finger_axis_for(target)
        q = np.asarray(q0, dtype=np.float64).copy()
        res = np.inf
        # A rod or plate must hold its orientation, not only the finger's direction: the
        # direction task alone leaves the wrist roll free, which then follows the base's turns.
        oriented = self.pusher.kind != "sphere"
        hand_rot = quat_to_mat(_hand_quat_for(target)[0]) if oriented else None
        for _ in range(max_iter):
            q, res, axis_err = self._ik_step(q, target, axis, hand_rot)
            if res < IK_TOLERANCE * 0.1 and (not oriented or axis_err < IK_AXIS_TOLERANCE):
                break
        # residual at the final q
        d = self._ik_data
        d.qpos[self.arm_qpos] = q
        mujoco.mj_kinematics(self.model, d)
        res = float(np.linalg.norm(target - d.site_xpos[self.tip_site]))
        return q, res

    def solve_path(self, points: np.ndarray) -> np.ndarray:
        """Joint angles along a sequence of fingertip targets, each warm-started from the last.

        Args:
            points: (K, 3) fingertip targets, closely spaced (a few mm apart).

        Returns:
            (K, 5) joint angles.

        Raises:
            ValueError: if a target cannot be reached within `IK_TOLERANCE` (out of reach or
                below the joint limits' workspace).
        """
        points = np.asarray(points, dtype=np.float64)
        out = np.empty((len(points), 5))
        q = None
        for k, pt in enumerate(points):
            q, res = self.solve_ik(pt, q, max_iter=200 if q is None else 20)
            if res > IK_TOLERANCE:
                raise ValueError(
                    f"push target {np.round(pt, 4).tolist()} is out of the arm's reach "
                    f"(IK residual {res * 1000:.1f} mm)"
                )
            out[k] = q
        return out
