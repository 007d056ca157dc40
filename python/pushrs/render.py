"""Pictures and videos of a trial: the simulated object solid, the predicted one as a ghost.

The picture the paper uses to judge a prediction (Kopicki et al., Fig. 5): the object as the
simulation moved it, drawn solid (orange), and the object as the predictor expects it, drawn as a
translucent blue ghost at its predicted pose, with the arm placed by IK so that its fingertip is at
the recorded finger position. The camera frames the object's motion.

    >>> import pushrs.render                                             # doctest: +SKIP
    >>> pred = model.predict_trajectory(trial.shape, trial.object_pose[0], trial.finger_pose)
    >>> pushrs.render.trial(trial, pred, out="push.gif")                 # video
    >>> img = pushrs.render.trial(trial, pred, step=-1)                  # (H, W, 3) still

Without a display set MUJOCO_GL=osmesa (Debian: libosmesa6), or egl with a GPU, *before* mujoco is
imported. From the command line: ``pushrs render --shape polyflap --model m.npz --out push.gif``.
"""

from __future__ import annotations

import importlib.util
import math
import os
import warnings
from collections.abc import Sequence

import mujoco
import numpy as np

from pushrs import metrics
from pushrs._io import atomic_write
from pushrs.data import Trial, validate_poses
from pushrs.sim.params import PhysicsParams
from pushrs.sim.render import check_gl, default_camera
from pushrs.sim.world import GHOST_GROUP, World

__all__ = ["frame_camera", "project", "save", "trial"]

#: Largest image side (the world's offscreen buffer is 1600 x 1200).
MAX_WIDTH, MAX_HEIGHT = 1600, 1200
#: Frames per second of videos: a trial sampled every 0.1 s plays at real time with stride 1.
DEFAULT_FPS = 10
#: The camera keeps at least this distance (m) from what it frames, so the finger and the end of
#: the arm stay in the picture even when the object barely moves.
MIN_CAMERA_DISTANCE = 0.45
#: Colour and width (pixels) of the ghost's outline, drawn over everything so that the prediction
#: stays visible where the solid object hides it (the paper draws it as a wireframe).
OUTLINE_RGB = (20, 60, 235)
OUTLINE_WIDTH = 2
#: Colour and width of the outlines of trajectories drawn from the model's predictive
#: distribution (``samples=``): lighter than the prediction's, so that the spread reads as a haze
#: around it.
SAMPLE_RGB = (140, 170, 255)
SAMPLE_WIDTH = 1
#: Seconds the last frame of a GIF is held before it loops.
HOLD_LAST_S = 1.0
VIDEO_EXTS = (".gif", ".mp4")
IMAGE_EXTS = (".png", ".jpg", ".jpeg")


def frame_camera(trial: Trial, predicted_pose: np.ndarray | None = None, *,
                 azimuth: float = -150.0, elevation: float = -35.0) -> mujoco.MjvCamera:
    """A free camera looking at the region the object (and its prediction) sweeps in a trial.

    Args:
        trial: the trial.
        predicted_pose: (T, 7) predicted object poses, framed too (the part that stays within
            0.5 m of the simulated path; a prediction that runs away is not chased).
        azimuth, elevation: view direction in degrees (MuJoCo's convention); the default looks
            from in front of the arm and to its right, the arm reaching towards the camera.

    Returns:
        A `mujoco.MjvCamera` of type free.
    """
    pos = trial.object_pose[:, :3]
    if predicted_pose is not None:
        pred = np.asarray(predicted_pose, dtype=np.float64)[:, :3]
        near = np.linalg.norm(pred - pos[: len(pred)], axis=1) < 0.5
        pos = np.concatenate([pos, pred[near]])
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    size = float(np.max(trial.shape.extent))
    cam = default_camera()
    centre = (lo + hi) / 2
    cam.lookat[:] = (centre[0], centre[1], max(centre[2], size / 2))
    span = float(np.linalg.norm(hi[:2] - lo[:2]))
    cam.distance = max(MIN_CAMERA_DISTANCE, 1.6 * span + 3.0 * size)
    cam.azimuth = azimuth
    cam.elevation = elevation
    return cam


def project(points: np.ndarray, world: World, camera: mujoco.MjvCamera, width: int,
            height: int) -> np.ndarray:
    """Pixel coordinates of world points in a `width` x `height` picture of `world` seen by
    `camera` (as `trial` renders it).

    Args:
        points: (N, 3) world points.
        world: the world (its field of view and clipping distance are used).
        camera: a free `mujoco.MjvCamera` (e.g. from `frame_camera`).
        width, height: the picture's size.

    Returns:
        (N, 2) [column, row] pixel coordinates (row 0 at the top); NaN behind the camera.
    """
    scene = mujoco.MjvScene(world.model, maxgeom=200)
    mujoco.mjv_updateScene(world.model, world.data, mujoco.MjvOption(), mujoco.MjvPerturb(),
                           camera, mujoco.mjtCatBit.mjCAT_ALL, scene)
    # The scene holds two eyes ipd apart; a mono picture is rendered from their average.
    cam = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    fwd, up = np.asarray(cam.forward), np.asarray(cam.up)
    right = np.cross(fwd, up)
    rel = pts - np.asarray(cam.pos)
    z = rel @ fwd
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(z > 0, cam.frustum_near * (rel @ right) / z, np.nan)
        y = np.where(z > 0, cam.frustum_near * (rel @ up) / z, np.nan)
    bottom, top = cam.frustum_bottom, cam.frustum_top
    # A zero frustum width means "from the aspect ratio of the viewport" (mjr_render).
    half_w = cam.frustum_width / 2 if cam.frustum_width else (top - bottom) * width / height / 2
    left = cam.frustum_center - half_w
    col = (x - left) / (2 * half_w) * width
    row = (top - y) / (top - bottom) * height
    return np.column_stack([col, row])


class _Scene:
    """A world with a ghost, a renderer and a camera, drawing steps of one trial."""

    def __init__(self, trial: Trial, predicted: np.ndarray | None, width: int, height: int,
                 camera, physics: PhysicsParams | None,
                 samples: np.ndarray | None = None) -> None:
        if not (0 < width <= MAX_WIDTH and 0 < height <= MAX_HEIGHT):
            raise ValueError(f"width, height: expected at most {MAX_WIDTH} x {MAX_HEIGHT} "
                             f"pixels, got {width} x {height}")
        check_gl()
        self.trial = trial
        self.predicted = predicted
        self.samples = samples
        physics = physics or PhysicsParams()
        self.world = World(trial.shape, physics, ghost=predicted is not None,
                           pusher=trial.pusher)
        self.camera = frame_camera(trial, predicted) if camera is None else camera
        self.renderer = mujoco.Renderer(self.world.model, height=height, width=width)
        m = self.world.model
        self.ghost_geoms = np.array([g for g in range(m.ngeom)
                                     if m.geom_bodyid[g] == m.body("ghost").id]
                                    if predicted is not None else [], dtype=int)
        self.ghost_only = mujoco.MjvOption()
        self.ghost_only.geomgroup[:] = 0
        self.ghost_only.geomgroup[GHOST_GROUP] = 1
        self.ghost_only.sitegroup[:] = 0
        self._q: np.ndarray | None = None
        self._q_step = -10

    def close(self) -> None:
        self.renderer.close()

    def place(self, step: int) -> None:
        """Put object, ghost and arm where they are at sample `step`."""
        w = self.world
        tip = self.trial.finger_pose[step, :3]
        # Warm-start the IK from the previous step's solution when rendering in sequence.
        q0 = self._q if abs(step - self._q_step) <= 2 else None
        q, _ = w.solve_ik(tip, q0, max_iter=200 if q0 is None else 40)
        self._q, self._q_step = q, step
        w.set_arm(q)
        w.set_object_pose(self.trial.object_pose[step])
        if self.predicted is not None:
            w.set_ghost_pose(self.predicted[step])

    def draw(self, step: int, caption: str | None) -> np.ndarray:
        self.place(step)
        r = self.renderer
        r.update_scene(self.world.data, camera=self.camera)
        img = r.render().copy()
        if len(self.ghost_geoms):
            if self.samples is not None:
                # Each drawn trajectory's pose as an outline of the one ghost moved there.
                for traj in self.samples:
                    self.world.set_ghost_pose(traj[step])
                    img = _outline(img, self.ghost_mask(), SAMPLE_RGB, SAMPLE_WIDTH)
                self.world.set_ghost_pose(self.predicted[step])
            img = _outline(img, self.ghost_mask())
        return _caption(img, caption) if caption else img

    def ghost_mask(self) -> np.ndarray:
        """(H, W) bool: the ghost's silhouette, occluded parts included."""
        r = self.renderer
        r.update_scene(self.world.data, camera=self.camera, scene_option=self.ghost_only)
        r.enable_segmentation_rendering()
        try:
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
        return (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM) & np.isin(seg[..., 0], self.ghost_geoms)


def _outline(img: np.ndarray, mask: np.ndarray, rgb=OUTLINE_RGB,
             width: int = OUTLINE_WIDTH) -> np.ndarray:
    """Draw the boundary of `mask` over `img` in `rgb`, `width` pixels wide."""
    inner = mask.copy()
    for _ in range(width):
        shrunk = inner.copy()
        shrunk[1:] &= inner[:-1]
        shrunk[:-1] &= inner[1:]
        shrunk[:, 1:] &= inner[:, :-1]
        shrunk[:, :-1] &= inner[:, 1:]
        inner = shrunk
    out = img.copy()
    out[mask & ~inner] = rgb
    return out


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ImportError:  # pillow comes with imageio; without it, no caption
        return img
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    size = max(10, img.shape[0] // 24)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: fixed-size bitmap font
        font = ImageFont.load_default()
    x0, y0, x1, y1 = draw.multiline_textbbox((6, 4), text, font=font)
    draw.rectangle((x0 - 3, y0 - 2, x1 + 3, y1 + 2), fill=(255, 255, 255))
    draw.multiline_text((6, 4), text, fill=(20, 20, 20), font=font)
    return np.asarray(pil)


def _captions(tr: Trial, predicted: np.ndarray | None, steps: Sequence[int],
              title: str | None) -> list[str]:
    lines = []
    dist = None
    if predicted is not None:
        dist = metrics.point_distances(tr.shape, tr.object_pose, predicted, seed=0) * 100
    for s in steps:
        s = s % tr.n_steps
        text = f"t = {s * tr.dt:4.1f} s"
        if dist is not None:
            text += f"   error {dist[s]:4.1f} cm"
        head = title + "\n" if title else ""
        key = "\nsolid: simulation   blue: prediction" if predicted is not None else ""
        lines.append(head + text + key)
    return lines


def trial(tr: Trial, predicted_pose: np.ndarray | None = None, *, step: int | None = None,
          out: str | os.PathLike[str] | None = None, width: int = 480, height: int = 360,
          camera: mujoco.MjvCamera | None = None, stride: int = 1, fps: float = DEFAULT_FPS,
          caption: bool | str = True, physics: PhysicsParams | None = None,
          progress: bool = False, samples: np.ndarray | None = None) -> np.ndarray:
    """Render a trial, with its prediction as a ghost: one step as an image, or every step.

    Args:
        tr: the trial (`pushrs.Trial`; build one from your own arrays to render them).
        predicted_pose: (T, 7) predicted object poses [x, y, z, qw, qx, qy, qz], drawn as a
            translucent blue ghost; None draws the simulation alone.
        step: the sample to draw (negative counts from the end). Default: every `stride`-th
            sample (and the last) for a video, the last sample for an image file.
        out: write the result here: ``.png`` / ``.jpg`` (an image, of `step`), ``.gif`` or
            ``.mp4`` (a video; MP4 needs imageio-ffmpeg, else a GIF is written beside it with a
            warning, see `save`). None writes nothing.
        width, height: picture size in pixels (at most 1600 x 1200).
        camera: a `mujoco.MjvCamera` or a camera name of the world; default `frame_camera`.
        stride: draw every `stride`-th sample in a video.
        fps: frames per second of a video file.
        caption: True writes the time and the prediction's error (mean distance of points on
            the object, cm) in the corner; a string adds it as a title line; False draws none.
        physics: world parameters (default `PhysicsParams()` with the trial's finger radius).
        progress: show a progress bar over the frames.
        samples: (n, T, 7) trajectories drawn from the model's predictive distribution
            (:meth:`pushrs.PushPredictor.sample_trajectories`), each drawn as a light outline
            around the prediction's ghost; needs `predicted_pose`.

    Returns:
        (H, W, 3) uint8 image for a single step, else (F, H, W, 3) frames.

    Raises:
        TypeError: if `tr` is not a Trial.
        ValueError: for a `predicted_pose` of another length, a step out of range, an unknown
            file extension or a picture too large.
        RuntimeError: without a display when MUJOCO_GL is not set.
    """
    if not isinstance(tr, Trial):
        raise TypeError(f"trial: expected a pushrs.Trial, got {type(tr).__name__}")
    predicted = None
    if predicted_pose is not None:
        predicted = validate_poses("predicted_pose", predicted_pose)
        if predicted.shape != tr.object_pose.shape:
            raise ValueError(f"predicted_pose: expected shape {tr.object_pose.shape} like the "
                             f"trial's object poses, got {predicted.shape}")
    if samples is not None:
        if predicted is None:
            raise ValueError("samples: drawn as ghosts around the prediction; give "
                             "predicted_pose too")
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 3 or samples.shape[1:] != tr.object_pose.shape:
            raise ValueError(f"samples: expected shape (n, {tr.n_steps}, 7), got "
                             f"{samples.shape}")
        samples = np.array([validate_poses(f"samples[{i}]", x) for i, x in enumerate(samples)])
    if stride < 1:
        raise ValueError(f"stride: expected a positive integer, got {stride}")
    ext = os.path.splitext(os.fspath(out))[1].lower() if out is not None else None
    if ext is not None and ext not in VIDEO_EXTS + IMAGE_EXTS:
        raise ValueError(f"out: expected a .png, .jpg, .gif or .mp4 file, got {os.fspath(out)!r}")
    if step is None and ext in IMAGE_EXTS:
        step = -1
    if step is not None:
        if not -tr.n_steps <= step < tr.n_steps:
            raise ValueError(f"step: {step} out of range for a trial of {tr.n_steps} samples")
        steps = [step % tr.n_steps]
    else:
        steps = list(range(0, tr.n_steps, stride))
        if steps[-1] != tr.n_steps - 1:
            steps.append(tr.n_steps - 1)
    title = caption if isinstance(caption, str) else None
    texts = _captions(tr, predicted, steps, title) if caption else [None] * len(steps)
    from tqdm.auto import tqdm

    scene = _Scene(tr, predicted, width, height, camera, physics, samples)
    try:
        frames = np.stack([scene.draw(s, t) for s, t in tqdm(
            list(zip(steps, texts)), desc="render", unit="frame", leave=False,
            disable=not progress or len(steps) == 1)])
    finally:
        scene.close()
    result = frames[0] if step is not None else frames
    if out is not None:
        save(result, out, fps=fps)
    return result


def save(images: np.ndarray, out: str | os.PathLike[str], *, fps: float = DEFAULT_FPS) -> str:
    """Write an image (H, W, 3) or frames (F, H, W, 3) to `out` atomically; returns the path.

    ``.png`` / ``.jpg`` take an image (of frames, the last is written); ``.gif`` loops, holding
    the last frame `HOLD_LAST_S`; ``.mp4`` (H.264) needs the imageio-ffmpeg package: without it
    the video is written as GIF next to `out` (same name, ``.gif``) with a warning, and that path
    is returned.

    Raises:
        ValueError: for another extension.
    """
    import imageio.v3 as iio

    path = os.fspath(out)
    ext = os.path.splitext(path)[1].lower()
    arr = np.asarray(images, dtype=np.uint8)
    if ext in IMAGE_EXTS:
        img = arr[-1] if arr.ndim == 4 else arr
        data = iio.imwrite("<bytes>", img, extension=ext)
    elif ext in VIDEO_EXTS:
        frames = arr if arr.ndim == 4 else arr[None]
        if ext == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
            gif = os.path.splitext(path)[0] + ".gif"
            warnings.warn(f"out: MP4 needs the imageio-ffmpeg package (pip install "
                          f"imageio-ffmpeg); wrote a GIF instead: {gif}", stacklevel=2)
            path, ext = gif, ".gif"
        if ext == ".gif":
            hold = max(1, math.ceil(HOLD_LAST_S * fps))
            frames = np.concatenate([frames, np.repeat(frames[-1:], hold - 1, axis=0)])
            data = iio.imwrite("<bytes>", frames, extension=".gif", duration=1000.0 / fps,
                               loop=0)
        else:
            # FFMPEG writes to a named file: a temporary one beside `out`, renamed when complete.
            import imageio.v2 as iio2

            tmp = os.path.join(os.path.dirname(os.path.abspath(path)),
                               f".pushrs-{os.getpid()}-{os.path.basename(path)}")
            try:
                with iio2.get_writer(tmp, format="FFMPEG", mode="I", fps=fps,
                                     codec="libx264", macro_block_size=8) as w:
                    for f in frames:
                        w.append_data(f)
                os.replace(tmp, path)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
            return path
    else:
        raise ValueError(f"out: expected a .png, .jpg, .gif or .mp4 file, got {path!r}")
    atomic_write(path, lambda f: f.write(data))
    return path
