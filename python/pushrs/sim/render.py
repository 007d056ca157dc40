"""Offscreen pictures of the push world with MuJoCo's renderer.

Without a display set MUJOCO_GL=osmesa (Debian: libosmesa6) or egl *before* importing mujoco.
`python -m pushrs.sim.pictures [OUT_DIR]` redraws the README's pictures (docs/img/world.png and
docs/img/world-presets.png).
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from pushrs.data import Trial
from pushrs.shapes import PRESET_NAMES, Shape, as_shape
from pushrs.sim.params import PhysicsParams
from pushrs.sim.world import World

__all__ = ["check_gl", "default_camera", "render_presets", "render_scene", "render_trial", "save_png"]


def render_scene(
    shape: Shape | str | World,
    object_pose: np.ndarray | None = None,
    arm_qpos: np.ndarray | None = None,
    *,
    fingertip: np.ndarray | None = None,
    width: int = 960,
    height: int = 720,
    camera: str | mujoco.MjvCamera | None = None,
    physics: PhysicsParams | None = None,
    pusher=None,
) -> np.ndarray:
    """Render the world with the object at `object_pose` and the arm at `arm_qpos`.

    Args:
        shape: the object, a preset name, or a `World` to render as it is now.
        object_pose: (7,) object pose (default: resting upright 0.35 m in front of the arm).
        arm_qpos: (5,) joint angles; or give `fingertip` (3,) to place the fingertip there by IK.
        width, height: image size in pixels (at most 1600 x 1200).
        camera: a named camera of the world ("overview") or a `mujoco.MjvCamera`; default
            `default_camera()`, a three-quarter view of arm, finger and object.
        physics: parameters when building a new world.
        pusher: what the arm carries in a new world (`pushrs.pushers`; default: a sphere of
            `physics.finger_radius`).

    Returns:
        (height, width, 3) uint8 RGB image.

    Raises:
        RuntimeError: without a display when MUJOCO_GL is not set (MuJoCo would abort).
    """
    if isinstance(shape, World):
        world = shape
    else:
        world = World(as_shape(shape), physics, pusher=pusher)
        if object_pose is None:
            low = world.shape.hull_points[:, 2].min()
            object_pose = np.array([0.35, 0.0, -low, 1.0, 0.0, 0.0, 0.0])
        world.set_object_pose(object_pose)
        if fingertip is not None:
            arm_qpos, _ = world.solve_ik(np.asarray(fingertip, dtype=np.float64))
        world.set_arm(arm_qpos if arm_qpos is not None else np.zeros(5))
    if camera is None:
        camera = default_camera()
    check_gl()
    with mujoco.Renderer(world.model, height=height, width=width) as renderer:
        renderer.update_scene(world.data, camera=camera)
        return renderer.render().copy()


def check_gl() -> None:
    """Raise a RuntimeError saying how to render offscreen when there is no display and no
    MUJOCO_GL: without one, MuJoCo's default GLFW backend aborts the whole process on the
    second try."""
    if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY") and os.name == "posix":
        raise RuntimeError("no display: set MUJOCO_GL=osmesa (Debian: libosmesa6) or MUJOCO_GL=egl "
                           "before importing mujoco to render offscreen")


def default_camera() -> mujoco.MjvCamera:
    """A free camera looking at the workspace in front of the arm from the front left."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (0.22, 0.0, 0.14)
    cam.distance = 1.1
    cam.azimuth = -60.0
    cam.elevation = -22.0
    return cam


def save_png(image: np.ndarray, path: str | os.PathLike[str]) -> None:
    """Write an (H, W, 3) uint8 image as PNG (via imageio)."""
    import imageio.v3 as iio

    from pushrs._io import atomic_write

    atomic_write(path, lambda f: f.write(iio.imwrite("<bytes>", image, extension=".png")))


def render_trial(trial: Trial, step: int, *, physics: PhysicsParams | None = None,
                 **kwargs: object) -> np.ndarray:
    """Render sample `step` of a trial: the object at its pose, the arm placed by IK so that the
    fingertip is at the recorded finger position (the arm's pose during the trial, up to the
    servos' sub-millimetre tracking error).

    Args:
        trial: a `pushrs.Trial`.
        step: sample index in [0, trial.n_steps).
        physics: parameters of the world (default `PhysicsParams()` with the trial's finger radius).
        **kwargs: width, height, camera as for `render_scene`.

    Raises:
        IndexError: for a step out of range.
    """
    if not -trial.n_steps <= step < trial.n_steps:
        raise IndexError(f"step: {step} out of range for a trial of {trial.n_steps} samples")
    return render_scene(trial.shape, trial.object_pose[step], physics=physics,
                        pusher=trial.pusher, fingertip=trial.finger_pose[step, :3],
                        **kwargs)  # type: ignore[arg-type]


def render_presets(names: tuple[str, ...] = PRESET_NAMES, *, columns: int = 5, width: int = 320,
                   height: int = 240) -> np.ndarray:
    """A grid of pictures, one per preset, each resting upright in front of the arm.

    Returns:
        (rows * height, columns * width, 3) uint8 RGB image.
    """
    cam = default_camera()
    cam.lookat[:] = (0.33, 0.0, 0.06)
    cam.distance = 0.55
    cam.azimuth = -135.0
    cam.elevation = -25.0
    tiles = []
    for name in names:
        shape = as_shape(name)
        tip = np.array([0.2, -0.05, 0.05])
        tiles.append(render_scene(shape, fingertip=tip, width=width, height=height, camera=cam))
    rows = -(-len(tiles) // columns)
    out = np.full((rows * height, columns * width, 3), 255, np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, columns)
        out[r * height:(r + 1) * height, c * width:(c + 1) * width] = tile
    return out

