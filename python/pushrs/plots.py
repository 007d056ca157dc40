"""Plots of prediction errors (matplotlib, Agg backend, written as PNG).

- :func:`fig6`: E against the number of learning samples (Fig. 6), with the paper's Table I
  figure for the learned polyflap as a reference line;
- :func:`error_over_time`: the mean distance between points on the simulated and the predicted
  object at each step of a trial, for several methods;
- :func:`per_trial_errors`: the distribution of E over the test trials, one box per method.

:func:`pushrs.experiments.run` writes all three (``fig6.png``, ``<name>-error-over-time.png``,
``<name>-per-trial.png``) through :func:`experiment_plots`.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence

import numpy as np

from pushrs._io import atomic_write
from pushrs.paper import PAPER_POLYFLAP_CM

__all__ = ["error_over_time", "experiment_plots", "fig6", "per_trial_errors", "pyplot", "save"]

#: One colour per method, the same in every plot.
COLOURS = {"poe": "C0", "poe-paper": "C1", "global": "C2", "local": "C3", "regression": "C4",
           "static": "C7"}


def pyplot():
    """`matplotlib.pyplot` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path) -> str:
    """Write `fig` to `path` as PNG, atomically, and close it; returns the path."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    pyplot().close(fig)
    atomic_write(path, lambda f: f.write(buf.getvalue()))
    return os.fspath(path)


def fig6(rows, path) -> str:
    """Fig. 6: E against learning samples per method, with the paper's reference; returns path.

    Args:
        rows: :class:`pushrs.experiments.Row` list from :func:`pushrs.experiments.run_fig6`.
        path: PNG file to write.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    n = [r.n_learning_samples for r in rows]
    for m in rows[0].results:
        e = [r.results[m].error_cm for r in rows]
        s = [r.results[m].error_sem_cm for r in rows]
        ax.errorbar(n, e, yerr=s, marker="o", capsize=3, label=m)
    ax.axhline(PAPER_POLYFLAP_CM, color="k", linestyle="--",
               label=f"paper, Table I: learned polyflap {PAPER_POLYFLAP_CM} cm")
    ax.set_xscale("log")
    ax.set_xlabel("learning samples")
    ax.set_ylabel("prediction error E [cm]")
    ax.set_title("Polyflap: error vs learning samples")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, path)


def error_over_time(distances: Mapping[str, np.ndarray], dt: float, path, *,
                    title: str = "Error over time within a trial") -> str:
    """Plot the mean point distance against time for each method; returns path.

    Args:
        distances: method -> (T,) distances of one trial, or (n_trials, T): the line is the
            mean over trials and the band the range between the lowest and highest trial. In
            metres (e.g. :func:`pushrs.metrics.point_distances`).
        dt: seconds between samples.
        path: PNG file to write.
        title: the plot's title.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for method, d in distances.items():
        d = np.atleast_2d(np.asarray(d, dtype=np.float64)) * 100
        t = np.arange(d.shape[1]) * dt
        colour = COLOURS.get(method)
        ax.plot(t, d.mean(axis=0), color=colour, label=method)
        if len(d) > 1:
            ax.fill_between(t, d.min(axis=0), d.max(axis=0), color=colour, alpha=0.12, lw=0)
    ax.set_xlabel("time in the trial [s]")
    ax.set_ylabel("mean distance of object points [cm]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, path)


def per_trial_errors(rows: Sequence, path, *, methods: Sequence[str] | None = None,
                     title: str = "Distribution of per-trial errors") -> str:
    """Box plots of E over the test trials, one box per method, one panel per row; returns path.

    Args:
        rows: :class:`pushrs.experiments.Row` list (each method's ``per_trial_cm``).
        path: PNG file to write.
        methods: methods to show, in order (default those of the first row).
        title: the figure's title.
    """
    plt = pyplot()
    methods = list(methods or rows[0].results)
    cols = min(len(rows), 3)
    n_rows = -(-len(rows) // cols)
    fig, axes = plt.subplots(n_rows, cols, figsize=(0.6 + max(2.4, 0.65 * len(methods)) * cols,
                                                   0.8 + 3.0 * n_rows),
                             dpi=120, squeeze=False, sharey=True)
    for ax, row in zip(axes.ravel(), rows):
        shown = [m for m in methods if m in row.results and row.results[m].per_trial_cm]
        data = [row.results[m].per_trial_cm for m in shown]
        box = ax.boxplot(data, patch_artist=True, widths=0.6, showmeans=True,
                         medianprops={"color": "k"},
                         meanprops={"marker": "D", "markerfacecolor": "w",
                                    "markeredgecolor": "k", "markersize": 4})
        for patch, m in zip(box["boxes"], shown):
            patch.set_facecolor(COLOURS.get(m, "C9"))
            patch.set_alpha(0.6)
        rng = np.random.default_rng(0)
        for i, d in enumerate(data, start=1):
            ax.plot(i + rng.uniform(-0.12, 0.12, len(d)), d, ".", color="k", ms=3, alpha=0.6)
        ax.set_xticks(range(1, len(shown) + 1), shown, rotation=35, ha="right", fontsize=8)
        ax.set_title(f"{row.predicted}\nlearned on {row.learned}, {row.n_learning_samples} "
                     "samples", fontsize=8)
        ax.grid(True, axis="y", alpha=0.3)
    for ax in axes.ravel()[len(rows):]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("E per trial [cm]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save(fig, path)


def experiment_plots(name: str, rows: Sequence, out_dir, *,
                     methods: Sequence[str] | None = None) -> dict[str, str]:
    """Write an experiment's plots to `out_dir`; returns {"per_trial": path, "over_time": path}.

    The per-trial distribution comes from every row; the error over time from the per-step errors
    that :func:`pushrs.experiments.evaluate` kept for the first test trials of the first row (of
    the largest learning set for Fig. 6). Rows without them (results written by older versions)
    get no error-over-time plot.
    """
    os.makedirs(out_dir, exist_ok=True)
    files = {"per_trial": per_trial_errors(
        rows, os.path.join(out_dir, f"{name}-per-trial.png"), methods=methods,
        title=f"{name}: E per test trial")}
    row = max(rows, key=lambda r: r.n_learning_samples) if name == "fig6" else rows[0]
    dist = {m: np.asarray(row.results[m].over_time_cm) / 100
            for m in (methods or row.results)
            if m in row.results and row.results[m].over_time_cm}
    if dist and row.dt is not None:
        n_trials = len(next(iter(dist.values())))
        label = (row.predicted if row.learned == row.predicted
                 else f"{row.learned} -> {row.predicted}")
        files["over_time"] = error_over_time(
            dist, row.dt, os.path.join(out_dir, f"{name}-error-over-time.png"),
            title=f"{label}: error over time ({n_trials} test trials)")
    return files


def reliability_diagram(curves: Mapping[str, Mapping[str, Mapping[str, float]]], path, *,
                        title: str = "Reliability of the final pose's central regions") -> str:
    """Observed coverage against the nominal level of central regions, one line per method and
    quantity; the diagonal is calibration. Returns the path.

    Args:
        curves: {method: {"position" | "yaw": {level (str): observed coverage}}}, e.g. the
            pooled ``coverage_position`` / ``coverage_yaw`` of ``pushrs experiment scores``.
        path: PNG file to write.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    ax.plot([0, 1], [0, 1], color="k", linestyle="--", linewidth=1, label="calibrated")
    for i, (method, by) in enumerate(curves.items()):
        for quantity, style in (("position", "-"), ("yaw", ":")):
            pts = by.get(quantity) or {}
            if not pts:
                continue
            lv = sorted(pts, key=float)
            ax.plot([float(v) for v in lv], [pts[v] for v in lv], style, marker="o",
                    color=f"C{i}", label=f"{method}, {quantity}")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("nominal level of the central region")
    ax.set_ylabel("fraction of test outcomes inside")
    ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, path)
