"""Compare settings of the predictor on the validation sets (pushrs.validation's protocol).

    MUJOCO_GL=osmesa python benches/validate.py --set max_samples=256 --set max_samples=192 \
        [--set local_linear=none,d_max=6] [--baselines follow static] [--learn 100] \
        [--val 30 50] [--pairs polyflap:polyflap box:box] [--cache DIR] [--json out.json] \
        [--against other.json] [--plan [--plan-tasks 20]]

Each ``--set`` is one setting: comma-separated ``name=value`` changes from the default
:class:`pushrs.PushPredictor` (``--set default`` or ``--set ''``: no change). Values are read as
None (``none``), booleans (``true``/``false``), integers, floats, else strings. For every
learnt -> predicted pair it prints, per setting and baseline: E (cm, mean ± s.e.m.) on each
validation set and over all of them, E per true outcome class (none / slide / tilt / topple),
the outcome agreement, and the paired per-trial difference from the first setting.

The learning (seed 1001) and validation (seeds 1002, 1003) sets are collected once into
``--cache`` (default ``$PUSHRS_CACHE/validation`` or ``~/.cache/pushrs/validation``).

``--json`` keeps every figure and the per-trial errors. A change that is a build rather than a
setting is validated by running the same command under each build's ``PYTHONPATH``, the second
with ``--against`` the first's JSON: it prints each setting's paired difference from the same
setting of the other build. ``--plan`` also runs the planner's validation suites (box-planar and
polyflap-planar, suite seeds 101-103, ``--plan-tasks`` tasks each) with each setting's model,
learnt from the planner's mixed learning trials, and prints the tasks reached and those won and
lost against the first setting.
"""

from __future__ import annotations

import argparse
import json
import os

from pushrs import validation


def parse_value(text: str):
    """``"none"`` -> None, ``"true"``/``"false"`` -> bool, else int, float or the string."""
    low = text.strip().lower()
    if low == "none":
        return None
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text.strip()


def parse_setting(text: str) -> dict:
    """``"max_samples=256,local_linear=none"`` -> ``{"max_samples": 256, "local_linear": None}``.

    Raises:
        ValueError: a change without ``=``.
    """
    if text.strip().lower() in ("", "default"):
        return {}
    out = {}
    for part in text.split(","):
        name, sep, value = part.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--set: expected name=value, got {part!r}")
        out[name.strip()] = parse_value(value)
    return out


def _cell(e: float | None) -> str:
    return "-" if e is None else f"{e:.2f}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", dest="settings", action="append", default=None,
                    help="one setting: name=value[,name=value...] (repeat to compare)")
    ap.add_argument("--baselines", nargs="*", default=["follow"])
    ap.add_argument("--learn", type=int, default=validation.LEARN_TRIALS)
    ap.add_argument("--val", type=int, nargs="+", default=list(validation.VALIDATION_TRIALS))
    ap.add_argument("--pairs", nargs="+", default=None, help="learnt:predicted object pairs")
    ap.add_argument("--cache", default=None,
                    help="folder of the collected sets (default: the per-user cache)")
    ap.add_argument("--workers", type=int, default=None, help="collection processes")
    ap.add_argument("--json", default=None, help="also write the figures here")
    ap.add_argument("--against", default=None,
                    help="the --json of another build's run: pair each setting with it")
    ap.add_argument("--plan", action="store_true", help="also run the planning suites")
    ap.add_argument("--plan-tasks", type=int, default=validation.PLAN_TASKS)
    a = ap.parse_args(argv)
    try:
        settings = [parse_setting(s) for s in (a.settings or ["default"])]
    except ValueError as e:
        ap.error(str(e))
    pairs = [tuple(p.split(":", 1)) for p in a.pairs] if a.pairs else None
    if pairs and any(len(p) != 2 for p in pairs):
        ap.error("--pairs: expected learnt:predicted")
    shapes = tuple(dict.fromkeys(s for p in pairs for s in p)) if pairs else validation.SHAPES
    sets = validation.validation_sets(a.cache, shapes=shapes, learn_trials=a.learn,
                                      validation_trials=a.val, pairs=pairs, workers=a.workers)

    def progress(pair, name, results):
        cells = "  ".join(f"{s}: {r.error_cm:.3f} ± {r.error_sem_cm:.3f}"
                          for s, r in zip(sets.seeds, results))
        print(f"  {pair[0]} -> {pair[1]}  {name}  {cells}", flush=True)

    cmp = validation.compare(settings, sets, baselines=a.baselines, progress=progress)
    out: dict = {}
    print()
    for pair in sets.pairs:
        print(f"{pair[0]} -> {pair[1]} (validation seeds {', '.join(map(str, sets.seeds))})")
        print("| setting | " + " | ".join(f"E {s}" for s in sets.seeds)
              + " | E | none / slide / tilt / topple | agreement | paired vs first |")
        print("|---" * (len(sets.seeds) + 5) + "|")
        rows = out.setdefault(f"{pair[0]}->{pair[1]}", {})
        for name in cmp.names:
            e, sem = cmp.error(pair, name)
            by = cmp.by_outcome(pair, name)
            d = cmp.paired(pair, name) if name != cmp.names[0] else None
            per_set = [f"{r.error_cm:.2f} ± {r.error_sem_cm:.2f}"
                       for r in cmp.results[pair][name]]
            print(f"| {name} | " + " | ".join(per_set) + f" | {e:.3f} ± {sem:.3f} | "
                  + " / ".join(_cell(v) for v in by.values())
                  + f" | {100 * cmp.agreement(pair, name):.0f}% | "
                  + ("-" if d is None else str(d)) + " |")
            rows[name] = {"E": e, "sem": sem, "by_outcome": by,
                          "agreement": cmp.agreement(pair, name),
                          "per_set": {str(s): r.error_cm for s, r in
                                      zip(sets.seeds, cmp.results[pair][name])},
                          "paired": None if d is None else {"mean": d.mean, "sem": d.sem,
                                                            "n": d.n},
                          "per_trial": cmp.per_trial(pair, name).tolist()}
        print()
    if a.against:
        against(out, a.against)
    if a.plan:
        plan(settings, a)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


def against(out: dict, path: str) -> None:
    """Print each (pair, setting) of this run minus the same of the run saved in ``path``."""
    with open(path) as f:
        other = json.load(f)
    print(f"this build minus {path}, paired per trial:")
    for pair, rows in out.items():
        for name, row in rows.items():
            o = other.get(pair, {}).get(name)
            if o is None or len(o.get("per_trial", [])) != len(row["per_trial"]):
                print(f"  {pair} {name}: not in {path} (or other trials)")
                continue
            d = validation.paired(o["per_trial"], row["per_trial"])
            print(f"  {pair} {name}: {o['E']:.3f} -> {row['E']:.3f}  {d}  agreement "
                  f"{100 * o['agreement']:.0f}% -> {100 * row['agreement']:.0f}%")
    print()


def plan(settings: list[dict], a: argparse.Namespace) -> None:
    """The planner's validation suites with each setting."""
    shapes = [shape for _, shape in validation.PLAN_SUITES]
    learn = validation.plan_learning_sets(a.cache, shapes=shapes, learn_trials=a.learn,
                                          workers=a.workers)
    cmp = validation.plan_compare(
        settings, learn, tasks=a.plan_tasks,
        progress=lambda suite, name, ok: print(f"  plan {suite} {name}: {sum(ok)} of {len(ok)}",
                                               flush=True))
    print()
    for suite, _ in validation.PLAN_SUITES:
        for name in cmp.names:
            ok = cmp.success[(suite, name)]
            won, lost = cmp.won_lost(suite, name)
            vs = "" if name == cmp.names[0] else f" (won {won}, lost {lost})"
            print(f"plan {suite} {name}: {sum(ok)} of {len(ok)} tasks{vs}")


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    main()
