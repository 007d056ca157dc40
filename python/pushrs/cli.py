"""The ``pushrs`` command line: collect pushes, fit, predict, run the paper's experiments.

User errors (bad arguments, missing or foreign files) print one line ``pushrs: error: ...`` and
exit with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


class UserError(Exception):
    """An error the user can fix; printed as one line."""


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _shape_name(text: str) -> str:
    from pushrs import shapes

    if text not in shapes.PRESET_NAMES:
        raise argparse.ArgumentTypeError(
            f"unknown shape {text!r}; choose from {', '.join(shapes.PRESET_NAMES)}"
        )
    return text


def _add_common(p: argparse.ArgumentParser, *, workers=True) -> None:
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    if workers:
        p.add_argument("--workers", type=_positive_int, default=None,
                       help="simulation worker processes (default: all cores)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")


def _add_de(p: argparse.ArgumentParser) -> None:
    p.add_argument("--popsize", type=_positive_int, default=None,
                   help="differential evolution population (default: the predictor's, 90)")
    p.add_argument("--generations", type=_positive_int, default=None,
                   help="differential evolution generations (default: the predictor's, 100)")


def _de_config(args) -> dict:
    out = {}
    if args.popsize is not None:
        out["popsize"] = args.popsize
    if args.generations is not None:
        out["max_generations"] = args.generations
    return out


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``pushrs`` (exposed for documentation and tests)."""
    from pushrs import __version__, experiments
    from pushrs.experiments import SCALES
    from pushrs.predictor import BANDWIDTH_RULES, METHODS

    parser = argparse.ArgumentParser(
        prog="pushrs",
        description="Learn to predict how pushed objects move (Kopicki et al.), in MuJoCo.",
    )
    parser.add_argument("--version", action="version", version=f"pushrs {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("collect", help="simulate random push trials and save a dataset")
    p.add_argument("--shape", type=_shape_name, required=True, help="object preset")
    p.add_argument("--trials", type=_positive_int, required=True, help="number of trials")
    p.add_argument("--out", required=True, help="dataset file to write (.npz)")
    _add_common(p)

    p = sub.add_parser("fit", help="learn a predictor from a dataset and save it")
    p.add_argument("dataset", help="dataset file written by 'pushrs collect'")
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    p.add_argument("--method", choices=METHODS, default="poe", help="prediction method")
    p.add_argument("--representation", choices=("gravity", "paper"), default="gravity",
                   help="global expert's features (default: gravity; paper: eq. 6 as printed)")
    p.add_argument("--bandwidth", choices=BANDWIDTH_RULES, default=BANDWIDTH_RULES[0],
                   help="kernel bandwidth rule (default: %(default)s)")
    _add_de(p)
    p.add_argument("--no-progress", action="store_true", help=argparse.SUPPRESS)

    p = sub.add_parser("predict", help="simulate fresh test trials, predict them, print errors")
    p.add_argument("model", help="model file written by 'pushrs fit'")
    p.add_argument("--shape", type=_shape_name, required=True, help="object preset to predict")
    p.add_argument("--trials", type=_positive_int, default=10, help="test trials (default: 10)")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=["poe", "static"])
    _add_common(p)

    p = sub.add_parser("experiment", help="run Fig. 6 or Table I, II or III of the paper")
    p.add_argument("name", choices=("fig6", "table1", "table2", "table3"))
    p.add_argument("--scale", choices=sorted(SCALES), default="small",
                   help="small: minutes; paper: the paper's sample counts (default: small)")
    p.add_argument("--out", default="out", help="folder for CSV, JSON and PNG (default: out)")
    p.add_argument("--methods", nargs="+", choices=experiments.METHODS,
                   default=list(experiments.METHODS),
                   help="poe: this library's predictor; poe-paper: the paper's; the rest: "
                        "baselines (default: all)")
    _add_de(p)
    _add_common(p)

    sub.add_parser("shapes", help="list the object presets with their dimensions")
    return parser


def _cmd_collect(args) -> int:
    from pushrs import outcomes, sim

    start = time.perf_counter()
    data = sim.collect(args.shape, args.trials, seed=args.seed, workers=args.workers,
                       progress=not args.no_progress)
    data.save(args.out)
    took = time.perf_counter() - start
    counts = outcomes.outcome_counts(data)
    print(f"wrote {args.out}: {len(data)} trials, {data.n_samples} samples, "
          f"{len(data.failures)} failed, {took:.1f} s ({len(data) / took:.2f} trials/s)")
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def _cmd_fit(args) -> int:
    from pushrs import Dataset, PushPredictor

    data = _load(Dataset.load, args.dataset, "dataset")
    model = PushPredictor(method=args.method, representation=args.representation,
                          bandwidth=args.bandwidth, **_de_config(args)).fit(data)
    model.save(args.out)
    print(f"wrote {args.out}: {model.n_samples} samples, method {args.method}")
    return 0


def _cmd_predict(args) -> int:
    from pushrs import PushPredictor, outcomes, sim
    from pushrs.experiments import Row, evaluate, format_table

    model = _load(PushPredictor.load, args.model, "model")
    test = sim.collect(args.shape, args.trials, seed=args.seed, workers=args.workers,
                       progress=not args.no_progress)
    results = evaluate(model, test, methods=args.methods, seed=args.seed,
                       progress=not args.no_progress, label=args.shape)
    row = Row("/".join(s.get("name", "?") for s in model.training_shapes), args.shape,
              model.n_samples, len(test), None, results, outcomes.outcome_counts(test))
    print(format_table([row], args.methods))
    return 0


def _cmd_experiment(args) -> int:
    from pushrs import experiments

    out = experiments.run(args.name, scale=args.scale, seed=args.seed, out_dir=args.out,
                          workers=args.workers, progress=not args.no_progress,
                          methods=args.methods, config=_de_config(args))
    print(f"{args.name} (scale {args.scale}, seed {args.seed}), E in cm, mean ± s.e.m.:")
    print(out["table"])
    print(f"wall time {out['seconds']:.0f} s; wrote " + ", ".join(out["files"].values()))
    return 0


def _cmd_shapes(args) -> int:
    from pushrs import shapes

    rows = [("name", "kind", "extent x y z [cm]")]
    for name in shapes.PRESET_NAMES:
        s = shapes.preset(name)
        ext = np.asarray(s.extent) * 100
        rows.append((name, type(s).__name__, " x ".join(f"{v:.1f}" for v in ext)))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
    return 0


def _load(loader, path, what):
    try:
        return loader(path)
    except FileNotFoundError:
        raise UserError(f"{what} file not found: {path}") from None
    except ValueError as exc:
        raise UserError(str(exc)) from None


COMMANDS = {
    "collect": _cmd_collect,
    "fit": _cmd_fit,
    "predict": _cmd_predict,
    "experiment": _cmd_experiment,
    "shapes": _cmd_shapes,
}


def main(argv=None) -> int:
    """Entry point of the ``pushrs`` command."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except (UserError, ValueError) as exc:
        print(f"pushrs: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pushrs: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
