"""The paper's experiments (Kopicki et al., Section V): Fig. 6 and Tables I-III, with baselines.

Each experiment learns from random push trials of one object and predicts fresh random test
trials (same variability, independent seeds) of the same or another object, with the product of
experts and every baseline of :data:`pushrs.model.config.METHODS`, scored in the same run on the same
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
from dataclasses import asdict, dataclass

from pushrs import baselines, outcomes, pushers, sim
from pushrs._check import check_workers
from pushrs._core import __version__
from pushrs._io import atomic_write_text
from pushrs.distributed import evaluate_ray
from pushrs.evaluation import (  # noqa: F401  (re-exported: the experiments' scoring)
    OVER_TIME_TRIALS,
    MethodResult,
    evaluate,
    penetration_depth,
    seed_for,
)
from pushrs.model import PAPER_CONFIG, PushPredictor
from pushrs.paper import (  # noqa: F401  (re-exported: the paper's figures)
    PAPER_FIG6_NOTE,
    PAPER_POLYFLAP_CM,
    PAPER_TABLES,
)
from pushrs.sim.engines import auto_workers

#: Former name of `seed_for`, kept for callers outside the package.
_seed_for = seed_for

METHODS: tuple[str, ...] = ("poe", "poe-paper", "global", "local", "regression", "static",
                            "follow", *baselines.PHYSICS_BASELINES)
"""What the experiments compare, all on the same learning and test trials:

- ``poe``: this library's predictor (default :class:`PushPredictor` settings);
- ``poe-paper``: the paper's predictor (:data:`pushrs.model.PAPER_CONFIG`);
- ``global`` / ``local``: one expert alone; ``regression``: the kernel-weighted mean of the
  neighbours' motions; ``static``: the object never moves (all with the default settings);
- ``follow``: the object is pushed along by the finger without turning
  (:class:`pushrs.baselines.FollowPredictor`);
- ``physics-*``: MuJoCo replaying the finger path with wrong parameters, or with frictions
  identified on the learning trials (:data:`pushrs.baselines.PHYSICS_BASELINES`).

docs/predictor.md (Baselines) defines ``follow`` and the physics rows.
"""

PHYSICS_EXPERTS: dict[str, str] = {f"poe+{m}": m for m in baselines.PHYSICS_BASELINES}
"""``poe+physics-*``: :class:`PushPredictor` with the engine of a physics row in the product
(``PushPredictor(physics=engine)``, :mod:`pushrs.model.physics`), keyed to that row's name; added
by ``pushrs experiment --physics`` for every physics row of the run (docs/physics-expert.md)."""

PHYSICS_MODE = "residual"
"""How the ``poe+physics-*`` rows use their engine by default (``physics_mode`` of
:class:`PushPredictor`), chosen on the validation seeds (docs/physics-expert.md)."""

PHYSICS_STEPS = "path"
"""Where the ``poe+physics-*`` rows take their engine's motion at a step (``physics_steps`` of
:class:`PushPredictor`), chosen on the validation seeds (docs/physics-expert.md)."""


def with_physics(methods) -> tuple[str, ...]:
    """``methods`` and, after them, the ``poe+physics-*`` row of each physics row among them."""
    methods = tuple(methods)
    return methods + tuple(f"poe+{m}" for m in methods
                           if m in baselines.PHYSICS_BASELINES and f"poe+{m}" not in methods)


@dataclass(frozen=True)
class Scale:
    """Sizes of an experiment run.

    Attributes:
        learn_trials: learning trials per learned object (about 100 samples each).
        test_trials: test trials per predicted object.
        fig6_trials: learning-set sizes, in trials, of the points of Fig. 6.
        methods: the methods compared when none are named; None: every method of
            :data:`METHODS` (of :data:`ROD_METHODS` in the rod experiment).
    """

    learn_trials: int
    test_trials: int
    fig6_trials: tuple[int, ...]
    methods: tuple[str, ...] | None = None


SMALL_METHODS: tuple[str, ...] = ("poe", "global", "local", "regression", "static", "follow",
                                  "physics-friction-x2")
"""The methods of the small scale: every method but ``poe-paper`` (its differential evolution
search) and four of the five physics-engine rows (``physics-identified`` fits the frictions by
replaying the learning trials), so that the README's main command stays within a minute on two
cores (docs/small-scale.md)."""

SCALES = {
    "tiny": Scale(learn_trials=6, test_trials=2, fig6_trials=(2, 6)),
    "small": Scale(learn_trials=30, test_trials=8, fig6_trials=(5, 15, 30), methods=SMALL_METHODS),
    "paper": Scale(learn_trials=100, test_trials=50, fig6_trials=(3, 10, 30, 100, 200)),
}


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


def predictors(learn, methods=METHODS, config: dict | None = None, *,
               workers: int | None = 1, physics_mode: str = PHYSICS_MODE,
               ) -> dict[str, PushPredictor]:
    """Fit the predictors that ``methods`` need on ``learn`` and return one per method.

    The default-settings model is fitted once and shared by ``poe`` and the baselines (through
    :meth:`PushPredictor.with_config`); ``poe-paper`` gets its own model with the paper's
    representation and bandwidth. ``config`` overrides settings of both. ``workers``: processes
    that replay the learning trials of ``physics-identified``'s fit
    (:func:`pushrs.baselines.identify_friction`; the same fit whatever the count). A
    ``poe+physics-*`` row (:data:`PHYSICS_EXPERTS`) shares the fitted engine of its physics row,
    used in ``physics_mode``.
    """
    unknown = [m for m in methods if m not in METHODS and m not in PHYSICS_EXPERTS]
    if unknown:
        raise ValueError(f"methods: unknown method {unknown[0]!r}; expected some of {METHODS}")
    out: dict[str, PushPredictor] = {}
    base = None
    for m in methods:
        if m == "follow":
            out[m] = baselines.FollowPredictor().fit(learn)
            continue
        if m in baselines.PHYSICS_BASELINES or m in PHYSICS_EXPERTS:
            name = PHYSICS_EXPERTS.get(m, m)
            if name not in out:
                kw = {"workers": workers} if name == "physics-identified" else {}
                engine = baselines.physics_baseline(name, learn, **kw)
                if m == name:
                    out[m] = engine
            else:
                engine = out[name]
            if m != name:
                out[m] = PushPredictor(physics=engine, physics_mode=physics_mode,
                                       physics_steps=PHYSICS_STEPS, fit_physics=False,
                                       **(config or {})).fit(learn)
            continue
        if m == "poe-paper":
            out[m] = PushPredictor(**{**(config or {}), **PAPER_CONFIG}).fit(learn)
            continue
        if base is None:
            base = PushPredictor(**(config or {})).fit(learn)
        out[m] = base.with_config(method=m)
    return out


def run_table(name: str, *, scale: str = "small", seed: int = 0, methods=None, workers=None,
              progress: bool = True, config: dict | None = None, backend: str = "local",
              address: str | None = None, physics_mode: str = PHYSICS_MODE) -> list[Row]:
    """Run Table I, II or III.

    Args:
        name: ``"table1"``, ``"table2"`` or ``"table3"``.
        scale: a key of :data:`SCALES`.
        seed: the experiment's seed (learning and test trials, predictions, points).
        methods: methods compared (None: the scale's, :attr:`Scale.methods`).
        workers: simulation worker processes.
        progress: show progress bars.
        config: predictor settings (see :class:`pushrs.model.PredictorConfig`).
        physics_mode: how the ``poe+physics-*`` rows use their engine (:func:`predictors`).

    Returns:
        One :class:`Row` per predicted object.
    """
    if name not in PAPER_TABLES:
        raise ValueError(f"name: expected one of {sorted(PAPER_TABLES)}, got {name!r}")
    sizes = _scale(scale)
    methods = scale_methods(scale, methods)
    models: dict[str, dict[str, PushPredictor]] = {}
    rows = []
    with _replay_pool(backend, methods, workers, sizes.test_trials) as pool:
        for learned, predicted, paper in PAPER_TABLES[name]:
            if learned not in models:
                learn = sim.collect(learned, sizes.learn_trials,
                                    seed=seed_for(seed, "learn", learned), workers=workers,
                                    progress=progress)
                models[learned] = predictors(learn, methods, config, workers=workers,
                                             physics_mode=physics_mode)
            test = sim.collect(predicted, sizes.test_trials,
                               seed=seed_for(seed, "test", predicted), workers=workers,
                               progress=progress)
            results = evaluate_on(backend, models[learned], test, address=address,
                                  workers=workers, seed=seed, progress=progress,
                                  label=predicted, executor=pool)
            n = next(iter(models[learned].values())).n_samples
            rows.append(Row(learned, predicted, n, len(test), paper, results,
                            outcomes.outcome_counts(test), dt=test[0].dt))
    return rows


def run_fig6(*, scale: str = "small", seed: int = 0, methods=None, workers=None,
             progress: bool = True, config: dict | None = None, backend: str = "local",
             address: str | None = None, physics_mode: str = PHYSICS_MODE) -> list[Row]:
    """Fig. 6: polyflap prediction error against the number of learning samples.

    The learning sets are nested prefixes of one collection, predicted on the same test trials.
    The arguments are those of :func:`run_table`.
    """
    sizes = _scale(scale)
    methods = scale_methods(scale, methods)
    largest = max(sizes.fig6_trials)
    learn = sim.collect("polyflap", largest, seed=seed_for(seed, "learn", "polyflap"),
                        workers=workers, progress=progress)
    test = sim.collect("polyflap", sizes.test_trials, seed=seed_for(seed, "test", "polyflap"),
                       workers=workers, progress=progress)
    trials = list(learn)
    rows = []
    with _replay_pool(backend, methods, workers, len(test)) as pool:
        for n in sorted(sizes.fig6_trials):
            # Each point is a fresh fit on the first n trials (the same as adding trials online:
            # tests/test_predictor.py checks that fit(a + b) and fit(a).add(b) agree).
            models = predictors(trials[: min(n, len(trials))], methods, config, workers=workers,
                                physics_mode=physics_mode)
            n_samples = next(iter(models.values())).n_samples
            results = evaluate_on(backend, models, test, address=address, workers=workers,
                                  seed=seed, progress=progress, label=f"{n_samples} samples",
                                  executor=pool)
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


def run_rod(*, scale: str = "small", seed: int = 0, methods=None, workers=None,
            progress: bool = True, config: dict | None = None,
            pusher: pushers.Pusher = ROD_PUSHER, backend: str = "local",
            address: str | None = None, physics_mode: str = PHYSICS_MODE) -> list[Row]:
    """The rod experiment: learn the box pushed by a vertical rod, predict the box and
    box-narrowed-40 pushed by the same rod (rows of :data:`ROD_TABLE`).

    Learning and test trials are collected with ``pusher`` (default :data:`ROD_PUSHER`), with
    seeds of their own (independent of Table II's sphere pushes); the arguments are those of
    :func:`run_table`.

    Returns:
        One :class:`Row` per predicted object (``paper_cm`` None).
    """
    sizes = _scale(scale)
    methods = scale_methods(scale, methods, ROD_METHODS)
    models: dict[str, dict[str, PushPredictor]] = {}
    rows = []
    with _replay_pool(backend, methods, workers, sizes.test_trials) as pool:
        for learned, predicted in ROD_TABLE:
            if learned not in models:
                learn = sim.collect(learned, sizes.learn_trials,
                                    seed=seed_for(seed, "learn", learned, "rod"),
                                    workers=workers, progress=progress, pusher=pusher)
                models[learned] = predictors(learn, methods, config, workers=workers,
                                             physics_mode=physics_mode)
            test = sim.collect(predicted, sizes.test_trials,
                               seed=seed_for(seed, "test", predicted, "rod"), workers=workers,
                               progress=progress, pusher=pusher)
            for model in models[learned].values():  # the same pusher in learning and tests
                if getattr(model, "pusher", pusher) != test.pusher:
                    raise ValueError(f"pusher: test trials pushed with {test.pusher}, the "
                                     f"model learnt with {model.pusher}")
            results = evaluate_on(backend, models[learned], test, address=address,
                                  workers=workers, seed=seed, progress=progress,
                                  label=predicted, executor=pool)
            n = next(iter(models[learned].values())).n_samples
            rows.append(Row(learned, predicted, n, len(test), None, results,
                            outcomes.outcome_counts(test), dt=test[0].dt))
    return rows


@contextlib.contextmanager
def _replay_pool(backend: str, methods, workers, n_trials: int):
    """One pool of replay processes for the physics-engine rows of every row of an experiment,
    so that its workers start once rather than once a row (None where :func:`evaluate` would
    replay in this process, or on Ray). The results are the same as without."""
    check_workers(workers, allow_none=True)
    n_workers = auto_workers(workers, n_trials)
    if (backend != "local" or n_workers <= 1 or n_trials <= 1
            or not any(m in baselines.PHYSICS_BASELINES for m in methods)):
        yield None
        return
    pool = baselines.replay_pool(n_workers)
    try:
        yield pool
    finally:  # on an error or a Ctrl-C the queued replays are dropped, not run to the end
        pool.shutdown(cancel_futures=True)


def _scale(scale: str) -> Scale:
    if scale not in SCALES:
        raise ValueError(f"scale: expected one of {sorted(SCALES)}, got {scale!r}")
    return SCALES[scale]


def scale_methods(scale: str, methods=None, default: tuple[str, ...] = METHODS) -> tuple[str, ...]:
    """The methods an experiment at ``scale`` compares: ``methods`` when given, else the
    scale's (:attr:`Scale.methods`) within ``default``, else ``default``."""
    if methods is not None:
        return tuple(methods)
    chosen = _scale(scale).methods
    return default if chosen is None else tuple(m for m in chosen if m in default)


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
        progress: bool = True, methods=None, config: dict | None = None,
        backend: str = "local", address: str | None = None, physics: bool = False,
        physics_mode: str = PHYSICS_MODE) -> dict:
    """Run one experiment end to end, print its table and write its files.

    ``backend`` "ray" predicts the test trials as Ray tasks (:func:`evaluate_on`; ``address``
    joins a cluster), with the same results as "local". ``physics`` adds the ``poe+physics-*``
    row of every physics row (:func:`with_physics`), using its engine in ``physics_mode``.

    Returns:
        ``{"rows": [...], "files": {...}, "seconds": wall time, "table": text}``.
    """
    start = time.perf_counter()
    where = {"backend": backend, "address": address, "physics_mode": physics_mode}
    methods = scale_methods(scale, methods, ROD_METHODS if name == "rod" else METHODS)
    if name == "rod":
        methods = tuple(m for m in methods if m in ROD_METHODS)
    if physics:
        methods = with_physics(methods)
    if name == "fig6":
        rows = run_fig6(scale=scale, seed=seed, methods=methods, workers=workers,
                        progress=progress, config=config, **where)
    elif name == "rod":
        rows = run_rod(scale=scale, seed=seed, methods=methods, workers=workers,
                       progress=progress, config=config, **where)
    else:
        rows = run_table(name, scale=scale, seed=seed, methods=methods, workers=workers,
                         progress=progress, config=config, **where)
    seconds = time.perf_counter() - start
    meta = {"experiment": name, "scale": scale, "seed": seed, "seconds": seconds,
            "pushrs_version": __version__, "config": config or {},
            **({"physics_mode": physics_mode, "physics_steps": PHYSICS_STEPS} if physics
               else {}),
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
                workers: int | None = None, executor=None, **kwargs) -> dict[str, MethodResult]:
    """:func:`evaluate` on a backend: "local" (this process) or "ray" (each method's prediction
    of each test trial a Ray task; :func:`pushrs.distributed.evaluate_ray`; the same results).

    ``address`` joins a Ray cluster (default: the Ray of this process, else a local Ray with
    ``workers`` CPUs); ``executor`` is :func:`evaluate`'s (local only), as are ``kwargs``.
    """
    if backend == "local":
        return evaluate(models, test, workers=workers, executor=executor, **kwargs)
    if backend != "ray":
        raise ValueError(f"backend: expected 'local' or 'ray', got {backend!r}")
    return evaluate_ray(models, test, address=address, workers=workers, **kwargs)
