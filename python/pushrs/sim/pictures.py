"""Redraw the documentation's pictures of the push world: `python -m pushrs.sim.pictures [DIR]`.

Writes DIR/world.png (a polyflap being pushed, seen from the side), DIR/world-presets.png (the
paper's ten objects) and DIR/frames.png (the frames of docs/frames.md, drawn with matplotlib from
a real `ProximityQuery`); DIR defaults to docs/img. The renders need an OpenGL backend:
MUJOCO_GL=osmesa on a machine without a display.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from pushrs.sim.render import default_camera, render_presets, render_trial, save_png
from pushrs.sim.trials import run_trial

__all__ = ["WORLD_PICTURE_SEED", "frames_diagram", "main"]

#: Seed of the polyflap trial drawn in world.png (a push with contact, object in the V pose).
WORLD_PICTURE_SEED = 11


def frames_diagram(path: str) -> None:
    """Draw the frames O, B, A, B^p, A^p for a finger touching a tilted box (side view, x-z plane).

    Everything is computed by the library (`ProximityQuery`, `local_frames`), so the picture shows
    the convention the code uses.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    from pushrs.geometry import ProximityQuery, local_frames, quat_to_mat
    from pushrs.shapes import box

    shape = box(0.16, 0.05, 0.12)
    tilt = np.radians(15.0)  # the box leans back 15 degrees about world y, resting on an edge
    q_obj = np.array([np.cos(tilt / 2), 0.0, np.sin(tilt / 2), 0.0])
    rot = quat_to_mat(q_obj)
    low = (shape.hull_points @ rot.T)[:, 2].min()
    obj = np.r_[0.31, 0.0, -low, q_obj]
    r = 0.015
    # The finger frame's z runs along the finger towards the tip, 30 degrees below horizontal.
    pitch = np.radians(120.0)
    finger = np.array([0.165, 0.0, 0.075, np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0])
    prox = ProximityQuery(shape, r).query(finger, obj)
    a_p, b_p = local_frames(prox, np.array([1.0, 0.0, 0.0]))
    corners = np.array([[-0.08, 0, -0.06], [0.08, 0, -0.06], [0.08, 0, 0.06], [-0.08, 0, 0.06]])
    world_c = corners @ rot.T + obj[:3]

    fig, ax = plt.subplots(figsize=(8, 4.4), dpi=120)
    ax.axhline(0.0, color="0.5", lw=1)
    ax.add_patch(Polygon(world_c[:, [0, 2]], closed=True, fc="#e8a050", ec="k", lw=1, alpha=0.85))
    ax.add_patch(Circle((finger[0], finger[2]), r, fc="#cc2020", ec="k", lw=1, alpha=0.85))
    ax.plot([finger[0], finger[0] - 0.06], [finger[2], finger[2] + 0.0346], color="#cc2020", lw=3)

    def frame(pose, label, length=0.035, dx=0.004, dz=-0.012):
        m = quat_to_mat(pose[3:])
        o = pose[:3]
        for axis, col in ((0, "#d62728"), (2, "#1f77b4")):
            d = m[:, axis] * length
            ax.annotate("", (o[0] + d[0], o[2] + d[2]), (o[0], o[2]),
                        arrowprops={"arrowstyle": "-|>", "color": col, "lw": 1.6})
            ax.text(o[0] + d[0] * 1.12, o[2] + d[2] * 1.12, "xz"[axis // 2], color=col,
                    fontsize=8, ha="center", va="center")
        ax.plot(o[0], o[2], "ko", ms=3)
        ax.text(o[0] + dx, o[2] + dz, label, fontsize=10)

    frame(np.r_[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], "O (world)", 0.04, 0.005, -0.015)
    frame(obj, "B (object)", 0.04, -0.035, -0.022)
    frame(finger, "A (finger)", 0.03, -0.065, -0.01)
    frame(b_p[0], "$B^p$", 0.035, 0.006, -0.014)
    frame(a_p[0], "$A^p$", 0.035, -0.006, 0.04)
    n = prox.normal[0]
    ax.annotate("", (b_p[0, 0] - 0.05 * n[0], b_p[0, 2] - 0.05 * n[2]), (b_p[0, 0], b_p[0, 2]),
                arrowprops={"arrowstyle": "-", "ls": ":", "color": "0.3"})
    ax.text(0.215, 0.005, "table z = 0", fontsize=8, color="0.4")
    ax.text(-0.015, 0.165,
            "side view (world x right, z up)\n"
            "$A^p$, $B^p$: z along the contact normal n (object $\\to$ finger),\n"
            "x along world up projected off n; y = z $\\times$ x (into the page here)",
            fontsize=8, va="top")
    ax.set_aspect("equal")
    ax.set_xlim(-0.02, 0.42)
    ax.set_ylim(-0.03, 0.17)
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world z (m)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(out_dir: str = "docs/img") -> None:
    """Draw world.png, world-presets.png and frames.png into `out_dir`."""
    os.makedirs(out_dir, exist_ok=True)
    frames_diagram(os.path.join(out_dir, "frames.png"))
    trial = run_trial("polyflap", WORLD_PICTURE_SEED)
    touching = np.nonzero(trial.proximity.distance < 1e-3)[0]
    step = int(touching[len(touching) // 3]) if len(touching) else trial.n_steps // 2
    cam = default_camera()
    cam.lookat[:] = (0.22, 0.0, 0.12)
    cam.distance = 0.95
    cam.azimuth = 65.0
    cam.elevation = -18.0
    save_png(render_trial(trial, step, width=960, height=720, camera=cam),
             os.path.join(out_dir, "world.png"))
    save_png(render_presets(), os.path.join(out_dir, "world-presets.png"))


if __name__ == "__main__":
    main(*sys.argv[1:2])
