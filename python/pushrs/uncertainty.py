"""The scores of the predictive distributions on the rows of Tables I-III (``pushrs experiment
scores``): coverage, NLPD, energy score and Brier score of ``poe``'s drawn trajectories beside a
fixed spread around ``poe`` and around a physics engine, and the learning trials' class
frequencies (docs/uncertainty.md).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from pushrs import baselines, metrics, outcomes, plots, se3, sim
from pushrs._io import atomic_write_text
from pushrs.baselines.homoscedastic import (
    HomoscedasticGaussian,
    cross_fitted,
    final_residuals,
    step_residuals,
)
from pushrs.evaluation import seed_for
from pushrs.experiments import SCALES
from pushrs.model import PushPredictor, sample
from pushrs.model.step import motion_at_rest, wrap_motion
from pushrs.paper import PAPER_TABLES

DEFAULT_DRAWS = 32
"""Trajectories drawn per test trial: the coverage of a 90% region drawn from 32 draws is within
a few points of that of the exact region."""

PHYSICS = "physics-friction-x2"
"""The physics row the fixed spread is also drawn around (the engine with doubled frictions, the
small scale's physics baseline)."""

TABLES = ("table1", "table2", "table3")

PLANAR = (0, 1, 5)
"""The motion coordinates of a planar push: ``tx``, ``ty``, ``rz`` (the planar NLPD's)."""

DEFAULT_DEFENSIVE = 0.003
"""Weight of the fixed spread in ``poe``'s step mixtures (:func:`score_row`): on the validation
seeds every weight tried (0.003 to 0.1) puts ``poe``'s NLPD below the fixed spread's on every
run (without it, on 3 of 6); 0.003 has the lowest Brier score of them at an energy score no
worse than without (docs/uncertainty.md, "Choices on validation")."""

RELIABILITY_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
"""The levels whose coverage the reliability diagram draws (they hold the reported 50% / 90%)."""


@dataclass
class Scores:
    """One method's scores on one row (docs/uncertainty.md has each definition and unit)."""

    coverage_position: dict = field(default_factory=dict)
    coverage_yaw: dict = field(default_factory=dict)
    nlpd: float | None = None
    nlpd_planar: float | None = None
    energy_cm: float | None = None
    brier: float | None = None
    n_steps: int = 0


@dataclass
class ScoreRow:
    table: str
    learned: str
    predicted: str
    n_test_trials: int
    n_classes: int
    scores: dict
    seconds: float


def _coverage(finals_list, truths):
    pos = {lv: [] for lv in RELIABILITY_LEVELS}
    yaw = {lv: [] for lv in RELIABILITY_LEVELS}
    for finals, y in zip(finals_list, truths):
        c = metrics.final_pose_coverage(finals, y, RELIABILITY_LEVELS)
        for lv in RELIABILITY_LEVELS:
            pos[lv].append(c["position"][lv])
            yaw[lv].append(c["yaw"][lv])
    return ({str(lv): float(np.mean(v)) for lv, v in pos.items()},
            {str(lv): float(np.mean(v)) for lv, v in yaw.items()})


def _energy(shape, finals_list, truths, seed) -> float:
    return 100.0 * float(np.mean([metrics.pose_energy_score(shape, f, y, seed=seed)
                                  for f, y in zip(finals_list, truths)]))


def step_scores(model, shape, trials, *, seed: int, inflation, fixed=None, defensive=0.0,
                coordinates=None):
    """Per step the product decides from the *true* pose: the log density of the true motion
    under the Laplace mixture (mixed with ``fixed``'s spread around the point prediction at
    weight ``defensive``, :func:`pushrs.model.sample.with_defensive`), and under ``fixed`` (a
    :class:`HomoscedasticGaussian`) around the step's point prediction. ``coordinates``: the
    motion coordinates whose marginal density is scored (default: all six). Returns (poe log
    densities, fixed log densities)."""
    dfn = (defensive, fixed.step_cov) if defensive and fixed is not None else None
    if defensive and fixed is None:
        raise ValueError("fixed: a defensive weight needs the fixed spread")
    idx = np.arange(6) if coordinates is None else np.asarray(coordinates)
    mine, theirs = [], []
    for k, tr in enumerate(trials):
        at_rest = True
        for t in range(len(tr.finger_pose) - 1):
            dist, st = sample.step_distribution(
                model, shape, tr.object_pose[t], tr.finger_pose[t], tr.finger_pose[t + 1],
                seed=seed_for(seed, "step", str(k), str(t)), at_rest=at_rest,
                inflation=inflation, defensive=dfn)
            true = wrap_motion(se3.log(se3.relative(tr.object_pose[t], tr.object_pose[t + 1])))
            at_rest = motion_at_rest(true)
            if dist.deterministic:
                continue
            mine.append(float(sample.gaussian_mixture_logpdf(
                true[None, idx], dist.means[:, idx], dist.covariances[:, idx][:, :, idx],
                dist.weights)[0]))
            if fixed is not None:
                c = fixed.step_cov[np.ix_(idx, idx)]
                theirs.append(float(HomoscedasticGaussian(c).step_log_density(
                    st.motion[None, idx], true[None, idx])[0]))
    return np.array(mine), np.array(theirs)


def standardised_residuals(model, shape, trials, *, seed: int) -> np.ndarray:
    """(M, 6) per step the product decides from the true pose: the true motion's offset from
    the Laplace mixture's most responsible mode, over that mode's standard deviation per
    coordinate (inflation 1). Their root mean square per coordinate is the inflation that
    matches the one-step spread (:func:`fit_inflation`)."""
    out = []
    for k, tr in enumerate(trials):
        at_rest = True
        for t in range(len(tr.finger_pose) - 1):
            dist, _ = sample.step_distribution(
                model, shape, tr.object_pose[t], tr.finger_pose[t], tr.finger_pose[t + 1],
                seed=seed_for(seed, "step", str(k), str(t)), at_rest=at_rest, inflation=1.0)
            true = wrap_motion(se3.log(se3.relative(tr.object_pose[t], tr.object_pose[t + 1])))
            at_rest = motion_at_rest(true)
            if dist.deterministic:
                continue
            comp = [sample.gaussian_mixture_logpdf(true[None], dist.means[j:j + 1],
                                                   dist.covariances[j:j + 1], np.ones(1))[0]
                    + np.log(max(dist.weights[j], 1e-300)) for j in range(len(dist.weights))]
            j = int(np.argmax(comp))
            sd = np.sqrt(np.diag(dist.covariances[j]))
            out.append((true - dist.means[j]) / sd)
    return np.array(out).reshape(-1, 6)


def fit_inflation(residuals) -> np.ndarray:
    """(6,) the root mean square of standardised residuals (M, 6) per coordinate."""
    r = np.asarray(residuals, dtype=np.float64)
    return np.sqrt(np.mean(r * r, axis=0))


def _class_frequencies(trials) -> dict:
    return outcomes.class_probabilities(t.object_pose for t in trials)


def score_row(model, fixed_poe, physics, fixed_physics, learn_freq, shape, test, *, seed: int,
              n_draws: int, inflation, threads=None,
              defensive: float = DEFAULT_DEFENSIVE) -> dict[str, Scores]:
    """Every method's :class:`Scores` on one row's test trials; ``poe``'s steps are mixed with
    ``fixed_poe``'s spread at weight ``defensive`` (:func:`pushrs.model.sample.with_defensive`)
    in its draws and its NLPD alike."""
    dfn = (defensive, fixed_poe.step_cov) if defensive else None
    truths = [tr.object_pose[-1] for tr in test]
    true_classes = [outcomes.classify(tr.object_pose) for tr in test]
    out: dict[str, Scores] = {}

    # poe's drawn trajectories.
    draws = [model.sample_trajectories(shape, tr.object_pose[0], tr.finger_pose, n_draws,
                                       seed=seed_for(seed, "draw", str(k)), threads=threads,
                                       inflation=inflation, defensive=dfn)
             for k, tr in enumerate(test)]
    s = Scores()
    s.coverage_position, s.coverage_yaw = _coverage([d[:, -1] for d in draws], truths)
    s.energy_cm = _energy(shape, [d[:, -1] for d in draws], truths, seed)
    s.brier = float(np.mean([metrics.brier_score(outcomes.class_probabilities(d), c)
                             for d, c in zip(draws, true_classes)]))
    mine, theirs = step_scores(model, shape, test, seed=seed, inflation=inflation,
                               fixed=fixed_poe, defensive=defensive)
    mine_p, theirs_p = step_scores(model, shape, test, seed=seed, inflation=inflation,
                                   fixed=fixed_poe, defensive=defensive, coordinates=PLANAR)
    s.nlpd, s.n_steps = metrics.nlpd(mine), len(mine)
    s.nlpd_planar = metrics.nlpd(mine_p)
    out["poe"] = s

    # A fixed spread around poe's and the engine's point predictions.
    rng = np.random.default_rng(seed_for(seed, "fixed"))
    for name, predictor, fixed in (("poe+fixed", model, fixed_poe),
                                   (f"{PHYSICS}+fixed", physics, fixed_physics)):
        if predictor is None:
            continue
        preds = [predictor.predict_trajectory(shape, tr.object_pose[0], tr.finger_pose,
                                              seed=seed_for(seed, "predict", str(k)))
                 for k, tr in enumerate(test)]
        finals = [fixed.sample_finals(p[-1], n_draws, rng) for p in preds]
        f = Scores()
        f.coverage_position, f.coverage_yaw = _coverage(finals, truths)
        f.energy_cm = _energy(shape, finals, truths, seed)
        if name == "poe+fixed":
            f.nlpd, f.n_steps = metrics.nlpd(theirs), len(theirs)
            f.nlpd_planar = metrics.nlpd(theirs_p)
        out[name] = f

    out["class-frequencies"] = Scores(brier=float(np.mean(
        [metrics.brier_score(learn_freq, c) for c in true_classes])))
    return out


def fit_fixed(learn, config=None, *, seed: int, physics: bool = True):
    """The fixed spreads: around ``poe`` (residuals cross-fitted on two folds of ``learn``) and
    around the engine of :data:`PHYSICS` (its residuals on ``learn``; it learns nothing from the
    trials but the finger)."""
    shape = learn.shape
    cfg = config or {}

    def fit(trials):
        return PushPredictor(**cfg).fit(trials)

    step_r = cross_fitted(learn, fit, lambda m, tr: step_residuals(m, shape, tr, seed=seed))

    def final_r(m, trials):
        preds = [m.predict_trajectory(shape, t.object_pose[0], t.finger_pose,
                                      seed=seed_for(seed, "learn-predict", str(k)))
                 for k, t in enumerate(trials)]
        return final_residuals([p[-1] for p in preds], [t.object_pose[-1] for t in trials])

    fixed_poe = HomoscedasticGaussian.from_residuals(step_r, cross_fitted(learn, fit, final_r))
    eng = fixed_eng = None
    if physics:
        eng = baselines.physics_baseline(PHYSICS, learn)
        fixed_eng = HomoscedasticGaussian.from_residuals(None, final_r(eng, list(learn)))
    return fixed_poe, eng, fixed_eng


def run(tables=TABLES, *, scale: str = "small", seed: int = 0, n_draws: int = DEFAULT_DRAWS,
        inflation=sample.DEFAULT_INFLATION, workers: int = 1, physics: bool = True,
        rows=None, progress: bool = False, config=None,
        defensive: float = DEFAULT_DEFENSIVE) -> list[ScoreRow]:
    """Score every row of ``tables`` (or only the ``(learned, predicted)`` pairs in ``rows``)."""
    sizes = SCALES[scale]
    learned_cache: dict = {}
    out = []
    for table in tables:
        for learned, predicted, _paper in PAPER_TABLES[table]:
            if rows is not None and (learned, predicted) not in rows:
                continue
            t0 = time.perf_counter()
            if learned not in learned_cache:
                learn = sim.collect(learned, sizes.learn_trials,
                                    seed=seed_for(seed, "learn", learned), workers=workers,
                                    progress=progress)
                model = PushPredictor(**(config or {})).fit(learn)
                learned_cache[learned] = (model, *fit_fixed(learn, config, seed=seed,
                                                            physics=physics),
                                          _class_frequencies(learn))
            model, fixed_poe, eng, fixed_eng, freq = learned_cache[learned]
            test = sim.collect(predicted, sizes.test_trials,
                               seed=seed_for(seed, "test", predicted), workers=workers,
                               progress=progress)
            scores = score_row(model, fixed_poe, eng, fixed_eng, freq, test.shape, test,
                               seed=seed, n_draws=n_draws, inflation=inflation,
                               defensive=defensive)
            n_classes = sum(v > 0 for v in outcomes.outcome_counts(test).values())
            out.append(ScoreRow(table, learned, predicted, len(test), n_classes,
                                {k: asdict(v) for k, v in scores.items()},
                                time.perf_counter() - t0))
            if progress:
                print(format_rows(out[-1:]), flush=True)
    return out


VALIDATION_SEEDS = (1001, 1002, 1003)
"""Seeds of the experiments that choose the sampler's settings (the reported tables use 0)."""

VALIDATION_ROWS = (("polyflap", "polyflap"), ("box", "box"))

"""The rows the settings are chosen on: each object predicted after learning itself."""

MULTIPLIERS = (0.5, 1.0, 1.5, 2.0)
"""The multiples of the one-step inflation compared on validation."""


def calibration_error(s: Scores | dict) -> float:
    """Mean absolute gap between coverage and level over the 50% / 90% regions of position and
    yaw: what the validation runs minimise."""
    d = asdict(s) if isinstance(s, Scores) else s
    gaps = [abs(d[k][str(lv)] - lv) for k in ("coverage_position", "coverage_yaw")
            for lv in metrics.COVERAGE_LEVELS]
    return float(np.mean(gaps))


def validate(*, scale: str = "small", seeds=VALIDATION_SEEDS, rows=VALIDATION_ROWS,
             multipliers=MULTIPLIERS, n_draws: int = DEFAULT_DRAWS, workers: int = 1,
             coordinates=tuple(range(6)), base=None, defensive=(DEFAULT_DEFENSIVE,),
             log=print) -> dict:
    """Choose the inflation on the validation rows and seeds: first the per-coordinate
    inflation that matches the one-step spread (:func:`fit_inflation`, pooled; ``base`` when
    given), kept on ``coordinates`` only (1 on the others), then the multiple of it whose drawn
    final poses are best calibrated (:func:`calibration_error`, mean over rows and seeds).
    Every multiple is run with every weight in ``defensive`` (the fixed spread's share of each
    step's mixture, :func:`score_row`); a run with a weight above 0 also scores the NLPD (6-D
    and planar) of ``poe`` and of the fixed spread. Returns {"per_coordinate", "runs",
    "errors", "choice", "multiplier"} (``errors`` and the choice over the runs of the first
    weight)."""
    sizes = SCALES[scale]
    cases = []
    for seed in seeds:
        models = {}
        for learned, predicted in rows:
            if learned not in models:
                learn = sim.collect(learned, sizes.learn_trials,
                                    seed=seed_for(seed, "learn", learned), workers=workers,
                                    progress=False)
                fixed = (fit_fixed(learn, seed=seed, physics=False)[0]
                         if any(w > 0 for w in defensive) else None)
                models[learned] = (PushPredictor().fit(learn), fixed)
            test = sim.collect(predicted, sizes.test_trials,
                               seed=seed_for(seed, "test", predicted), workers=workers,
                               progress=False)
            cases.append((seed, learned, predicted, *models[learned], test))
    if base is None:
        res = np.concatenate([standardised_residuals(m, t.shape, t, seed=s)
                              for s, _, _, m, _, t in cases])
        base = fit_inflation(res)
        log(json.dumps({"per_coordinate": base.tolist(), "steps": len(res)}))
    base = np.where(np.isin(np.arange(6), coordinates), np.asarray(base, dtype=np.float64), 1.0)
    runs = []
    for mult in multipliers:
        c = base * mult
        for weight in defensive:
            for seed, learned, predicted, model, fixed, test in cases:
                dfn = (weight, fixed.step_cov) if weight else None
                truths = [tr.object_pose[-1] for tr in test]
                draws = [model.sample_trajectories(test.shape, tr.object_pose[0], tr.finger_pose,
                                                   n_draws, seed=seed_for(seed, "draw", str(k)),
                                                   inflation=c, defensive=dfn)
                         for k, tr in enumerate(test)]
                sc = Scores()
                sc.coverage_position, sc.coverage_yaw = _coverage([d[:, -1] for d in draws],
                                                                  truths)
                sc.energy_cm = _energy(test.shape, [d[:, -1] for d in draws], truths, seed)
                sc.brier = float(np.mean([metrics.brier_score(
                    outcomes.class_probabilities(d), outcomes.classify(tr.object_pose))
                    for d, tr in zip(draws, test)]))
                run = {"seed": seed, "learned": learned, "predicted": predicted,
                       "multiplier": mult, "defensive": weight, "scores": asdict(sc),
                       "calibration_error": calibration_error(sc)}
                if fixed is not None:
                    for key, coords in (("nlpd", None), ("nlpd_planar", PLANAR)):
                        mine, theirs = step_scores(model, test.shape, test, seed=seed,
                                                   inflation=c, fixed=fixed, defensive=weight,
                                                   coordinates=coords)
                        run["scores"][key] = metrics.nlpd(mine)
                        run[f"fixed_{key}"] = metrics.nlpd(theirs)
                runs.append(run)
                log(json.dumps(runs[-1]))
    first = [r for r in runs if r["defensive"] == defensive[0]]
    err = {m: float(np.mean([r["calibration_error"] for r in first if r["multiplier"] == m]))
           for m in multipliers}
    best = min(multipliers, key=lambda m: err[m])
    return {"per_coordinate": base.tolist(), "runs": runs, "errors": err,
            "choice": (base * best).tolist(), "multiplier": best}


def pooled_reliability(rows: list[ScoreRow]) -> dict:
    """{method: {"position" | "yaw": {level: coverage}}} pooled over the rows' test trials."""
    out: dict = {}
    for name in rows[0].scores if rows else []:
        by: dict = {}
        for quantity, key in (("position", "coverage_position"), ("yaw", "coverage_yaw")):
            n = sum(r.n_test_trials for r in rows if r.scores[name][key])
            if n == 0:
                continue
            by[quantity] = {lv: sum(r.scores[name][key][lv] * r.n_test_trials for r in rows
                                    if r.scores[name][key]) / n
                            for lv in next(r.scores[name][key] for r in rows
                                           if r.scores[name][key])}
        if by:
            out[name] = by
    return out


def _fmt(v, spec=".2f") -> str:
    return "-" if v is None else format(v, spec)


def format_rows(rows: list[ScoreRow]) -> str:
    """A plain-text table: per row and method, coverage 50/90 (position, yaw), NLPD (6-D and
    planar), energy score (cm) and Brier score."""
    head = "table   learned -> predicted  method  pos50 pos90 yaw50 yaw90  nlpd  nlpd_planar"
    lines = [head + "  ES_cm  brier"]
    for r in rows:
        for name, s in r.scores.items():
            cp, cy = s["coverage_position"], s["coverage_yaw"]
            lines.append(
                f"{r.table} {r.learned} -> {r.predicted}  {name}  "
                f"{_fmt(cp.get('0.5'))} {_fmt(cp.get('0.9'))} {_fmt(cy.get('0.5'))} "
                f"{_fmt(cy.get('0.9'))}  {_fmt(s['nlpd'], '.1f')}  "
                f"{_fmt(s.get('nlpd_planar'), '.1f')}  {_fmt(s['energy_cm'])}  "
                f"{_fmt(s['brier'], '.3f')}")
    return "\n".join(lines)


def main(argv=None) -> int:
    """``pushrs experiment scores [--tables ...] [--scale S] [--seed N] [--draws N]
    [--inflation C] [--defensive W] [--out DIR]``."""
    p = argparse.ArgumentParser(
        prog="pushrs experiment scores",
        description="Score poe's predictive distributions on the rows of Tables I-III: "
                    "coverage of 50%%/90%% regions, NLPD, energy score, Brier score, beside a "
                    "fixed spread around poe and a physics engine (docs/uncertainty.md).")
    p.add_argument("--tables", nargs="+", choices=TABLES, default=list(TABLES))
    p.add_argument("--scale", choices=sorted(SCALES), default="small")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--draws", type=int, default=DEFAULT_DRAWS,
                   help=f"trajectories drawn per test trial (default: {DEFAULT_DRAWS})")
    p.add_argument("--inflation", type=float, nargs="+", default=None,
                   help="factor on the Laplace standard deviations, one or six (per motion "
                        "coordinate; default: pushrs.model.sample.DEFAULT_INFLATION)")
    p.add_argument("--defensive", type=float, default=DEFAULT_DEFENSIVE,
                   help="weight of the fixed spread in poe's step mixtures, in [0, 1) "
                        f"(default: {DEFAULT_DEFENSIVE})")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--no-physics", action="store_true", help="leave out the engine's row")
    p.add_argument("--out", default="out")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.draws < 2:
        p.error(f"--draws: expected at least 2, got {args.draws}")
    if not 0.0 <= args.defensive < 1.0:
        p.error(f"--defensive: expected a weight in [0, 1), got {args.defensive}")
    try:
        inflation = sample.check_inflation(args.inflation[0] if args.inflation
                                           and len(args.inflation) == 1 else args.inflation)
    except ValueError as exc:
        p.error(f"--{exc}")
    t0 = time.perf_counter()
    rows = run(args.tables, scale=args.scale, seed=args.seed, n_draws=args.draws,
               inflation=inflation, workers=args.workers, physics=not args.no_physics,
               progress=not args.no_progress, defensive=args.defensive)
    total = time.perf_counter() - t0
    text = format_rows(rows)
    print(text)
    print(f"total {total:.0f} s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plots.reliability_diagram(pooled_reliability(rows), out / "scores_reliability.png")
    atomic_write_text(out / "scores.json", json.dumps(
        {"meta": {"scale": args.scale, "seed": args.seed, "draws": args.draws,
                  "inflation": inflation.tolist(), "defensive": args.defensive,
                  "seconds": total},
         "rows": [asdict(r) for r in rows]}, indent=1))
    return 0
