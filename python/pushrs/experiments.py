"""The paper's experiments (Kopicki et al., Section V): Fig. 6 and Tables I-III, with baselines.

Each experiment learns from random push trials of one object and predicts fresh random test
trials (same variability, independent seeds) of the same or another object, with the product of
experts and every baseline of :data:`pushrs.predictor.METHODS`, scored in the same run on the same
trials and the same attached points. Results are returned as rows and written as CSV and JSON (and
a PNG for Fig. 6).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import time
import zlib
from dataclasses import asdict, dataclass, field

import numpy as np

import pushrs
from pushrs import baselines, metrics, outcomes, pushers, sim
from pushrs._io import atomic_write_text
from pushrs.paper import PAPER_POLYFLAP_CM  # noqa: F401  (re-exported)
from pushrs.predictor import PAPER_CONFIG, PushPredictor

METHODS: tuple[str, ...] = ("poe", "poe-paper", "global", "local", "regression", "static",
                            "follow", *baselines.PHYSICS_BASELINES)
"""What the experiments compare, all on the same learning and test trials:

- ``poe``: this library's predictor (default :class:`PushPredictor` settings);
- ``poe-paper``: the paper's predictor (:data:`pushrs.predictor.PAPER_CONFIG`);
- ``global`` / ``local``: one expert alone; ``regression``: the kernel-weighted mean of the
  neighbours' motions; ``static``: the object never moves (all with the default settings);
- ``follow``: the object is pushed along by the finger without turning
  (:class:`pushrs.baselines.FollowPredictor`);
- ``physics-*``: MuJoCo replaying the finger path with wrong parameters, or with frictions
  identified on the learning trials (:data:`pushrs.baselines.PHYSICS_BASELINES`).

docs/predictor.md (Baselines) defines ``follow`` and the physics rows.
"""

PAPER_TABLES: dict[str, list[tuple[str, str, float]]] = {
    "table1": [
        ("polyflap", "polyflap", 0.76),
        ("polyflap", "polyflap-narrowed-50", 0.72),
        ("polyflap", "polyflap-widened-40", 1.3),
        ("polyflap", "polyflap-skewed-15", 1.16),
        ("polyflap", "polyflap-skewed-30", 1.26),
        ("polyflap", "polyflap-skewed-40", 1.35),
    ],
    "table2": [
        ("box", "box", 1.68),
        ("box", "box-narrowed-40", 1.72),
        ("box", "box-widened-30", 2.15),
        ("box", "box-enlarged-30", 2.75),
    ],
    "table3": [
        ("box", "polyflap", 2.38),
        ("polyflap", "box", 3.13),
    ],
}
"""(learned shape, predicted shape, the paper's E in cm) for each row of Tables I-III."""

PAPER_FIG6_NOTE = (
    "The paper's Fig. 6 gives no numbers in its text; the one figure it prints for the learned "
    "polyflap is Table I's 0.76 cm, drawn as a reference line."
)
# PAPER_POLYFLAP_CM lives in pushrs.paper (plots draws it too) and is re-exported here.


@dataclass(frozen=True)
class Scale:
    """Sizes of an experiment run.

    Attributes:
        learn_trials: learning trials per learned object (about 100 samples each).
        test_trials: test trials per predicted object.
        fig6_trials: learning-set sizes, in trials, of the points of Fig. 6.
    """

    learn_trials: int
    test_trials: int
    fig6_trials: tuple[int, ...]


SCALES = {
    "tiny": Scale(learn_trials=6, test_trials=2, fig6_trials=(2, 6)),
    "small": Scale(learn_trials=30, test_trials=8, fig6_trials=(5, 15, 30)),
    "paper": Scale(learn_trials=100, test_trials=50, fig6_trials=(3, 10, 30, 100, 200)),
}


OVER_TIME_TRIALS = 3
"""Test trials whose per-step errors :func:`evaluate` keeps (the first ones of the test set)."""


@dataclass
class MethodResult:
    """Scores of one method on one predicted object (E and final error in cm)."""

    method: str
    error_cm: float
    error_sem_cm: float
    final_error_cm: float
    outcome_agreement: float
    seconds: float
    per_trial_cm: list[float] = field(default_factory=list)
    over_time_cm: list[list[float]] = field(default_factory=list)
    """Mean point distance (cm) at every step of the first :data:`OVER_TIME_TRIALS` test trials
    (what the error-over-time plot draws)."""
    error_by_outcome_cm: dict[str, float | None] = field(default_factory=dict)
    """E (cm) over the test trials of each true outcome class (none/slide/tilt/topple; None
    where the test set has no trial of that class)."""
    params: dict = field(default_factory=dict)
    """Fitted parameters of the method where it fits some (``physics-identified``: the
    identified frictions and the fit's record)."""
    penetration_max_mm: float | None = None
    """Deepest penetration (mm) of the finger into the *predicted* object over every step of
    every test trial (signed distance of :func:`pushrs.geometry.proximity_query`; 0 when it never
    penetrates; None in results written before it was measured)."""
    penetration_mean_mm: float | None = None
    """Mean over the test trials of each trial's deepest penetration (mm) into the predicted
    object."""


@dataclass
class Row:
    """One row of a table: a learned object, a predicted object and every method's scores."""

    learned: str
    predicted: str
    n_learning_samples: int
    n_test_trials: int
    paper_cm: float | None
    results: dict[str, MethodResult]
    true_outcomes: dict[str, int]
    dt: float | None = None
    """Seconds between the test trials' samples."""


def _seed_for(seed: int, *words: str) -> int:
    """A seed for a named part of an experiment, stable across runs and Python versions."""
    return int(np.random.SeedSequence([seed, *(zlib.crc32(w.encode()) for w in words)])
               .generate_state(1)[0])


def predictors(learn, methods=METHODS, config: dict | None = None, *,
               workers: int | None = 1) -> dict[str, PushPredictor]:
    """Fit the predictors that ``methods`` need on ``learn`` and return one per method.

    The default-settings model is fitted once and shared by ``poe`` and the baselines (through
    :meth:`PushPredictor.with_config`); ``poe-paper`` gets its own model with the paper's
    representation and bandwidth. ``config`` overrides settings of both. ``workers``: processes
    that replay the learning trials of ``physics-identified``'s fit
    (:func:`pushrs.baselines.identify_friction`; the same fit whatever the count).
    """
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"methods: unknown method {unknown[0]!r}; expected some of {METHODS}")
    out: dict[str, PushPredictor] = {}
    base = None
    for m in methods:
        if m == "follow":
            out[m] = baselines.FollowPredictor().fit(learn)
            continue
        if m in baselines.PHYSICS_BASELINES:
            kw = {"workers": workers} if m == "physics-identified" else {}
            out[m] = baselines.physics_baseline(m, learn, **kw)
            continue
        if m == "poe-paper":
            out[m] = PushPredictor(**{**(config or {}), **PAPER_CONFIG}).fit(learn)
            continue
        if base is None:
            base = PushPredictor(**(config or {})).fit(learn)
        out[m] = base.with_config(method=m)
    return out


def _rollouts(predictor, shape, trials, seed: int, executor=None) -> list[np.ndarray]:
    """Every trial's predicted poses, the trials of one length rolled out side by side
    (:meth:`PushPredictor.predict_trajectories`, the same poses as one trial at a time; a
    `PhysicsPredictor`'s replays in the processes of ``executor`` when one is given)."""
    if not hasattr(predictor, "predict_trajectories"):  # a model without batched rollouts
        return [predictor.predict_trajectory(shape, t.object_pose[0], t.finger_pose,
                                             seed=_seed_for(seed, "predict", str(k)))
                for k, t in enumerate(trials)]
    extra = ({"executor": executor}
             if isinstance(predictor, baselines.PhysicsPredictor) and executor else {})
    out: list = [None] * len(trials)
    by_len: dict[int, list[int]] = {}
    for k, trial in enumerate(trials):
        by_len.setdefault(len(trial.finger_pose), []).append(k)
    for ks in by_len.values():
        poses = predictor.predict_trajectories(
            shape, np.array([trials[k].object_pose[0] for k in ks]),
            np.array([trials[k].finger_pose for k in ks]),
            seeds=[_seed_for(seed, "predict", str(k)) for k in ks], **extra)
        for k, p in zip(ks, poses):
            out[k] = p
    return out


def penetration_depth(shape, trial, poses) -> float:
    """Deepest penetration (metres, >= 0) of ``trial``'s finger into the object at ``poses``
    (T, 7) over the trial's steps, from the shape's geometry (``mj_geomDistance``)."""
    query = pushrs.geometry.proximity_query(shape, trial.pusher)
    dist = query.query(np.asarray(trial.finger_pose), np.asarray(poses)).distance
    return max(0.0, float(-np.min(dist)))


def evaluate(models, test, *, methods=None, seed: int = 0, progress=True,
             label: str = "", workers: int | None = 1) -> dict[str, MethodResult]:
    """Predict every test trial with every method and score them on the same attached points.

    Args:
        models: method name -> fitted predictor (see :func:`predictors`), or one fitted
            predictor, which is then run with each of ``methods`` through ``with_config``.
        test: a :class:`pushrs.Dataset` of test trials.
        methods: with a single predictor, the methods of :data:`pushrs.predictor.METHODS` to
            compare (default ``poe`` and ``static``).
        seed: seed of predictions and of the attached points.
        progress: show a progress bar.
        label: text in the progress bar.
        workers: processes that replay the physics baselines' trials (`PhysicsPredictor`; one
            pool for all of them, :func:`pushrs.baselines.replay_pool`); 1 (default): this
            process; None: one per CPU. The results are the same whatever the count.

    Returns:
        method name -> :class:`MethodResult`.

    Raises:
        ValueError: naming both, when a model was learnt with another pusher than a test trial
            was pushed with.
    """
    from tqdm.auto import tqdm

    if isinstance(models, PushPredictor):
        models = {m: models.with_config(method=m) for m in (methods or ("poe", "static"))}
    shape = test.shape
    trials = list(test)
    from pushrs._contract import check_trials_pusher

    for name, model in models.items():  # a model scores only its own pusher's pushes
        check_trials_pusher(model, trials, f"test: {name}")
    bar = tqdm(total=len(models) * len(trials), desc=f"predict {label}".strip(),
               unit="trial", disable=not progress, leave=False)
    results = {}
    n_workers = baselines._check_workers(workers, allow_none=True)
    physics = any(isinstance(p, baselines.PhysicsPredictor) for p in models.values())
    with contextlib.ExitStack() as stack:
        pool = None
        if physics and n_workers > 1 and len(trials) > 1:
            pool = baselines.replay_pool(min(n_workers, len(trials)))
            # On an error or a Ctrl-C the queued replays are dropped, not run to the end.
            stack.callback(pool.shutdown, cancel_futures=True)
        for method, predictor in models.items():
            results[method] = _evaluate_method(method, predictor, shape, trials, seed, pool, bar)
    bar.close()
    return results


def _evaluate_method(method, predictor, shape, trials, seed, pool, bar) -> MethodResult:
    """:func:`evaluate` of one method."""
    errors, finals, preds, over_time, depths = [], [], [], [], []
    start = time.perf_counter()
    rollouts = _rollouts(predictor, shape, trials, seed, pool)
    for k, trial in enumerate(trials):
        pred = rollouts[k]
        point_seed = _seed_for(seed, "points", str(k))
        errors.append(metrics.trajectory_error(shape, trial.object_pose, pred,
                                               seed=point_seed))
        finals.append(metrics.final_error(shape, trial.object_pose, pred, seed=point_seed))
        if k < OVER_TIME_TRIALS:
            d = metrics.point_distances(shape, trial.object_pose, pred, seed=point_seed)
            over_time.append((d * 100).tolist())
        preds.append(pred)
        depths.append(penetration_depth(shape, trial, pred))
        bar.update()
    seconds = time.perf_counter() - start
    e = np.asarray(errors) * 100
    return MethodResult(
        method=method,
        error_cm=float(e.mean()),
        error_sem_cm=float(e.std(ddof=1) / np.sqrt(len(e))) if len(e) > 1 else 0.0,
        final_error_cm=float(np.mean(finals) * 100),
        outcome_agreement=metrics.outcome_agreement([t.object_pose for t in trials], preds),
        seconds=seconds,
        per_trial_cm=e.tolist(),
        over_time_cm=over_time,
        error_by_outcome_cm=metrics.errors_by_outcome([t.object_pose for t in trials], e),
        penetration_max_mm=float(np.max(depths) * 1000),
        penetration_mean_mm=float(np.mean(depths) * 1000),
        params=dict(getattr(predictor, "identification", {}) or {}),
    )


def run_table(name: str, *, scale: str = "small", seed: int = 0, methods=METHODS, workers=None,
              progress: bool = True, config: dict | None = None, backend: str = "local",
              address: str | None = None) -> list[Row]:
    """Run Table I, II or III.

    Args:
        name: ``"table1"``, ``"table2"`` or ``"table3"``.
        scale: a key of :data:`SCALES`.
        seed: the experiment's seed (learning and test trials, predictions, points).
        methods: methods compared.
        workers: simulation worker processes.
        progress: show progress bars.
        config: predictor settings (see :class:`pushrs.predictor.PredictorConfig`).

    Returns:
        One :class:`Row` per predicted object.
    """
    if name not in PAPER_TABLES:
        raise ValueError(f"name: expected one of {sorted(PAPER_TABLES)}, got {name!r}")
    sizes = _scale(scale)
    models: dict[str, dict[str, PushPredictor]] = {}
    rows = []
    for learned, predicted, paper in PAPER_TABLES[name]:
        if learned not in models:
            learn = sim.collect(learned, sizes.learn_trials, seed=_seed_for(seed, "learn", learned),
                                workers=workers, progress=progress)
            models[learned] = predictors(learn, methods, config, workers=workers)
        test = sim.collect(predicted, sizes.test_trials, seed=_seed_for(seed, "test", predicted),
                           workers=workers, progress=progress)
        results = evaluate_on(backend, models[learned], test, address=address, workers=workers,
                              seed=seed, progress=progress, label=predicted)
        n = next(iter(models[learned].values())).n_samples
        rows.append(Row(learned, predicted, n, len(test), paper, results,
                        outcomes.outcome_counts(test), dt=test[0].dt))
    return rows


def run_fig6(*, scale: str = "small", seed: int = 0, methods=METHODS, workers=None,
             progress: bool = True, config: dict | None = None, backend: str = "local",
             address: str | None = None) -> list[Row]:
    """Fig. 6: polyflap prediction error against the number of learning samples.

    The learning sets are nested prefixes of one collection, predicted on the same test trials.
    """
    sizes = _scale(scale)
    largest = max(sizes.fig6_trials)
    learn = sim.collect("polyflap", largest, seed=_seed_for(seed, "learn", "polyflap"),
                        workers=workers, progress=progress)
    test = sim.collect("polyflap", sizes.test_trials, seed=_seed_for(seed, "test", "polyflap"),
                       workers=workers, progress=progress)
    trials = list(learn)
    rows = []
    for n in sorted(sizes.fig6_trials):
        # Each point is a fresh fit on the first n trials (the same as adding trials online:
        # tests/test_predictor.py checks that fit(a + b) and fit(a).add(b) agree).
        models = predictors(trials[: min(n, len(trials))], methods, config, workers=workers)
        n_samples = next(iter(models.values())).n_samples
        results = evaluate_on(backend, models, test, address=address, workers=workers,
                              seed=seed, progress=progress, label=f"{n_samples} samples")
        rows.append(Row("polyflap", "polyflap", n_samples, len(test), None, results,
                        outcomes.outcome_counts(test), dt=test[0].dt))
    return rows


ROD_PUSHER = pushers.rod(0.005, 0.1)
"""The pusher of the rod experiment: a vertical rod of 5 mm radius and 10 cm length."""

ROD_TABLE: list[tuple[str, str]] = [("box", "box"), ("box", "box-narrowed-40")]
"""(learned shape, predicted shape) of each row of the rod experiment (the paper has none)."""

ROD_METHODS: tuple[str, ...] = METHODS
"""Methods of the rod experiment: every method of :data:`METHODS`, the physics-engine rows
included (their replay carries the learning trials' rod; with the true parameters it reproduces
rod pushes to E 0.46 mm on the box and 0.40 mm on the polyflap, 30 trials each,
docs/predictor.md)."""


def run_rod(*, scale: str = "small", seed: int = 0, methods=ROD_METHODS, workers=None,
            progress: bool = True, config: dict | None = None,
            pusher: pushers.Pusher = ROD_PUSHER, backend: str = "local",
            address: str | None = None) -> list[Row]:
    """The rod experiment: learn the box pushed by a vertical rod, predict the box and
    box-narrowed-40 pushed by the same rod (rows of :data:`ROD_TABLE`).

    Learning and test trials are collected with ``pusher`` (default :data:`ROD_PUSHER`), with
    seeds of their own (independent of Table II's sphere pushes); the arguments are those of
    :func:`run_table`.

    Returns:
        One :class:`Row` per predicted object (``paper_cm`` None).
    """
    sizes = _scale(scale)
    models: dict[str, dict[str, PushPredictor]] = {}
    rows = []
    for learned, predicted in ROD_TABLE:
        if learned not in models:
            learn = sim.collect(learned, sizes.learn_trials,
                                seed=_seed_for(seed, "learn", learned, "rod"), workers=workers,
                                progress=progress, pusher=pusher)
            models[learned] = predictors(learn, methods, config, workers=workers)
        test = sim.collect(predicted, sizes.test_trials,
                           seed=_seed_for(seed, "test", predicted, "rod"), workers=workers,
                           progress=progress, pusher=pusher)
        for model in models[learned].values():  # the same pusher in learning and test trials
            if getattr(model, "pusher", pusher) != test.pusher:
                raise ValueError(f"pusher: test trials pushed with {test.pusher}, the model "
                                 f"learnt with {model.pusher}")
        results = evaluate_on(backend, models[learned], test, address=address, workers=workers,
                              seed=seed, progress=progress, label=predicted)
        n = next(iter(models[learned].values())).n_samples
        rows.append(Row(learned, predicted, n, len(test), None, results,
                        outcomes.outcome_counts(test), dt=test[0].dt))
    return rows


def _scale(scale: str) -> Scale:
    if scale not in SCALES:
        raise ValueError(f"scale: expected one of {sorted(SCALES)}, got {scale!r}")
    return SCALES[scale]


def format_table(rows: list[Row], methods=METHODS) -> str:
    """Aligned text table: E in cm for each method, with the paper's figure beside ours."""
    head = ["learned", "predicted", "samples", "tests", "paper"] + list(methods) + ["poe agree"]
    lines = [head]
    for r in rows:
        cells = [r.learned, r.predicted, str(r.n_learning_samples), str(r.n_test_trials),
                 "-" if r.paper_cm is None else f"{r.paper_cm:.2f}"]
        for m in methods:
            res = r.results.get(m)
            cells.append("-" if res is None else f"{res.error_cm:.2f}±{res.error_sem_cm:.2f}")
        best = r.results.get("poe") or next(iter(r.results.values()))
        cells.append(f"{best.outcome_agreement:.0%}")
        lines.append(cells)
    text = _aligned(lines)
    by_class = _outcome_lines(rows, methods)
    if by_class:
        text += "\n\nE (cm) per true outcome class, none/slide/tilt/topple ('-': no such trial)\n"
        text += _aligned(by_class)
    return text


def _aligned(lines: list[list[str]]) -> str:
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]))]
    text = ["  ".join(c.rjust(w) for c, w in zip(line, widths)) for line in lines]
    text.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(text)


def _outcome_cell(by: dict) -> str:
    return "/".join("-" if by.get(k) is None else f"{by[k]:.2f}" for k in outcomes.OUTCOMES)


def _outcome_lines(rows, methods) -> list[list[str]]:
    """Rows of the per-outcome-class table ([] when no result carries per-class errors)."""
    if not any(res.error_by_outcome_cm for r in rows for res in r.results.values()):
        return []
    lines = [["learned", "predicted", "trials n/s/t/T", *methods]]
    for r in rows:
        counts = "/".join(str(r.true_outcomes.get(k, 0)) for k in outcomes.OUTCOMES)
        cells = [r.learned, r.predicted, counts]
        for m in methods:
            res = r.results.get(m)
            cells.append("-" if res is None or not res.error_by_outcome_cm
                         else _outcome_cell(res.error_by_outcome_cm))
        lines.append(cells)
    return lines


def save_rows(rows: list[Row], out_dir, name: str, *, meta: dict) -> dict[str, str]:
    """Write ``{name}.csv`` and ``{name}.json`` to ``out_dir``; returns their paths."""
    os.makedirs(out_dir, exist_ok=True)
    csv_path = os.path.join(out_dir, f"{name}.csv")
    json_path = os.path.join(out_dir, f"{name}.json")
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(["learned", "predicted", "samples", "test_trials", "paper_cm", "method",
                "error_cm", "error_sem_cm", "final_error_cm", "outcome_agreement", "seconds",
                *(f"error_{k}_cm" for k in outcomes.OUTCOMES), "params"])
    for r in rows:
        for m, res in r.results.items():
            by = res.error_by_outcome_cm
            w.writerow([r.learned, r.predicted, r.n_learning_samples, r.n_test_trials,
                        r.paper_cm, m, f"{res.error_cm:.4f}", f"{res.error_sem_cm:.4f}",
                        f"{res.final_error_cm:.4f}", f"{res.outcome_agreement:.4f}",
                        f"{res.seconds:.2f}",
                        *("" if by.get(k) is None else f"{by[k]:.4f}" for k in outcomes.OUTCOMES),
                        json.dumps(res.params, sort_keys=True) if res.params else ""])
    atomic_write_text(csv_path, buf.getvalue())
    payload = {"meta": meta, "rows": [asdict(r) for r in rows]}
    atomic_write_text(json_path, json.dumps(payload, indent=1))
    return {"csv": csv_path, "json": json_path}


def plot_fig6(rows: list[Row], path) -> str:
    """Plot E against learning samples for each method with the paper's reference; returns path.

    The same as :func:`pushrs.plots.fig6`.
    """
    from pushrs import plots

    return plots.fig6(rows, path)


def run(name: str, *, scale: str = "small", seed: int = 0, out_dir="out", workers=None,
        progress: bool = True, methods=METHODS, config: dict | None = None,
        backend: str = "local", address: str | None = None) -> dict:
    """Run one experiment end to end, print its table and write its files.

    ``backend`` "ray" predicts the test trials as Ray tasks (:func:`evaluate_on`; ``address``
    joins a cluster), with the same results as "local".

    Returns:
        ``{"rows": [...], "files": {...}, "seconds": wall time, "table": text}``.
    """
    start = time.perf_counter()
    where = {"backend": backend, "address": address}
    if name == "fig6":
        rows = run_fig6(scale=scale, seed=seed, methods=methods, workers=workers,
                        progress=progress, config=config, **where)
    elif name == "rod":
        methods = tuple(m for m in methods if m in ROD_METHODS)
        rows = run_rod(scale=scale, seed=seed, methods=methods, workers=workers,
                       progress=progress, config=config, **where)
    else:
        rows = run_table(name, scale=scale, seed=seed, methods=methods, workers=workers,
                         progress=progress, config=config, **where)
    seconds = time.perf_counter() - start
    meta = {"experiment": name, "scale": scale, "seed": seed, "seconds": seconds,
            "pushrs_version": pushrs.__version__, "config": config or {},
            "pusher": (ROD_PUSHER if name == "rod" else pushers.DEFAULT).to_dict(),
            "date": time.strftime("%Y-%m-%d")}
    files = save_rows(rows, out_dir, name, meta=meta)
    if name == "fig6":
        files["png"] = plot_fig6(rows, os.path.join(out_dir, "fig6.png"))
    from pushrs import plots  # per-trial distribution and error over time (PNG)

    files.update(plots.experiment_plots(name, rows, out_dir, methods=methods))
    return {"rows": rows, "files": files, "seconds": seconds, "table": format_table(rows, methods)}


def load_rows(path) -> list[Row]:
    """The rows of a results JSON written by :func:`run`, as :class:`Row` objects."""
    with open(path) as f:
        payload = json.load(f)
    return [
        Row(**{**r, "results": {m: MethodResult(**v) for m, v in r["results"].items()}})
        for r in payload["rows"]
    ]


def markdown_table(path) -> str:
    """A Markdown table of a results JSON written by :func:`run` (as shown in the README)."""
    with open(path) as f:
        payload = json.load(f)
    rows = payload["rows"]
    methods = list(rows[0]["results"]) if rows else []
    head = ["learned", "predicted", "samples", "paper", *methods, "poe outcome agreement"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        paper = "-" if r["paper_cm"] is None else f"{r['paper_cm']:.2f}"
        cells = [r["learned"], r["predicted"], str(r["n_learning_samples"]), paper]
        cells += [f"{r['results'][m]['error_cm']:.2f} ± {r['results'][m]['error_sem_cm']:.2f}"
                  for m in methods]
        best = r["results"].get("poe") or next(iter(r["results"].values()))
        cells.append(f"{best['outcome_agreement']:.0%}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_outcome_table(path) -> str:
    """A Markdown table of E (cm) per true outcome class (none/slide/tilt/topple) of a results
    JSON written by :func:`run`, with the test trials' class counts; "" for a file without them.
    """
    rows = load_rows(path)
    methods = list(rows[0].results) if rows else []
    lines = _outcome_lines(rows, methods)
    if not lines:
        return ""
    head = [*lines[0][:2], "test trials none/slide/tilt/topple",
            *(f"{m} none/slide/tilt/topple" for m in methods)]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(cells) + " |" for cells in lines[1:]]
    return "\n".join(out)


def fitted_params(path) -> dict[str, dict]:
    """``{"learned -> predicted": {method: params}}`` of the methods that fitted parameters
    (``physics-identified``) in a results JSON written by :func:`run`."""
    out: dict[str, dict] = {}
    for r in load_rows(path):
        fitted = {m: res.params for m, res in r.results.items() if res.params}
        if fitted:
            out[f"{r.learned} -> {r.predicted}"] = fitted
    return out


def evaluate_on(backend: str, models, test, *, address: str | None = None,
                workers: int | None = None, **kwargs) -> dict[str, MethodResult]:
    """:func:`evaluate` on a backend: "local" (this process) or "ray" (each method's prediction
    of each test trial a Ray task; :func:`pushrs.distributed.evaluate_ray`; the same results).

    ``address`` joins a Ray cluster (default: the Ray of this process, else a local Ray with
    ``workers`` CPUs); ``kwargs`` are :func:`evaluate`'s.
    """
    if backend == "local":
        return evaluate(models, test, workers=workers, **kwargs)
    if backend != "ray":
        raise ValueError(f"backend: expected 'local' or 'ray', got {backend!r}")
    from pushrs.distributed import evaluate_ray

    return evaluate_ray(models, test, address=address, workers=workers, **kwargs)
