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

from pushrs import metrics
from pushrs._io import atomic_write

__all__ = ["error_over_time", "experiment_plots", "fig6", "per_trial_errors", "step_errors"]

#: Test trials re-predicted for the error-over-time plot of an experiment (the first ones of its
#: test set, with the same seeds, so the curves are those of trials the table scored).
OVER_TIME_TRIALS = 3
#: One colour per method, the same in every plot.
COLOURS = {"poe": "C0", "poe-paper": "C1", "global": "C2", "local": "C3", "regression": "C4",
           "static": "C7"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    _pyplot().close(fig)
    atomic_write(path, lambda f: f.write(buf.getvalue()))
    return os.fspath(path)


def fig6(rows, path) -> str:
    """Fig. 6: E against learning samples per method, with the paper's reference; returns path.

    Args:
        rows: :class:`pushrs.experiments.Row` list from :func:`pushrs.experiments.run_fig6`.
        path: PNG file to write.
    """
    from pushrs.experiments import plot_fig6

    return plot_fig6(rows, path)


def step_errors(models: Mapping, test, *, seed: int = 0, n_trials: int | None = None,
                progress: bool = False) -> dict[str, np.ndarray]:
    """Per-step errors of each method on the first test trials, as the experiments score them.

    Predictions and attached points use the seeds of :func:`pushrs.experiments.evaluate`, so the
    curves belong to the same predictions as its table.

    Args:
        models: method name -> fitted predictor (:func:`pushrs.experiments.predictors`).
        test: a :class:`pushrs.Dataset` (or list of trials of one shape).
        seed: the experiment's seed.
        n_trials: how many of the first test trials (default all).
        progress: show a progress bar.

    Returns:
        method -> (n_trials, T) mean point distances in metres (trials of unequal length are
        cut to the shortest).
    """
    from tqdm.auto import tqdm

    from pushrs.experiments import _seed_for

    trials = list(test)[:n_trials]
    shape = trials[0].shape
    out = {}
    bar = tqdm(total=len(models) * len(trials), desc="errors over time", unit="trial",
               disable=not progress, leave=False)
    for method, model in models.items():
        rows = []
        for k, tr in enumerate(trials):
            pred = model.predict_trajectory(shape, tr.object_pose[0], tr.finger_pose,
                                            seed=_seed_for(seed, "predict", str(k)))
            rows.append(metrics.point_distances(shape, tr.object_pose, pred,
                                                seed=_seed_for(seed, "points", str(k))))
            bar.update()
        n = min(len(r) for r in rows)
        out[method] = np.stack([r[:n] for r in rows])
    bar.close()
    return out


def error_over_time(distances: Mapping[str, np.ndarray], dt: float, path, *,
                    title: str = "Error over time within a trial") -> str:
    """Plot the mean point distance against time for each method; returns path.

    Args:
        distances: method -> (T,) distances of one trial, or (n_trials, T): the line is the
            mean over trials and the band the range between the lowest and highest trial. In
            metres (e.g. :func:`pushrs.metrics.point_distances`, or :func:`step_errors`).
        dt: seconds between samples.
        path: PNG file to write.
        title: the plot's title.
    """
    plt = _pyplot()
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
    return _save(fig, path)


def per_trial_errors(rows: Sequence, path, *, methods: Sequence[str] | None = None,
                     title: str = "Distribution of per-trial errors") -> str:
    """Box plots of E over the test trials, one box per method, one panel per row; returns path.

    Args:
        rows: :class:`pushrs.experiments.Row` list (each method's ``per_trial_cm``).
        path: PNG file to write.
        methods: methods to show, in order (default those of the first row).
        title: the figure's title.
    """
    plt = _pyplot()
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
    return _save(fig, path)


def experiment_plots(name: str, rows: Sequence, out_dir, *, scale: str = "small", seed: int = 0,
                     methods: Sequence[str] | None = None, config: dict | None = None,
                     workers=None, progress: bool = True) -> dict[str, str]:
    """Write an experiment's plots to `out_dir`; returns {"per_trial": path, "over_time": path}.

    The per-trial distribution comes from the rows; the error over time re-predicts the first
    `OVER_TIME_TRIALS` test trials of the first row (of the largest learning set for Fig. 6),
    rebuilding its learning set from the experiment's seeds, as :mod:`pushrs.experiments` does.
    """
    from pushrs import sim
    from pushrs.experiments import SCALES, _seed_for, predictors

    os.makedirs(out_dir, exist_ok=True)
    files = {"per_trial": per_trial_errors(
        rows, os.path.join(out_dir, f"{name}-per-trial.png"), methods=methods,
        title=f"{name}: E per test trial")}
    sizes = SCALES[scale]
    row = max(rows, key=lambda r: r.n_learning_samples) if name == "fig6" else rows[0]
    n_learn = max(sizes.fig6_trials) if name == "fig6" else sizes.learn_trials
    learn = sim.collect(row.learned, n_learn, seed=_seed_for(seed, "learn", row.learned),
                        workers=workers, progress=progress)
    n_test = min(OVER_TIME_TRIALS, sizes.test_trials)
    # Collections are prefix-stable: the first n_test trials of the experiment's test set.
    test = sim.collect(row.predicted, n_test, seed=_seed_for(seed, "test", row.predicted),
                       workers=workers, progress=progress)
    models = predictors(learn, list(methods or row.results), config)
    dist = step_errors(models, test, seed=seed, progress=progress)
    label = (row.predicted if row.learned == row.predicted
             else f"{row.learned} -> {row.predicted}")
    files["over_time"] = error_over_time(
        dist, test[0].dt, os.path.join(out_dir, f"{name}-error-over-time.png"),
        title=f"{label}: error over time ({len(test)} test trials)")
    return files
