"""The real-data experiment: predict the MIT push dataset's real pushes (docs/real-data.md).

For each surface and shape of Zhou's evaluation records (`pushrs.datasets.mit_push_eval`, the
files of one probe speed, v10 by default), the pushes are split into learning and test pushes and
every method predicts each test push's end pose from its start pose and the probe's path:

- splits: ``random`` (a seeded permutation of the file's pushes, the first half learnt),
  ``order`` (the first half in record order learnt, the second predicted: the records walk round
  the object, so the test pushes touch sides no learning push touched), ``shape`` (per surface,
  learn on the other shapes' pushes and predict every push of the held-out one);
- methods (`METHODS`): ``poe`` (`pushrs.PushPredictor` with its defaults, each push a `Trial`
  of two poses), the learner on top of physics (``poe+LS residual``, ``poe+ellipsoid residual``,
  ``poe+poly4 residual``: `residual_trials`), our `LimitSurfacePredictor` (``limit surface``,
  its pusher friction fitted on the learning pushes), ``follow``, ``static``, and the files' own
  analytic predictions (``poly4``, ``ellipsoid``: Zhou's limit surfaces, fitted on each
  object's force-torque data).

Per row: the end pose's position error (mm, in the table plane) and angle error (deg, wrapped),
mean, standard error of the mean and median over the test pushes.

`zhou_run` (``pushrs experiment zhou``) does the same for the trajectories of Zhou, Hou & Mason
(ISRR 2017, `pushrs.datasets.zhou_isrr2017`): per support pattern, each log one `Trial`, learnt on
the logs of all start poses but one and predicting the held-out start pose's logs step by step
along their logged pusher path; E of eq. 15 (cm, `pushrs.metrics.trajectory_error`) per log.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from pushrs import se3
from pushrs._io import atomic_write_text
from pushrs.baselines.limit_surface import LimitSurfacePredictor, planar_error
from pushrs.data import Trial
from pushrs.datasets import (
    OBJECT_HEIGHT,
    ROD_RADIUS,
    ROD_SPACING,
    mit_push_eval,
    model_end_poses,
    zhou_isrr2017,
)

__all__ = [
    "CURVE_METHODS",
    "CURVE_SIZES",
    "LEARNT",
    "METHODS",
    "RESIDUALS",
    "RESIDUAL_CONFIG",
    "SPLITS",
    "VALIDATION_SEEDS",
    "ZHOU_LOGS",
    "ZHOU_METHODS",
    "Case",
    "curve",
    "load_cases",
    "main",
    "markdown",
    "plot_curve",
    "recompose",
    "residual_trials",
    "run",
    "split_indices",
    "validate",
    "zhou_folds",
    "zhou_main",
    "zhou_markdown",
    "zhou_run",
]

METHODS: tuple[str, ...] = ("poe", "poe+LS residual", "poe+LS expert",
                            "poe+ellipsoid residual", "poe+poly4 residual", "limit surface", "follow", "static", "poly4",
                            "ellipsoid")
#: Rows run only when asked for (`--methods`): "identified MuJoCo" replays each push in MuJoCo
#: with the table and finger frictions fitted on ten learning pushes' end poses
#: (`pushrs.baselines.identify.identify_friction_end_poses`; about a minute a file).
EXTRA_METHODS: tuple[str, ...] = ("identified MuJoCo",)
#: The residual rows and the physics prediction each learns the correction of.
RESIDUALS: dict[str, str] = {"poe+LS residual": "limit surface",
                             "poe+ellipsoid residual": "ellipsoid",
                             "poe+poly4 residual": "poly4"}
#: The rows that learn from the learning pushes (beside the limit surface's one friction).
LEARNT: tuple[str, ...] = ("poe", *RESIDUALS, "poe+LS expert")
SPLITS: tuple[str, ...] = ("random", "order", "shape")
#: The residual learner's settings that differ from `PushPredictor`'s defaults: its "object"
#: is the physics prediction's correction, not a body the probe touches, so the switches that
#: keep the predicted body out of the probe (and the shortcut that keeps a resting body still)
#: would undo the correction.
RESIDUAL_CONFIG = {"contact_constraint": "off", "rest_shortcut": False}
#: Density (kg/m^3) of the MIT objects in the identified-MuJoCo replay: stainless steel.
MUJOCO_DENSITY = 7900.0
#: At most this many learning pushes (a seeded subsample) fit the limit surface's one friction
#: coefficient: the leave-one-shape-out split learns from about 2,800, and the fitted value
#: settles well before that.
LS_FIT_MAX = 600
#: The folder of the records inside the data folder (docs/real-data.md).
RECORDS = os.path.join("mit-push-eval", "motion_model_eval_logs")


@dataclass
class Case:
    """One surface and shape: its pushes, and both analytic models' end poses.

    Attributes:
        surface, shape: the file's surface and shape names.
        trials: the pushes (from the poly4 file; the quadratic file holds the same ones).
        poly4, ellipsoid: (N, 7) the files' poly4 and quadratic end poses.
        mu: the pusher friction the files' models used.
    """

    surface: str
    shape: str
    trials: list[Trial]
    poly4: np.ndarray
    ellipsoid: np.ndarray
    mu: float

    def subset(self, idx) -> tuple[list[Trial], dict[str, np.ndarray]]:
        """The pushes at the indices `idx` and the files' end poses of them (``predict``'s
        trials and models)."""
        return ([self.trials[i] for i in idx],
                {"poly4": self.poly4[idx], "ellipsoid": self.ellipsoid[idx]})


def _errors_at(case: Case, learn_idx, test_idx, methods, seed: int) -> dict[str, tuple]:
    """Each method's (position, angle) errors on the pushes `test_idx` of `case` after learning
    on its pushes `learn_idx`."""
    pred, _ = predict(*case.subset(learn_idx), *case.subset(test_idx), methods, seed)
    truth = np.stack([case.trials[i].object_pose[-1] for i in test_idx])
    return {m: planar_error(pred[m], truth) for m in methods}


def _pooled(errors: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """The (position, angle) errors of several sets, concatenated."""
    return (np.concatenate([e[0] for e in errors]), np.concatenate([e[1] for e in errors]))


def _records_folder(path: str) -> str:
    inner = os.path.join(path, RECORDS)
    return inner if os.path.isdir(inner) else path


def load_cases(path: str | os.PathLike[str], *, velocity: float = 10) -> list[Case]:
    """The cases of a records folder (or a data folder holding `RECORDS`), sorted by surface and
    shape, each pairing its poly4 and quadratic file.

    Raises:
        FileNotFoundError: if `path` does not exist.
        DatasetFormatError: for an unreadable file (`pushrs.datasets.mit_push_eval`).
        ValueError: if a shape's poly4 and quadratic files do not hold the same pushes, or a
            file has no partner.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"--data: {path!r} does not exist")
    every = mit_push_eval(_records_folder(path), velocity=velocity)
    pairs: dict[tuple[str, str], dict[str, object]] = {}
    for data in every.values():
        c = data.config
        pairs.setdefault((c["surface"], c["shape"]), {})[c["model"]] = data
    cases = []
    for (surface, shape), models in sorted(pairs.items()):
        if set(models) != {"poly4", "quadratic"}:
            raise ValueError(f"--data: {surface}/{shape} has only a {', '.join(models)} file")
        poly, quad = models["poly4"], models["quadratic"]
        a = np.stack([t.object_pose for t in poly])
        b = np.stack([t.object_pose for t in quad])
        if a.shape != b.shape or not np.allclose(a, b, atol=1e-9):
            raise ValueError(f"--data: {surface}/{shape}: the poly4 and quadratic files hold "
                             "different pushes")
        cases.append(Case(surface, shape, list(poly), model_end_poses(poly),
                          model_end_poses(quad), float(poly.config["mu"])))
    return cases


def split_indices(n: int, split: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Learning and test indices of `n` pushes: ``random`` halves of a permutation seeded by
    `seed`, or ``order`` (the first half in record order learnt)."""
    if split == "random":
        perm = np.random.default_rng(seed).permutation(n)
    elif split == "order":
        perm = np.arange(n)
    else:
        raise ValueError(f"split: expected 'random' or 'order', got {split!r}")
    return perm[: n // 2], perm[n // 2:]


def residual_trials(trials, physics_ends: np.ndarray) -> list[Trial]:
    """Trials whose end pose is replaced by ``start (physics_end^-1 true_end)``: the object-frame
    motion a `PushPredictor` learns from each (``start^-1 end``) is then the truth's correction
    of the physics prediction, in the frame of the predicted end pose."""
    out = []
    for t, phys in zip(trials, physics_ends):
        b = t.object_pose
        end = se3.compose(b[0], se3.relative(phys, b[-1]))
        out.append(Trial(t.shape, t.finger_pose, np.stack([b[0], end]), t.dt, meta=t.meta,
                         pusher=t.pusher))
    return out


def recompose(starts: np.ndarray, physics_ends: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """(N, 7) end poses ``physics_end (start^-1 predicted)``: a residual learner's predictions
    (`residual_trials`) put back on the physics prediction."""
    return se3.compose(physics_ends, se3.relative(starts, predicted))


def _ends(model, shape, trials, seed: int) -> np.ndarray:
    b = np.stack([t.object_pose[0] for t in trials])
    f = np.stack([t.finger_pose for t in trials])
    if hasattr(model, "predict_trajectories"):
        return np.asarray(model.predict_trajectories(shape, b, f, seed=seed))[:, -1]
    return np.stack([model.predict_trajectory(shape, bi, fi, seed=seed)[-1]
                     for bi, fi in zip(b, f)])


def predict(learn: list[Trial], learn_models: dict[str, np.ndarray], test: list[Trial],
            test_models: dict[str, np.ndarray], methods=METHODS, seed: int = 0,
            ) -> tuple[dict[str, np.ndarray], dict]:
    """Each method's (N_test, 7) predicted end poses of `test` (one shape) after learning on
    `learn` (any shapes); `learn_models` / `test_models` hold the files' ``poly4`` and
    ``ellipsoid`` end poses of each set. Returns the predictions and the fitted settings."""
    from pushrs.baselines import FollowPredictor
    from pushrs.model import PushPredictor

    shape = test[0].shape
    starts = np.stack([t.object_pose[0] for t in test])
    out: dict[str, np.ndarray] = {}
    info: dict = {}
    ls = None
    if {"limit surface", "poe+LS residual", "poe+LS expert"} & set(methods):
        fit_on = learn
        if len(learn) > LS_FIT_MAX:
            pick = np.sort(np.random.default_rng(seed).choice(len(learn), LS_FIT_MAX, False))
            fit_on = [learn[i] for i in pick]
        ls = LimitSurfacePredictor().fit(fit_on)
        info["ls_mu"] = ls.mu
        test_models = {**test_models, "limit surface": ls.end_poses(test)}
    for m in methods:
        if m == "poe":
            out[m] = _ends(PushPredictor(seed=seed).fit(learn), shape, test, seed)
        elif m in ("poe+LS residual", "poe+LS expert"):
            # The limit surface in the product (pushrs.model.physics), fitted above.
            mode = "residual" if m == "poe+LS residual" else "expert"
            model = PushPredictor(physics=ls, physics_mode=mode, fit_physics=False, seed=seed,
                                  **(RESIDUAL_CONFIG if mode == "residual" else {})).fit(learn)
            out[m] = _ends(model, shape, test, seed)
        elif m in RESIDUALS:
            phys = RESIDUALS[m]
            model = PushPredictor(seed=seed, **RESIDUAL_CONFIG).fit(
                residual_trials(learn, learn_models[phys]))
            out[m] = recompose(starts, test_models[phys], _ends(model, shape, test, seed))
        elif m == "limit surface":
            out[m] = test_models[m]
        elif m == "follow":
            out[m] = _ends(FollowPredictor().fit(learn), shape, test, seed)
        elif m == "static":
            out[m] = starts.copy()
        elif m in ("poly4", "ellipsoid"):
            out[m] = test_models[m]
        elif m == "identified MuJoCo":
            from pushrs.baselines.identify import identify_friction_end_poses, replay_end_poses
            from pushrs.sim.params import PhysicsParams

            steel = PhysicsParams(object_density=MUJOCO_DENSITY)
            params, record = identify_friction_end_poses(learn, physics=steel,
                                                         return_record=True)
            info["mujoco_friction"] = [record["table_friction"], record["finger_friction"]]
            out[m] = replay_end_poses(test, params)
        else:
            raise ValueError(f"methods: unknown method {m!r}; expected some of {METHODS}")
    return out, info


def _summary(d: np.ndarray, a: np.ndarray) -> dict:
    n = len(d)
    se = (lambda x: float(np.std(x, ddof=1) / math.sqrt(n)) if n > 1 else float("nan"))
    dm, ad = d * 1e3, np.degrees(a)
    return {"n": n, "pos_mm": float(dm.mean()), "pos_se_mm": se(dm),
            "pos_median_mm": float(np.median(dm)), "angle_deg": float(ad.mean()),
            "angle_se_deg": se(ad), "angle_median_deg": float(np.median(ad))}


def _jobs(cases: list[Case], split: str, seed: int):
    """(surface, shape, learn trials, learn models, test trials, test models) of a split."""
    for c in cases:
        if split == "shape":
            others = [o for o in cases if o.surface == c.surface and o.shape != c.shape]
            learn = [t for o in others for t in o.trials]
            lm = {k: np.concatenate([getattr(o, k) for o in others])
                  for k in ("poly4", "ellipsoid")}
            yield c, learn, lm, c.trials, {"poly4": c.poly4, "ellipsoid": c.ellipsoid}
            continue
        li, ti = split_indices(len(c.trials), split, seed)
        yield (c, *c.subset(li), *c.subset(ti))


def run(path, *, split: str = "random", seed: int = 0, methods=METHODS, velocity: float = 10,
        progress: bool = True) -> dict:
    """Run one split on the records under `path`; returns {"rows", "beats_poly4", "seconds",
    "meta"}: a row per file and method (and pooled over the files, shape "all"), and for each
    learnt method the number of files on which it is below poly4 in both mean errors."""
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    bad = [m for m in methods if m not in METHODS + EXTRA_METHODS]
    if bad:
        raise ValueError(f"methods: unknown {bad[0]!r}; expected some of {METHODS}")
    t0 = time.perf_counter()
    cases = load_cases(path, velocity=velocity)
    rows: list[dict] = []
    errors: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {m: [] for m in methods}
    for c, learn, lm, test, tm in _jobs(cases, split, seed):
        t1 = time.perf_counter()
        pred, info = predict(learn, lm, test, tm, methods, seed)
        truth = np.stack([t.object_pose[-1] for t in test])
        for m in methods:
            d, a = planar_error(pred[m], truth)
            errors[m].append((d, a))
            rows.append({"split": split, "surface": c.surface, "shape": c.shape, "method": m,
                         "n_learn": len(learn), **_summary(d, a), **info})
        if progress:
            best = {m: f"{rows[-len(methods) + i]['pos_mm']:.2f}" for i, m in enumerate(methods)}
            print(f"{split} {c.surface}/{c.shape}: {best} ({time.perf_counter() - t1:.1f} s)",
                  file=sys.stderr)
    for m in methods:
        d, a = _pooled(errors[m])
        rows.append({"split": split, "surface": "all", "shape": "all", "method": m,
                     "n_learn": None, **_summary(d, a)})
    beats = {}
    if "poly4" in methods:
        ref = {(r["surface"], r["shape"]): r for r in rows if r["method"] == "poly4"}
        for m in methods:
            if m in LEARNT or m == "limit surface":
                beats[m] = sum(1 for r in rows if r["method"] == m and r["shape"] != "all"
                               and r["pos_mm"] < ref[(r["surface"], r["shape"])]["pos_mm"]
                               and r["angle_deg"] < ref[(r["surface"], r["shape"])]["angle_deg"])
    meta = {"split": split, "seed": seed, "velocity": velocity, "methods": list(methods),
            "files": len(cases), "object_height": OBJECT_HEIGHT,
            "residual_config": RESIDUAL_CONFIG, "ls_fit_max": LS_FIT_MAX}
    return {"rows": rows, "beats_poly4": beats, "seconds": time.perf_counter() - t0,
            "meta": meta}


#: Seeds of the validation splits inside each learning set (the brief's validation seeds).
VALIDATION_SEEDS = (1001, 1002, 1003)


def validate(path, *, split: str = "random", seed: int = 0, methods=LEARNT[1:],
             seeds=VALIDATION_SEEDS, velocity: float = 10) -> dict[str, dict]:
    """Score `methods` without touching a test push: each file's learning pushes of `split`
    (``random`` or ``order``, seeded by `seed`) are split again into random halves, one per
    seed of `seeds`, learnt on one and scored on the other. Returns, per method, the pooled
    mean errors ({"pos_mm", "angle_deg", "n"}) over every file and seed."""
    cases = load_cases(path, velocity=velocity)
    errs: dict[str, list] = {m: [] for m in methods}
    for c in cases:
        li, _ = split_indices(len(c.trials), split, seed)
        for vs in seeds:
            perm = np.random.default_rng(vs).permutation(len(li))
            a, b = li[perm[: len(li) // 2]], li[perm[len(li) // 2:]]
            for m, e in _errors_at(c, a, b, methods, seed).items():
                errs[m].append(e)
    out = {}
    for m in methods:
        d, a = _pooled(errs[m])
        out[m] = {"n": len(d), "pos_mm": float(d.mean() * 1e3),
                  "angle_deg": float(np.degrees(a.mean()))}
    return out


#: Learning pushes per file of the learning curve (`curve`); None: the whole learning half.
CURVE_SIZES = (10, 20, 40, 80, None)
#: The methods of the learning curve by default.
CURVE_METHODS = ("poe", "poe+poly4 residual", "poe+LS residual", "limit surface", "poly4")


def curve(path, *, sizes=CURVE_SIZES, seed: int = 0, methods=CURVE_METHODS,
          velocity: float = 10, progress: bool = True) -> dict:
    """The pooled errors against the number of learning pushes: per file, the random split's
    test half is predicted after learning on the first k pushes of its (randomly ordered)
    learning half, for each k of `sizes`. Returns {"sizes": [...], "rows": [...], "meta"}."""
    cases = load_cases(path, velocity=velocity)
    rows = []
    for k in sizes:
        errs: dict[str, list] = {m: [] for m in methods}
        for c in cases:
            li, ti = split_indices(len(c.trials), "random", seed)
            li = li if k is None else li[:k]
            for m, e in _errors_at(c, li, ti, methods, seed).items():
                errs[m].append(e)
        n_learn = int(np.mean([len(c.trials) // 2 if k is None else min(k, len(c.trials) // 2)
                               for c in cases]))
        for m in methods:
            d, a = _pooled(errs[m])
            rows.append({"learning_pushes": n_learn, "all": k is None, "method": m,
                         **_summary(d, a)})
        if progress:
            print(f"curve: {n_learn} learning pushes a file done", file=sys.stderr)
    return {"rows": rows, "meta": {"seed": seed, "velocity": velocity, "methods": list(methods),
                                   "sizes": [k for k in sizes]}}


def plot_curve(result: dict, path) -> str:
    """Position and angle error against learning pushes, one line per method; returns path."""
    from pushrs.plots import pyplot
    from pushrs.plots import save as save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
    for ax, (key, se, unit) in zip(axes, (("pos_mm", "pos_se_mm", "position error [mm]"),
                                          ("angle_deg", "angle_se_deg", "angle error [deg]"))):
        for m in result["meta"]["methods"]:
            rs = [r for r in result["rows"] if r["method"] == m]
            x = [r["learning_pushes"] for r in rs]
            style = {"linestyle": "--", "color": "k"} if m == "poly4" else {"marker": "o"}
            ax.errorbar(x, [r[key] for r in rs], yerr=[r[se] for r in rs], capsize=3,
                        label=m if m != "poly4" else "poly4 (the files' model)", **style)
        ax.set_xscale("log")
        ax.set_xlabel("learning pushes per file")
        ax.set_ylabel(f"end pose {unit}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("MIT pushes, random halves: error against the number of learning pushes",
                 fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def markdown(result: dict) -> str:
    """A Markdown table of a `run`: per file, position then angle error (mean ± s.e.) of each
    method, the pooled row last; then the files each learnt method beats poly4 on."""
    rows = result["rows"]
    methods = result["meta"]["methods"]
    keys = list(dict.fromkeys((r["surface"], r["shape"]) for r in rows))
    by = {(r["surface"], r["shape"], r["method"]): r for r in rows}
    lines = ["| surface | shape | " + " | ".join(methods) + " |",
             "|---|---|" + "---|" * len(methods)]
    for s, sh in keys:
        cells = []
        for m in methods:
            r = by[(s, sh, m)]
            cells.append(f"{r['pos_mm']:.2f} ± {r['pos_se_mm']:.2f} mm, "
                         f"{r['angle_deg']:.2f} ± {r['angle_se_deg']:.2f}°")
        name = ("**pooled**", f"**{rows[-1]['n']} pushes**") if s == "all" else (s, sh)
        lines.append(f"| {name[0]} | {name[1]} | " + " | ".join(cells) + " |")
    med = {m: by[("all", "all", m)] for m in methods}
    lines.append("| pooled | median | " + " | ".join(
        f"{med[m]['pos_median_mm']:.2f} mm, {med[m]['angle_median_deg']:.2f}°" for m in methods)
        + " |")
    n_files = len(keys) - 1
    beats = ", ".join(f"{m} {k}/{n_files}" for m, k in result["beats_poly4"].items())
    return "\n".join(lines) + f"\n\nFiles below poly4 in both mean errors: {beats}.\n"


def _csv(rows: list[dict]) -> str:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def save(result: dict, out_dir) -> dict[str, str]:
    """Write `mit_{split}.json`, `.csv` and `.md` into `out_dir` (created), atomically."""
    os.makedirs(out_dir, exist_ok=True)
    stem = os.path.join(os.fspath(out_dir), f"mit_{result['meta']['split']}")
    files = {"json": stem + ".json", "csv": stem + ".csv", "md": stem + ".md"}
    atomic_write_text(files["json"], json.dumps(result, indent=1, allow_nan=True))
    atomic_write_text(files["csv"], _csv(result["rows"]))
    atomic_write_text(files["md"], markdown(result))
    return files


def main(argv=None) -> int:
    """``pushrs experiment mit --data PATH [--split ...] [--seed N] [--out DIR]``."""
    p = argparse.ArgumentParser(
        prog="pushrs experiment mit",
        description="Predict the MIT push dataset's real pushes from Zhou's evaluation records "
                    "(docs/real-data.md): per surface and shape, learn on some pushes and "
                    "predict the others' end poses.")
    p.add_argument("--data", required=True,
                   help="the data folder (holding mit-push-eval/motion_model_eval_logs) or the "
                        "records folder itself")
    p.add_argument("--split", choices=SPLITS + ("all",), default="random",
                   help="random halves, record order, leave-one-shape-out, or all three "
                        "(default: random)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random halves and the "
                   "predictors (default: 0)")
    p.add_argument("--velocity", type=float, default=10, help="probe speed of the files in "
                   "mm/s (default: 10)")
    p.add_argument("--methods", nargs="+", choices=METHODS + EXTRA_METHODS, default=None,
                   help="default: all; with --validate the residual rows; with --curve "
                        + ", ".join(CURVE_METHODS))
    p.add_argument("--out", default="out", help="folder for JSON, CSV and Markdown "
                   "(default: out)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--validate", action="store_true",
                   help="instead, score the methods on validation halves of each file's "
                        "learning pushes (seeds 1001-1003; random or order split)")
    p.add_argument("--curve", action="store_true",
                   help="instead, the pooled errors against the number of learning pushes "
                        "(random halves; writes mit_curve.json, .md and .png)")
    args = p.parse_args(argv)
    try:
        if args.curve:
            methods = args.methods or CURVE_METHODS
            res = curve(args.data, seed=args.seed, methods=methods, velocity=args.velocity,
                        progress=not args.no_progress)
            os.makedirs(args.out, exist_ok=True)
            stem = os.path.join(args.out, "mit_curve")
            lines = ["| learning pushes | " + " | ".join(methods) + " |",
                     "|---|" + "---|" * len(methods)]
            for n in dict.fromkeys(r["learning_pushes"] for r in res["rows"]):
                by = {r["method"]: r for r in res["rows"] if r["learning_pushes"] == n}
                lines.append(f"| {n} | " + " | ".join(
                    f"{by[m]['pos_mm']:.2f} mm, {by[m]['angle_deg']:.2f}°" for m in methods)
                    + " |")
            atomic_write_text(stem + ".json", json.dumps(res, indent=1))
            atomic_write_text(stem + ".md", "\n".join(lines) + "\n")
            plot_curve(res, stem + ".png")
            print("\n".join(lines))
            print(f"wrote {stem}.json, {stem}.md, {stem}.png")
            return 0
        if args.validate:
            split = "random" if args.split == "all" else args.split
            if split == "shape":
                raise ValueError("--validate: with --split random or order")
            scores = validate(args.data, split=split, seed=args.seed,
                              methods=args.methods or LEARNT[1:], velocity=args.velocity)
            print(f"mit, validation halves of the {split} split's learning pushes "
                  f"(seeds {', '.join(map(str, VALIDATION_SEEDS))}), pooled mean errors:")
            for m, r in scores.items():
                print(f"  {m}: {r['pos_mm']:.2f} mm, {r['angle_deg']:.2f} deg ({r['n']} pushes)")
            return 0
        for split in SPLITS if args.split == "all" else (args.split,):
            result = run(args.data, split=split, seed=args.seed, methods=args.methods or METHODS,
                         velocity=args.velocity, progress=not args.no_progress)
            files = save(result, args.out)
            print(f"mit, split {split}, seed {args.seed}: end-pose error, mean ± s.e.")
            print(markdown(result))
            print(f"wall time {result['seconds']:.0f} s; wrote " + ", ".join(files.values()))
    except (ValueError, OSError) as exc:
        print(f"pushrs: error: {exc}", file=sys.stderr)
        return 2
    return 0


# ---------------------------------------------------------------------------- Zhou ISRR 2017

#: The methods of the trajectory experiment: `PushPredictor` on the rods' plate, the two-rod
#: `LimitSurfacePredictor` (friction fitted on the learning logs), `FollowPredictor`, static.
ZHOU_METHODS: tuple[str, ...] = ("poe", "poe+LS residual", "poe+LS expert", "limit surface",
                                 "follow", "static")
#: The logs' folder inside the data folder (docs/real-data.md).
ZHOU_LOGS = os.path.join("zhou-isrr2017", "robot_exp_logs")


def zhou_folds(path, **reader) -> list[tuple[str, str, list[Trial], list[Trial]]]:
    """(support, held-out start pose, learning logs, test logs) per support pattern and start
    pose: learn on the logs of the other start poses of the same support, predict the held-out
    one's. `path`: the data folder (holding `ZHOU_LOGS`) or any folder `zhou_isrr2017` reads;
    `reader`: its keyword arguments.

    Raises:
        FileNotFoundError: if `path` does not exist.
        ValueError: if a support pattern has fewer than two start poses.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"--data: {path!r} does not exist")
    inner = os.path.join(path, ZHOU_LOGS)
    groups = zhou_isrr2017(inner if os.path.isdir(inner) else path, **reader)
    folds = []
    for support, data in groups.items():
        starts = sorted({t.meta["start"] for t in data})
        if len(starts) < 2:
            raise ValueError(f"--data: support {support!r} has {len(starts)} start pose(s); "
                             "the folds need two or more")
        for held in starts:
            folds.append((support, held, [t for t in data if t.meta["start"] != held],
                          [t for t in data if t.meta["start"] == held]))
    return folds


def _zhou_summary(e_cm: np.ndarray) -> dict:
    n = len(e_cm)
    return {"n": n, "E_cm": float(e_cm.mean()),
            "E_se_cm": float(np.std(e_cm, ddof=1) / math.sqrt(n)) if n > 1 else float("nan"),
            "E_median_cm": float(np.median(e_cm))}


def zhou_run(path, *, methods=ZHOU_METHODS, seed: int = 0, spacing: float = ROD_SPACING,
             radius: float = ROD_RADIUS, progress: bool = True, **reader) -> dict:
    """Run the trajectory experiment (module doc); returns {"rows", "seconds", "meta"}: a row per
    fold (support, held-out start) and method with E of eq. 15 (cm) over the held-out logs, and
    a pooled row per method (support "all")."""
    from pushrs.baselines import FollowPredictor
    from pushrs.metrics import trajectory_error
    from pushrs.model import PushPredictor

    bad = [m for m in methods if m not in ZHOU_METHODS]
    if bad:
        raise ValueError(f"methods: unknown {bad[0]!r}; expected some of {ZHOU_METHODS}")
    t0 = time.perf_counter()
    folds = zhou_folds(path, spacing=spacing, radius=radius, **reader)
    rows: list[dict] = []
    pooled: dict[str, list[float]] = {m: [] for m in methods}
    for support, held, learn, test in folds:
        t1 = time.perf_counter()
        info: dict = {}
        ls = None
        if {"limit surface", "poe+LS residual", "poe+LS expert"} & set(methods):
            ls = LimitSurfacePredictor(spacing=spacing, radius=radius).fit(learn)
            info["ls_mu"] = ls.mu
        for m in methods:
            if m == "limit surface":
                preds = ls.trajectories(test)
            elif m in ("poe+LS residual", "poe+LS expert"):
                # The two-rod limit surface in the product, step by step (pushrs.model.physics).
                mode = "residual" if m == "poe+LS residual" else "expert"
                model = PushPredictor(physics=ls, physics_mode=mode, fit_physics=False,
                                      seed=seed).fit(learn)
                preds = [model.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose,
                                                  seed=seed, jumps=_jumps(t)) for t in test]
            elif m == "static":
                preds = [np.repeat(t.object_pose[:1], t.n_steps, axis=0) for t in test]
            else:
                model = (PushPredictor(seed=seed) if m == "poe" else FollowPredictor()).fit(learn)
                preds = [model.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose,
                                                  seed=seed) for t in test]
            e = np.array([trajectory_error(t.shape, t.object_pose, p) * 100
                          for t, p in zip(test, preds)])
            pooled[m].extend(e.tolist())
            rows.append({"support": support, "held_out": held, "method": m,
                         "n_learn": len(learn), **_zhou_summary(e), "E_per_log_cm": e.tolist()})
        for r in rows[-len(methods):]:
            r.update(info)
        if progress:
            cells = ", ".join(f"{r['method']} {r['E_cm']:.2f}" for r in rows[-len(methods):])
            print(f"zhou {support} held out {held}: {cells} cm ({time.perf_counter() - t1:.0f} s)",
                  file=sys.stderr)
    for m in methods:
        rows.append({"support": "all", "held_out": "all", "method": m, "n_learn": None,
                     **_zhou_summary(np.array(pooled[m]))})
    meta = {"methods": list(methods), "seed": seed, "rod_spacing": spacing, "rod_radius": radius,
            "folds": len(folds), "reader": {k: v for k, v in reader.items()}}
    return {"rows": rows, "seconds": time.perf_counter() - t0, "meta": meta}


def _jumps(trial) -> np.ndarray:
    """(T,) True at the samples where a log's pusher repositions (meta "action_starts" past the
    first), which the limit surface moves to without touching."""
    flags = np.zeros(trial.n_steps, dtype=bool)
    flags[[s for s in trial.meta.get("action_starts", [])[1:] if 0 < s < trial.n_steps]] = True
    return flags


def zhou_markdown(result: dict) -> str:
    """A Markdown table of a `zhou_run`: per fold, each method's E (cm) mean ± s.e. and median,
    the pooled row last; the limit surface's fitted friction per fold."""
    rows = result["rows"]
    methods = result["meta"]["methods"]
    keys = list(dict.fromkeys((r["support"], r["held_out"]) for r in rows))
    by = {(r["support"], r["held_out"], r["method"]): r for r in rows}
    ls = "limit surface" in methods
    lines = ["| support | held-out start | trials | " + " | ".join(methods)
             + (" | LS mu |" if ls else " |"),
             "|---|---|---:|" + "---:|" * (len(methods) + ls)]
    for s, h in keys:
        first = by[(s, h, methods[0])]
        cells = [f"{by[(s, h, m)]['E_cm']:.2f} ± {by[(s, h, m)]['E_se_cm']:.2f} "
                 f"({by[(s, h, m)]['E_median_cm']:.2f})" for m in methods]
        mu = by[(s, h, "limit surface")].get("ls_mu") if ls else None
        name = ("**pooled**", "all") if s == "all" else (s, h)
        lines.append(f"| {name[0]} | {name[1]} | {first['n']} | " + " | ".join(cells)
                     + (f" | {mu:.3f} |" if mu is not None else (" | - |" if ls else " |")))
    return ("\n".join(lines) + "\n\nE of eq. 15 in cm over each held-out start pose's logs: "
            "mean ± s.e. (median).\n")


def zhou_main(argv=None) -> int:
    """``pushrs experiment zhou --data PATH [--out DIR] [--seed N] [--methods ...]``."""
    p = argparse.ArgumentParser(
        prog="pushrs experiment zhou",
        description="Predict Zhou, Hou & Mason's real two-rod pushing trajectories "
                    "(docs/real-data.md): per support pattern, learn on the logs of all start "
                    "poses but one and predict the held-out one's, E of eq. 15 in cm.")
    p.add_argument("--data", required=True, help="the data folder (holding "
                   "zhou-isrr2017/robot_exp_logs) or the logs' folder itself")
    p.add_argument("--methods", nargs="+", choices=ZHOU_METHODS, default=list(ZHOU_METHODS))
    p.add_argument("--seed", type=int, default=0, help="the predictors' seed (default: 0)")
    p.add_argument("--spacing", type=float, default=ROD_SPACING,
                   help=f"the rods' centre distance in m (default: {ROD_SPACING})")
    p.add_argument("--unit", choices=("log", "action"), default="log",
                   help="log: each log one trial (default); action: each push action one "
                        "trial, predicted from its own measured start")
    p.add_argument("--out", default="out", help="folder for JSON, CSV and Markdown "
                   "(default: out)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    try:
        res = zhou_run(args.data, methods=tuple(args.methods), seed=args.seed,
                       spacing=args.spacing, progress=not args.no_progress, unit=args.unit)
        os.makedirs(args.out, exist_ok=True)
        stem = os.path.join(args.out, "zhou" if args.unit == "log" else "zhou_action")
        text = zhou_markdown(res)
        atomic_write_text(stem + ".json", json.dumps(res, indent=1, allow_nan=True))
        atomic_write_text(stem + ".csv", _csv([{k: v for k, v in r.items()
                                                if k != "E_per_log_cm"} for r in res["rows"]]))
        atomic_write_text(stem + ".md", text)
        print(text)
        print(f"wall time {res['seconds']:.0f} s; wrote {stem}.json, {stem}.csv, {stem}.md")
    except (ValueError, OSError) as exc:
        print(f"pushrs: error: {exc}", file=sys.stderr)
        return 2
    return 0
