"""The ``pushrs`` command line: collect pushes, fit, predict, run the paper's experiments.

User errors (bad arguments, missing or foreign files) print one line ``pushrs: error: ...`` and
exit with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

#: Failed simulations tolerated before the trial that 'pushrs render' looks for.
MAX_SKIPPED_TRIALS = 10


class UserError(Exception):
    """An error the user can fix; printed as one line."""


def _int_at_least(minimum: int, expected: str):
    """An argparse type: an integer >= `minimum`, else an error saying `expected`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {value}")
        return value

    return parse


_positive_int = _int_at_least(1, "a positive integer")
_non_negative_int = _int_at_least(0, "an integer >= 0")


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
    p.add_argument("--per-trial", action="store_true",
                   help="also print each test trial's error (pick one to 'pushrs render')")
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

    p = sub.add_parser(
        "render", help="simulate a test trial, predict it, render both (PNG still, GIF/MP4 video)",
        description="Simulate test trial TRIAL of 'pushrs predict --seed SEED' (the same trial and "
                    "prediction), predict it with MODEL and render the simulated object solid and "
                    "the prediction as a blue ghost. Needs MUJOCO_GL=osmesa (or egl) without a "
                    "display.")
    p.add_argument("--shape", type=_shape_name, required=True, help="object preset")
    p.add_argument("--model", default=None,
                   help="model file written by 'pushrs fit' (default: render the simulation only)")
    p.add_argument("--method", choices=METHODS, default="poe", help="prediction method")
    p.add_argument("--trial", type=_non_negative_int, default=0,
                   help="index of the test trial, as in 'pushrs predict --per-trial' (default: 0)")
    p.add_argument("--out", nargs="+", required=True, metavar="PATH",
                   help="files to write: .png/.jpg (one step), .gif/.mp4 (video); several allowed")
    p.add_argument("--step", type=int, default=None,
                   help="sample shown in an image (default: the last; negative counts back)")
    p.add_argument("--stride", type=_positive_int, default=1,
                   help="video: draw every N-th sample (default: 1)")
    p.add_argument("--fps", type=_positive_int, default=10, help="video frame rate (default: 10)")
    p.add_argument("--width", type=_positive_int, default=480, help="pixels (default: 480)")
    p.add_argument("--height", type=_positive_int, default=360, help="pixels (default: 360)")
    p.add_argument("--title", default=None, help="caption line above the time and error")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")

    from pushrs.plan import cli as plan_cli

    plan_cli.add_parsers(sub, shape_type=_shape_name, positive_int=_positive_int)

    sub.add_parser("shapes", help="list the object presets with their dimensions")
    sub.add_parser("bench", add_help=False,
                   help="benchmark the prediction step (see 'pushrs bench --help')")
    return parser


def _cmd_collect(args) -> int:
    from pushrs import outcomes, sim

    _out_folder(args.out)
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
    _out_folder(args.out)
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
    if args.per_trial:
        print()
        print(_per_trial_table(test, results, args.methods))
    return 0


def _per_trial_table(test, results, methods) -> str:
    from pushrs import outcomes

    rows = [["trial", "outcome", *(f"{m} E [cm]" for m in methods)]]
    for k, trial in enumerate(test):
        rows.append([str(k), outcomes.classify(trial.object_pose),
                     *(f"{results[m].per_trial_cm[k]:.2f}" for m in methods)])
    return _align(rows)


def _align(rows: list[list[str]]) -> str:
    """Aligned text table: the first column left, the others right, a rule under the header."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]

    def line(r):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(r, widths)))

    return "\n".join([line(rows[0]), "  ".join("-" * w for w in widths),
                      *(line(r) for r in rows[1:])])


def _cmd_render(args) -> int:
    import os

    from pushrs import PushPredictor, metrics
    from pushrs.experiments import _seed_for
    from pushrs.render import IMAGE_EXTS, VIDEO_EXTS

    for path in args.out:
        ext = os.path.splitext(path)[1].lower()
        if ext not in IMAGE_EXTS + VIDEO_EXTS:
            raise UserError(f"--out: expected a .png, .jpg, .gif or .mp4 file, got {path!r}")
        _out_folder(path)
    model = None
    if args.model is not None:
        model = _load(PushPredictor.load, args.model, "model").with_config(method=args.method)
    trial = _test_trial(args.shape, args.seed, args.trial)
    pred = None
    if model is not None:
        pred = model.predict_trajectory(trial.shape, trial.object_pose[0], trial.finger_pose,
                                        seed=_seed_for(args.seed, "predict", str(args.trial)))
        err = metrics.trajectory_error(trial.shape, trial.object_pose, pred,
                                       seed=_seed_for(args.seed, "points", str(args.trial)))
        print(f"trial {args.trial} (seed {args.seed}) of {args.shape}: {args.method} "
              f"E = {err * 100:.2f} cm")
    try:
        _render_outputs(args, trial, pred)
    except RuntimeError as exc:  # no OpenGL backend
        raise UserError(str(exc)) from None
    return 0


def _test_trial(shape, seed: int, index: int):
    """Trial `index` of ``sim.collect(shape, n, seed=seed)`` for any n > index (what 'pushrs
    predict --seed' predicts): collections draw prefix-stable seeds and leave failed trials out."""
    from pushrs import SimulationError, sim
    from pushrs.sim.collect import trial_seeds

    found = -1
    for trial_seed in trial_seeds(seed, index + 1 + MAX_SKIPPED_TRIALS):
        try:
            trial = sim.run_trial(shape, trial_seed)
        except (SimulationError, ValueError):
            continue
        found += 1
        if found == index:
            return trial
    raise UserError(f"no test trial {index} for seed {seed}: too many failed simulations")


def _render_outputs(args, trial, pred) -> None:
    import os
    import warnings

    from pushrs import render

    common = {"width": args.width, "height": args.height,
              "caption": args.title if args.title is not None else True}
    frames = None  # the video's frames, drawn once for every video file asked for
    for path in args.out:
        if os.path.splitext(path)[1].lower() in render.IMAGE_EXTS:
            step = -1 if args.step is None else args.step
            if not -trial.n_steps <= step < trial.n_steps:
                raise UserError(f"--step: {step} out of range for a trial of {trial.n_steps} "
                                "samples")
            written = render.save(render.trial(trial, pred, step=step, **common), path)
        else:
            if frames is None:
                frames = render.trial(trial, pred, stride=args.stride,
                                      progress=not args.no_progress, **common)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                written = render.save(frames, path, fps=args.fps)
            for w in caught:
                print(f"pushrs: note: {w.message}", file=sys.stderr)
        print(f"wrote {written}")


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
        rows.append((name, s.kind, " x ".join(f"{v:.1f}" for v in ext)))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
    return 0


def _out_folder(path) -> None:
    """Create the folder of an output file (like ``mkdir -p``)."""
    import os

    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out: cannot create folder {folder}: {exc.strerror}") from None


def _load(loader, path, what):
    import os

    if not os.path.exists(path):  # loaders may report a missing file as a foreign one
        raise UserError(f"{what} file not found: {path}")
    try:
        return loader(path)
    except FileNotFoundError:
        raise UserError(f"{what} file not found: {path}") from None
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _cmd_plan(args) -> int:
    from pushrs.plan import cli as plan_cli

    return plan_cli.cmd_plan(args, load=_load, user_error=UserError, out_folder=_out_folder)


def _cmd_plan_suite(args) -> int:
    from pushrs.plan import cli as plan_cli

    return plan_cli.cmd_plan_suite(args, user_error=UserError, out_folder=_out_folder)


COMMANDS = {
    "collect": _cmd_collect,
    "fit": _cmd_fit,
    "predict": _cmd_predict,
    "experiment": _cmd_experiment,
    "shapes": _cmd_shapes,
    "render": _cmd_render,
    "plan": _cmd_plan,
    "plan-suite": _cmd_plan_suite,
}


def main(argv=None) -> int:
    """Entry point of the ``pushrs`` command."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["bench"]:
        # The benchmark has its own parser (pushrs.bench); hand it every argument unparsed.
        from pushrs import bench

        return bench.main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except (UserError, ValueError) as exc:
        print(f"pushrs: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into a command that stopped reading (e.g. head)
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141
    except OSError as exc:  # a file that cannot be written: permissions, a full disk
        where = f": {exc.filename}" if exc.filename else ""
        print(f"pushrs: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pushrs: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
