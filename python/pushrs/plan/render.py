"""Pictures of a closed-loop run: the executed pushes solid, each push's prediction as a ghost, the
goal as a green outline.

Needs an OpenGL backend (MUJOCO_GL=osmesa without a display), as `pushrs.render`.
"""

from __future__ import annotations

import os

import numpy as np

from pushrs import render
from pushrs.data import Trial
from pushrs.geometry import transform_points
from pushrs.plan.loop import RunResult
from pushrs.plan.suites import goal_pose
from pushrs.shapes import Shape, as_shape
from pushrs.sim.world import World

__all__ = ["GOAL_RGB", "predicted_track", "run_frames"]

#: Colour of the goal's outline.
GOAL_RGB = (20, 170, 40)


def predicted_track(result: RunResult) -> np.ndarray | None:
    """(N, 7) each executed push's predicted object poses, aligned with `result.object_pose`
    (a prediction shorter than its executed push holds its last pose); None without
    predictions (random pushes) or pushes."""
    if not result.trials or any(not p.predicted for p in result.plans):
        return None
    parts = []
    for trial, plan in zip(result.trials, result.plans):
        pred = plan.predicted[0]
        n = len(trial.object_pose)
        pad = np.repeat(pred[-1:], max(0, n - len(pred)), axis=0)
        parts.append(np.concatenate([pred, pad])[:n])
    return np.concatenate(parts)


def _goal_outline(frames: np.ndarray, shape: Shape, pose: np.ndarray, world: World,
                  camera) -> np.ndarray:
    from PIL import Image, ImageDraw
    from scipy.spatial import ConvexHull

    h, w = frames.shape[1:3]
    px = render.project(transform_points(pose, shape.hull_points), world, camera, w, h)
    px = px[np.all(np.isfinite(px), axis=1)]
    if len(px) < 3:
        return frames
    hull = px[ConvexHull(px).vertices]
    out = []
    for f in frames:
        img = Image.fromarray(f)
        ImageDraw.Draw(img).line([tuple(p) for p in np.vstack([hull, hull[:1]])], fill=GOAL_RGB,
                                 width=2)
        out.append(np.asarray(img))
    return np.stack(out)


def run_frames(result: RunResult, shape: Shape | str, start_pose: np.ndarray, *,
               step: int | None = None, stride: int = 1, width: int = 480, height: int = 360,
               title: str | None = None, out: str | os.PathLike[str] | None = None,
               fps: float = render.DEFAULT_FPS) -> np.ndarray:
    """Render a run: frames (F, H, W, 3), or one image (H, W, 3) for `step`.

    Args:
        result: the run.
        shape: its object.
        start_pose: (7,) the start (places a planar goal's outline at the start's tilt).
        step: one sample of the executed trajectory (negative counts back), else a video.
        stride, width, height, fps: as `pushrs.render.trial`.
        title: caption's first line.
        out: also write the image / video here (`pushrs.render.save`).

    Raises:
        ValueError: for a run with no executed push.
    """
    shape = as_shape(shape)
    if not result.trials:
        raise ValueError("result: no push was executed; nothing to render")
    dt = result.trials[0].dt
    trial = Trial(shape, result.finger_pose, result.object_pose, dt,
                  finger_radius=result.trials[0].finger_radius)
    pred = predicted_track(result)
    camera = render.frame_camera(trial, pred)
    gp = goal_pose(result.goal, start_pose) if result.goal is not None else None
    if gp is not None:  # frame the goal too
        both = Trial(shape, np.r_[trial.finger_pose, trial.finger_pose[-1:]],
                     np.r_[trial.object_pose, gp[None]], dt)
        camera = render.frame_camera(both, None if pred is None else np.r_[pred, gp[None]])
    frames = render.trial(trial, pred, step=step, stride=stride, width=width, height=height,
                          camera=camera, caption=title if title else True)
    if gp is not None:
        stack = frames[None] if frames.ndim == 3 else frames
        stack = _goal_outline(stack, shape, gp, World(shape), camera)
        frames = stack[0] if frames.ndim == 3 else stack
    if out is not None:
        render.save(frames, out, fps=fps)
    return frames
