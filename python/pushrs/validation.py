"""The validation protocol: choose a setting on validation trials, never on the test trials.

Every accuracy choice of the predictor (a default, a cap, a representation) is made on trials
that no experiment, table or planning suite uses:

- learning sets: :data:`LEARN_TRIALS` trials of each object of :data:`SHAPES`, seed
  :data:`LEARN_SEED`;
- validation sets: :data:`VALIDATION_TRIALS` trials of each object, one set per seed of
  :data:`VALIDATION_SEEDS`;
- every learnt -> predicted pair of :data:`PAIRS` (the same object and Table III's transfer),
  predicted with ``pushrs.experiments.evaluate(..., seed=EVAL_SEED)``.

:func:`validation_sets` collects (or reads back from a cache folder) these sets,
:func:`compare` scores settings of :class:`pushrs.PushPredictor` on them, and :func:`paired`
gives the paired per-trial difference between two settings with its standard error, which is
what tells a real change from the noise of 80 trials. ``benches/validate.py`` is the command
line::

    MUJOCO_GL=osmesa python benches/validate.py --set max_samples=256 --set max_samples=192
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

LEARN_SEED = 1001
"""Seed of the learning sets."""
VALIDATION_SEEDS: tuple[int, ...] = (1002, 1003)
"""Seeds of the validation sets (the experiments' test seeds are 0 and up; the planning suites'
validation seeds are :data:`PLAN_SEEDS`)."""
LEARN_TRIALS = 100
"""Learning trials per object (10,000 samples, the paper's scale)."""
VALIDATION_TRIALS: tuple[int, ...] = (30, 50)
"""Trials of each validation set, one number per seed of :data:`VALIDATION_SEEDS`."""
SHAPES: tuple[str, ...] = ("polyflap", "box")
"""The objects learnt and predicted."""
PAIRS: tuple[tuple[str, str], ...] = (("polyflap", "polyflap"), ("box", "box"),
                                      ("box", "polyflap"), ("polyflap", "box"))
"""learnt -> predicted object pairs."""
EVAL_SEED = 5
"""Seed of the predictions and of the attached points of E."""
PLAN_SEEDS: tuple[int, ...] = (101, 102, 103)
"""Seeds of the planning suites' validation tasks (the reported suites use seed 0)."""

SETTINGS: tuple[str, ...] = ("representation", "bandwidth", "d_max", "k_nearest", "max_samples",
                             "local_linear", "rest_shortcut", "candidate_modes", "n_modes",
                             "contact_constraint", "search", "seed")
"""The :class:`pushrs.PredictorConfig` names a setting may change."""
_FIT_SETTINGS = ("representation", "bandwidth")
"""Settings that change what :meth:`PushPredictor.fit` stores or fits; the others are applied to
one fitted model through :meth:`PushPredictor.with_config`, which shares its samples."""


def default_cache() -> Path:
    """The per-user cache folder of the validation sets: ``$PUSHRS_CACHE/validation``, else
    ``${XDG_CACHE_HOME:-~/.cache}/pushrs/validation``."""
    root = os.environ.get("PUSHRS_CACHE")
    if not root:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = os.path.join(base, "pushrs")
    return Path(root) / "validation"


@dataclass
class ValidationSets:
    """The learning and validation datasets of the protocol.

    Attributes:
        learn: object name -> learning :class:`pushrs.Dataset`.
        validation: object name -> one :class:`pushrs.Dataset` per validation seed.
        seeds: the validation seeds, in the order of each ``validation`` list.
        pairs: learnt -> predicted object pairs to score.
    """

    learn: dict[str, object]
    validation: dict[str, list]
    seeds: tuple[int, ...]
    pairs: tuple[tuple[str, str], ...]


def _dataset(cache: Path | None, shape: str, n: int, seed: int, tag: str, workers):
    from pushrs.data import Dataset
    from pushrs.sim import collect

    path = cache / f"{shape}-{tag}{n}-s{seed}.npz" if cache is not None else None
    if path is not None and path.exists():
        return Dataset.load(path)
    data = collect(shape, n, seed=seed, workers=workers, progress=False)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        data.save(path)
    return data


def validation_sets(cache: str | os.PathLike[str] | None = None, *,
                    shapes: Sequence[str] = SHAPES, learn_trials: int = LEARN_TRIALS,
                    validation_trials: Sequence[int] = VALIDATION_TRIALS,
                    pairs: Sequence[tuple[str, str]] | None = None,
                    workers: int | None = 1) -> ValidationSets:
    """The protocol's learning and validation sets, collected once and kept in ``cache``.

    Args:
        cache: folder of the datasets, ``{shape}-learn{n}-s1001.npz`` and
            ``{shape}-val{n}-s{seed}.npz``; a file already there is read, a missing one is
            collected and written (atomically). None: :func:`default_cache`. ``False``-like
            ``""``: collect and keep nothing.
        shapes: the objects.
        learn_trials: learning trials per object (seed :data:`LEARN_SEED`).
        validation_trials: trials of each validation set, one per seed of
            :data:`VALIDATION_SEEDS` (fewer numbers use the first seeds only).
        pairs: learnt -> predicted pairs; default those of :data:`PAIRS` between ``shapes``.
        workers: collection processes (the trials are the same whatever the count).

    Raises:
        ValueError: ``validation_trials`` empty or longer than :data:`VALIDATION_SEEDS`, a
            count below 1, or a pair naming an object outside ``shapes``.
    """
    counts = [int(n) for n in validation_trials]
    if not counts or len(counts) > len(VALIDATION_SEEDS):
        raise ValueError(f"validation_trials: expected 1 to {len(VALIDATION_SEEDS)} counts, "
                         f"got {list(validation_trials)!r}")
    if learn_trials < 1 or min(counts) < 1:
        raise ValueError(f"learn_trials, validation_trials: expected counts of at least 1, got "
                         f"{learn_trials} and {counts}")
    shapes = tuple(shapes)
    if pairs is None:
        pairs = tuple(p for p in PAIRS if p[0] in shapes and p[1] in shapes) or tuple(
            (s, s) for s in shapes)
    pairs = tuple((str(a), str(b)) for a, b in pairs)
    bad = [s for p in pairs for s in p if s not in shapes]
    if bad:
        raise ValueError(f"pairs: object {bad[0]!r} is not one of shapes {shapes}")
    if cache is None:
        folder: Path | None = default_cache()
    else:
        folder = Path(cache) if str(cache) else None
    seeds = VALIDATION_SEEDS[:len(counts)]
    learnt = {a for a, _ in pairs}
    predicted = {b for _, b in pairs}
    learn = {s: _dataset(folder, s, learn_trials, LEARN_SEED, "learn", workers)
             for s in shapes if s in learnt}
    validation = {s: [_dataset(folder, s, n, seed, "val", workers)
                      for n, seed in zip(counts, seeds)] for s in shapes if s in predicted}
    return ValidationSets(learn=learn, validation=validation, seeds=seeds, pairs=pairs)


@dataclass(frozen=True)
class Paired:
    """The paired per-trial difference ``b - a`` of two settings on the same trials (cm).

    Attributes:
        mean: mean difference (negative: ``b`` is better).
        sem: its standard error (sample standard deviation / sqrt(n); NaN for one trial).
        n: trials.
        better: trials where ``b`` is lower by more than ``threshold``.
        worse: trials where ``b`` is higher by more than ``threshold``.
    """

    mean: float
    sem: float
    n: int
    better: int
    worse: int

    def __str__(self) -> str:
        return (f"{self.mean:+.3f} ± {self.sem:.3f} ({self.better} better / {self.worse} worse "
                f"of {self.n})")


def paired(a: Iterable[float], b: Iterable[float], *, threshold: float = 1e-3) -> Paired:
    """The paired difference ``b - a`` of per-trial errors on the same trials.

    Args:
        a, b: (n,) per-trial errors, trial i of ``a`` the same trial as trial i of ``b``.
        threshold: a trial counts as better or worse when it changed by more than this (in the
            errors' unit; 1e-3 cm = 0.01 mm by default).

    Raises:
        ValueError: ``a`` and ``b`` of different lengths, empty, not 1-D, or not finite.
    """
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.ndim != 1 or y.ndim != 1:
        raise ValueError(f"a, b: expected 1-D per-trial errors, got shapes {x.shape} and {y.shape}")
    if x.shape != y.shape:
        raise ValueError(f"a, b: expected the same trials, got {len(x)} and {len(y)} errors")
    if len(x) == 0:
        raise ValueError("a, b: expected at least one trial, got none")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("a, b: expected finite errors")
    d = y - x
    n = len(d)
    sem = float(d.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    return Paired(mean=float(d.mean()), sem=sem, n=n, better=int(np.sum(d < -threshold)),
                  worse=int(np.sum(d > threshold)))


def setting_name(setting: Mapping[str, object]) -> str:
    """``"max_samples=256,local_linear=None"``; ``"default"`` for no change."""
    return ",".join(f"{k}={v}" for k, v in setting.items()) or "default"


@dataclass
class Comparison:
    """Scores of settings and baselines on :class:`ValidationSets`.

    Attributes:
        names: the settings' names (:func:`setting_name` unless given), then the baselines, in
            order; the first is the reference of :meth:`paired`.
        results: (learnt, predicted) -> name -> one ``MethodResult`` per validation set.
        seeds: the validation seeds of each result list.
    """

    names: list[str]
    results: dict[tuple[str, str], dict[str, list]] = field(default_factory=dict)
    seeds: tuple[int, ...] = ()
    truth: dict[str, list] = field(default_factory=dict)
    """predicted object -> the true (T, 7) object poses of its validation trials, in order."""

    def per_trial(self, pair: tuple[str, str], name: str) -> np.ndarray:
        """(n,) per-trial E (cm) of ``name`` on ``pair``, over every validation set in order."""
        return np.concatenate([np.asarray(r.per_trial_cm, dtype=float)
                               for r in self.results[pair][name]])

    def error(self, pair: tuple[str, str], name: str) -> tuple[float, float]:
        """E (cm) and its standard error over every validation set of ``pair``."""
        e = self.per_trial(pair, name)
        return float(e.mean()), float(e.std(ddof=1) / np.sqrt(len(e))) if len(e) > 1 else np.nan

    def by_outcome(self, pair: tuple[str, str], name: str) -> dict[str, float | None]:
        """E (cm) of ``name`` on ``pair`` per true outcome class (none / slide / tilt / topple;
        None for a class no validation trial has), over every validation set."""
        from pushrs import metrics

        return metrics.errors_by_outcome(self.truth[pair[1]], self.per_trial(pair, name))

    def agreement(self, pair: tuple[str, str], name: str) -> float:
        """Outcome agreement over every validation set of ``pair`` (trial-weighted)."""
        rs = self.results[pair][name]
        n = [len(r.per_trial_cm) for r in rs]
        return float(sum(r.outcome_agreement * k for r, k in zip(rs, n)) / sum(n))

    def paired(self, pair: tuple[str, str], name: str, base: str | None = None) -> Paired:
        """``name`` minus ``base`` (default the first name), paired per trial on ``pair``."""
        return paired(self.per_trial(pair, base or self.names[0]), self.per_trial(pair, name))


def _check_setting(setting: Mapping[str, object]) -> dict:
    bad = [k for k in setting if k not in SETTINGS]
    if bad:
        raise ValueError(f"settings: {bad[0]!r} is not a setting a validation run may change; "
                         f"expected some of {SETTINGS}")
    return dict(setting)


def compare(settings: Sequence[Mapping[str, object]] | Mapping[str, Mapping[str, object]],
            sets: ValidationSets, *, baselines: Sequence[str] = ("follow",),
            seed: int = EVAL_SEED, progress=None) -> Comparison:
    """Score each setting of :class:`pushrs.PushPredictor` and each baseline on ``sets``.

    Each setting is fitted on every learning set and predicts every validation set of each pair.
    Settings that share their :data:`_FIT_SETTINGS` share one fit (the others change only the
    prediction, through ``with_config``).

    Args:
        settings: changes from the default configuration, as a list (named by
            :func:`setting_name`) or a mapping name -> changes; ``{}`` is the default.
        sets: from :func:`validation_sets`.
        baselines: methods of ``pushrs.experiments.METHODS`` scored beside them (``follow``,
            ``static``, a physics row...).
        seed: seed of the predictions and of E's attached points.
        progress: a callable given each (pair, name, list of results) as it is scored, e.g. to
            print as the run goes.

    Raises:
        ValueError: no setting, a name given twice, or a setting outside :data:`SETTINGS`.
    """
    from pushrs import experiments
    from pushrs.model import PushPredictor

    if isinstance(settings, Mapping):
        named = [(str(k), _check_setting(v)) for k, v in settings.items()]
    else:
        named = [(setting_name(s), _check_setting(s)) for s in settings]
    if not named:
        raise ValueError("settings: expected at least one setting ({} is the default)")
    names = [n for n, _ in named] + list(baselines)
    if len(set(names)) != len(names):
        raise ValueError(f"settings: a name is given twice in {names}")
    out = Comparison(names=names, seeds=sets.seeds)
    fitted: dict[tuple, object] = {}
    for learnt, predicted in sets.pairs:
        learn = sets.learn[learnt]
        models = {}
        for name, setting in named:
            key = (learnt, *(repr(setting.get(k)) for k in _FIT_SETTINGS))
            if key not in fitted:
                fitted[key] = PushPredictor(**{k: setting[k] for k in _FIT_SETTINGS
                                               if k in setting}).fit(learn)
            models[name] = fitted[key].with_config(**setting)
        if baselines:
            models.update(experiments.predictors(learn, methods=list(baselines)))
        vals = sets.validation[predicted]
        if predicted not in out.truth:
            out.truth[predicted] = [t.object_pose for val in vals for t in val]
        scored = [experiments.evaluate(models, val, seed=seed, progress=False) for val in vals]
        row = out.results.setdefault((learnt, predicted), {})
        for name in models:
            row[name] = [s[name] for s in scored]
            if progress is not None:
                progress((learnt, predicted), name, row[name])
    return out


PLAN_SUITES: tuple[tuple[str, str], ...] = (("box-planar", "box"), ("polyflap-planar", "polyflap"))
"""The planning suites validated and the object each one's learnt model learns."""
PLAN_TASKS = 20
"""Tasks of each suite per seed of :data:`PLAN_SEEDS`."""


def plan_learning_sets(cache: str | os.PathLike[str] | None = None, *,
                       shapes: Sequence[str] = SHAPES, learn_trials: int = LEARN_TRIALS,
                       workers: int | None = 1) -> dict[str, object]:
    """The planner's learning sets: ``learn_trials`` trials of each object, seed
    :data:`LEARN_SEED`, half the paper's random trials and half the planner's own pushes
    (``pushrs.plan.learning_trials(..., pushes="mixed")``, what the suites learn from), kept in
    ``cache`` as ``{shape}-mixed{n}-s1001.npz`` (``cache`` as in :func:`validation_sets`)."""
    from pushrs.data import Dataset
    from pushrs.plan import learning_trials

    if learn_trials < 2:
        raise ValueError(f"learn_trials: expected at least 2 (half of each kind), got "
                         f"{learn_trials}")
    folder = default_cache() if cache is None else (Path(cache) if str(cache) else None)
    out = {}
    for shape in shapes:
        path = folder / f"{shape}-mixed{learn_trials}-s{LEARN_SEED}.npz" if folder else None
        if path is not None and path.exists():
            out[shape] = Dataset.load(path)
            continue
        out[shape] = learning_trials(shape, learn_trials, seed=LEARN_SEED, pushes="mixed",
                                     workers=workers, progress=False)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            out[shape].save(path)
    return out


@dataclass
class PlanComparison:
    """Successes of settings on the planner's validation suites.

    Attributes:
        names: the settings' names; the first is the reference of :meth:`paired`.
        success: (suite, name) -> one bool per task, the tasks of every seed in order.
    """

    names: list[str]
    success: dict[tuple[str, str], list[bool]] = field(default_factory=dict)

    def won_lost(self, suite: str, name: str, base: str | None = None) -> tuple[int, int]:
        """Tasks ``name`` reached and ``base`` (default the first name) did not, and the
        reverse."""
        a = self.success[(suite, base or self.names[0])]
        b = self.success[(suite, name)]
        return (sum(y and not x for x, y in zip(a, b)), sum(x and not y for x, y in zip(a, b)))


def plan_compare(settings: Sequence[Mapping[str, object]] | Mapping[str, Mapping[str, object]],
                 learn: Mapping[str, object], *,
                 suites: Sequence[tuple[str, str]] = PLAN_SUITES, tasks: int = PLAN_TASKS,
                 seeds: Sequence[int] = PLAN_SEEDS, progress=None) -> PlanComparison:
    """Run each setting's learnt model on the planner's validation suites.

    The planner's own defaults apply (``pushrs.plan.run``; its ``search`` option, Newton, is
    what the rollouts use whatever a setting's ``search``).

    Args:
        settings: as for :func:`compare`.
        learn: object name -> learning set (:func:`plan_learning_sets`).
        suites: (suite, learnt object) pairs.
        tasks: the first ``tasks`` tasks of each suite for each seed.
        seeds: the suites' seeds (never 0, the reported one).
        progress: a callable given (suite, name, successes) as each is done.

    Raises:
        ValueError: as :func:`compare`, a seed 0, or a suite's object missing from ``learn``.
    """
    from pushrs.model import PushPredictor
    from pushrs.plan.suites import run_suite

    if isinstance(settings, Mapping):
        named = [(str(k), _check_setting(v)) for k, v in settings.items()]
    else:
        named = [(setting_name(s), _check_setting(s)) for s in settings]
    if not named or len({n for n, _ in named}) != len(named):
        raise ValueError("settings: expected at least one setting, each named once")
    if 0 in seeds:
        raise ValueError("seeds: seed 0 is the reported suites' seed, not a validation seed")
    missing = [shape for _, shape in suites if shape not in learn]
    if missing:
        raise ValueError(f"learn: no learning set for {missing[0]!r}")
    out = PlanComparison(names=[n for n, _ in named])
    fitted: dict[tuple, object] = {}
    for suite, shape in suites:
        for name, setting in named:
            key = (shape, *(repr(setting.get(k)) for k in _FIT_SETTINGS))
            if key not in fitted:
                fitted[key] = PushPredictor(**{k: setting[k] for k in _FIT_SETTINGS
                                               if k in setting}).fit(learn[shape])
            model = fitted[key].with_config(**setting)
            ok = [bool(r["success"]) for s in seeds
                  for r in run_suite(suite, model, model_name=name, n=tasks, seed=s)]
            out.success[(suite, name)] = ok
            if progress is not None:
                progress(suite, name, ok)
    return out
