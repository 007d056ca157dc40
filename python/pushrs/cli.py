"""The ``pushrs`` command line: collect pushes, fit, predict, run the paper's experiments.

User errors (bad arguments, missing, foreign or hostile files, errors of the core) print one
line ``pushrs: error: ...`` naming the argument or file and exit with status 2, without a
traceback; ``--debug`` (or the environment variable ``PUSHRS_DEBUG=1``) shows the traceback
instead. No command writes its output over one of its inputs.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

#: Failed simulations tolerated before the trial that 'pushrs render' looks for.
MAX_SKIPPED_TRIALS = 10
#: Largest trial index of 'pushrs render' (it simulates the trials before it one by one).
MAX_TRIAL_INDEX = 9_999
#: Largest trial count of 'collect' and 'predict'.
MAX_TRIALS = 1_000_000
#: Largest worker-process count.
MAX_WORKERS = 1024
#: Largest image side in pixels, frame rate and video stride of 'pushrs render'.
MAX_PIXELS = 8192
MAX_FPS = 1000
MAX_STRIDE = 100_000


class UserError(Exception):
    """An error the user can fix; printed as one line."""


def _no_overwrite(out, *inputs, name: str = "--out") -> None:
    """Refuse, before any work, an output that is one of the inputs ((argument, path) pairs;
    the same file after resolving links, or inside an input folder)."""
    from pushrs._files import refuse_same_file

    for path in out if isinstance(out, (list, tuple)) else [out]:
        try:
            refuse_same_file(path, inputs, name)
        except ValueError as exc:
            raise UserError(str(exc)) from None


def _mesh_input(shape):
    """("--shape", path) of a mesh --shape (read from a file), else ("--shape", None)."""
    params = getattr(shape, "params", None) or {}
    return "--shape", params.get("source") if getattr(shape, "kind", None) == "mesh" else None


#: Where 'pushrs collect --out FILE' keeps its simulated trials until the file is written.
CHECKPOINT_SUFFIX = ".collecting"


def _int_at_least(minimum: int, expected: str, maximum: int | None = None):
    """An argparse type: an integer in [`minimum`, `maximum`], else an error saying `expected`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {value}")
        return value

    return parse


def _int_in(minimum: int, maximum: int):
    what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
    return _int_at_least(minimum, f"{what} <= {maximum}", maximum)


_positive_int = _int_at_least(1, "a positive integer")
_non_negative_int = _int_at_least(0, "an integer >= 0")
_seed = _int_at_least(0, "an integer seed in [0, 2**64)", 2**64 - 1)


#: File extensions --shape reads as a mesh (pushrs.shapes.mesh) instead of a preset name.
MESH_EXTS = (".obj", ".stl")


def _shape_name(text: str):
    """An argparse type: a preset name (returned as is), an .obj/.stl path (its Shape), a box
    "box:W,D,H" (metres) or an MIT outline "PATH/get_shape.m:ID" (`pushrs.datasets.mit_shape`)."""
    import os

    from pushrs import shapes

    if text.startswith("box:"):
        try:
            sizes = [float(v) for v in text[4:].split(",")]
            if len(sizes) != 3:
                raise ValueError(f"a box takes 3 sizes (width, depth, height), got {len(sizes)}")
            return shapes.box(*sizes)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"--shape {text!r}: {exc}") from None
    head, sep, shape_id = text.rpartition(":")
    if sep and head.endswith(".m"):
        from pushrs import datasets

        if not os.path.isfile(head):
            raise argparse.ArgumentTypeError(f"shapes file not found: {head}")
        try:
            return datasets.mit_shape(shape_id, head)
        except (OSError, ValueError) as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    if os.path.splitext(text)[1].lower() in MESH_EXTS:
        if not os.path.isfile(text):
            raise argparse.ArgumentTypeError(f"mesh file not found: {text}")
        try:
            return shapes.mesh(text)
        except (OSError, ValueError) as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    if text not in shapes.PRESET_NAMES:
        raise argparse.ArgumentTypeError(
            f"unknown shape {text!r}; choose from {', '.join(shapes.PRESET_NAMES)}, or give an "
            ".obj/.stl mesh path, box:W,D,H or get_shape.m:ID"
        )
    return text


def _pusher_spec(text: str):
    """An argparse type: a pusher spec such as sphere:0.015, rod:0.005,0.1 or plate:0.06,0.01."""
    from pushrs import pushers

    try:
        return pushers.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _shape_label(shape) -> str:
    return shape if isinstance(shape, str) else shape.name


def _add_common(p: argparse.ArgumentParser, *, workers=True) -> None:
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default: 0)")
    if workers:
        from pushrs.sim.engines import MIN_PARALLEL_TASKS

        p.add_argument("--workers", type=_int_in(1, MAX_WORKERS), default=None,
                       help="simulation worker processes (default: all cores; this process "
                            f"alone for fewer than {MIN_PARALLEL_TASKS} trials)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")


def _add_collect_scale(p: argparse.ArgumentParser) -> None:
    p.add_argument("--resume", action="store_true",
                   help="continue the sharded collection in the folder --out (after a kill or "
                        "a Ctrl-C); the result equals an uninterrupted run")
    p.add_argument("--shard-size", type=_positive_int, default=None,
                   help="finished trials per shard of a folder --out (default: 100)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: worker processes on this machine; ray: Ray tasks "
                        "(pip install pushrs[ray]) (default: local)")
    p.add_argument("--address", default=None, metavar="HOST:PORT",
                   help="with --backend ray: join this Ray cluster (default: start a local Ray "
                        "with --workers CPUs)")


def _add_backend(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where predictions run: this process, or Ray tasks, one per method and "
                        "test trial (pip install pushrs[ray]) (default: local)")
    p.add_argument("--address", default=None, metavar="HOST:PORT",
                   help="with --backend ray: join this Ray cluster (default: a local Ray with "
                        "--workers CPUs)")


def _is_folder_out(path: str) -> bool:
    """A --out that names a folder: an existing one, or a path without a file extension."""
    import os

    return os.path.isdir(path) or not os.path.splitext(path)[1]


def _add_de(p: argparse.ArgumentParser) -> None:
    from pushrs import _core

    p.add_argument("--popsize", type=_int_in(1, _core.MAX_POPSIZE), default=None,
                   help="differential evolution population (default: the predictor's, 90)")
    p.add_argument("--generations", type=_int_in(1, _core.MAX_GENERATIONS), default=None,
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
    from pushrs import experiments
    from pushrs._core import __version__
    from pushrs.experiments import SCALES
    from pushrs.features import REPRESENTATIONS
    from pushrs.model.config import BANDWIDTH_RULES, METHODS, PredictorConfig

    parser = argparse.ArgumentParser(
        prog="pushrs",
        description="Learn to predict how pushed objects move (Kopicki et al.), in MuJoCo.",
    )
    parser.add_argument("--version", action="version", version=f"pushrs {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an error (also: PUSHRS_DEBUG=1)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("collect", help="simulate random push trials and save a dataset")
    p.add_argument("--shape", type=_shape_name, required=True,
                   help="object preset, or an .obj/.stl mesh path")
    p.add_argument("--trials", type=_int_in(1, MAX_TRIALS), required=True,
                   help="number of trials")
    p.add_argument("--out", required=True,
                   help="dataset file to write (.npz), or a folder: a sharded dataset written "
                        "as trials finish")
    p.add_argument("--pusher", type=_pusher_spec, default=None, metavar="KIND:SIZES",
                   help="what the arm pushes with, sizes in metres: sphere:RADIUS, "
                        "rod:RADIUS,LENGTH (vertical) or plate:WIDTH,THICKNESS (upright) "
                        "(default: sphere:0.015)")
    p.add_argument("--pushes", choices=("random", "planner", "mixed"), default="random",
                   help="random: the paper's random trials (default); planner: the planner's "
                        "random pushes on an upright object (pushrs.plan.planner_trial); mixed: "
                        "half each, as the plan suites learn (a file --out only)")
    _add_collect_scale(p)
    _add_common(p)

    p = sub.add_parser("fit", help="learn a predictor from a dataset and save it")
    p.add_argument("dataset", help="dataset file or sharded folder written by 'pushrs collect'")
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    p.add_argument("--method", choices=METHODS, default="poe", help="prediction method")
    p.add_argument("--representation", choices=REPRESENTATIONS,
                   default=PredictorConfig.representation,
                   help="global expert's features (default: %(default)s; paper: eq. 6 as printed)")
    p.add_argument("--bandwidth", choices=BANDWIDTH_RULES, default=PredictorConfig.bandwidth,
                   help="kernel bandwidth rule (default: %(default)s)")
    _add_de(p)
    p.add_argument("--no-progress", action="store_true", help=argparse.SUPPRESS)

    p = sub.add_parser("predict", help="predict test trials (simulated, or --data), print errors")
    p.add_argument("model", help="model file written by 'pushrs fit'")
    p.add_argument("--shape", type=_shape_name, default=None,
                   help="object preset or .obj/.stl mesh to simulate test trials of (needed "
                        "without --data)")
    p.add_argument("--data", default=None, metavar="DATASET",
                   help="predict these trials instead of simulating: a dataset file (.npz, from "
                        "'pushrs collect' or 'pushrs import') or a sharded dataset folder")
    p.add_argument("--trials", type=_int_in(1, MAX_TRIALS), default=10,
                   help="test trials (default: 10)")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=["poe", "static"])
    p.add_argument("--per-trial", action="store_true",
                   help="also print each test trial's error (pick one to 'pushrs render')")
    _add_backend(p)
    _add_common(p)

    p = sub.add_parser("experiment", help="run Fig. 6 or Table I, II or III of the paper "
                       "('pushrs experiment mit --help': the real MIT pushes)")
    p.add_argument("name", choices=("fig6", "table1", "table2", "table3", "rod"),
                   help="rod: learn the box pushed by a vertical rod, predict box and "
                        "box-narrowed-40 (docs/world.md)")
    p.add_argument("--scale", choices=sorted(SCALES), default="small",
                   help="small: minutes; paper: the paper's sample counts (default: small)")
    p.add_argument("--out", default="out", help="folder for CSV, JSON and PNG (default: out)")
    p.add_argument("--methods", nargs="+", choices=experiments.METHODS, default=None,
                   help="poe: this library's predictor; poe-paper: the paper's; the rest: "
                        "baselines (default: all; at --scale small all but poe-paper and "
                        "four of the five physics-engine rows)")
    p.add_argument("--physics", action="store_true",
                   help="add a poe+physics-* row for every physics-engine row: the product with "
                        "that engine in it (docs/physics-expert.md)")
    p.add_argument("--physics-mode", choices=("residual", "expert"),
                   default=experiments.PHYSICS_MODE,
                   help="how the poe+physics-* rows use the engine (default: %(default)s)")
    _add_de(p)
    _add_backend(p)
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
    p.add_argument("--trial", type=_int_in(0, MAX_TRIAL_INDEX), default=0,
                   help="index of the test trial, as in 'pushrs predict --per-trial' (default: 0)")
    p.add_argument("--out", nargs="+", required=True, metavar="PATH",
                   help="files to write: .png/.jpg (one step), .gif/.mp4 (video); several allowed")
    p.add_argument("--step", type=int, default=None,
                   help="sample shown in an image (default: the last; negative counts back)")
    p.add_argument("--stride", type=_int_in(1, MAX_STRIDE), default=1,
                   help="video: draw every N-th sample (default: 1)")
    p.add_argument("--fps", type=_int_in(1, MAX_FPS), default=10,
                   help="video frame rate (default: 10)")
    p.add_argument("--width", type=_int_in(1, MAX_PIXELS), default=480,
                   help="pixels (default: 480)")
    p.add_argument("--height", type=_int_in(1, MAX_PIXELS), default=360,
                   help="pixels (default: 360)")
    p.add_argument("--title", default=None, help="caption line above the time and error")
    p.add_argument("--samples", type=_int_in(0, 64), default=0,
                   help="also draw this many trajectories from the model's predictive "
                        "distribution as light ghosts (default: 0)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default: 0)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")

    _add_import(sub)

    from pushrs.plan import cli as plan_cli

    plan_cli.add_parsers(sub, shape_type=_shape_name, positive_int=_positive_int)

    sub.add_parser("shapes", help="list the object presets with their dimensions")
    sub.add_parser("bench", add_help=False,
                   help="benchmark the prediction step (see 'pushrs bench --help')")
    return parser


def _cmd_collect(args) -> int:
    from pushrs import outcomes, sim
    from pushrs.sim.collect import DEFAULT_SHARD_SIZE

    if args.address is not None and args.backend != "ray":
        raise UserError("--address: only with --backend ray")
    sharded = _is_folder_out(args.out)
    if (args.resume or args.shard_size) and not sharded:
        raise UserError("--resume/--shard-size: need a folder --out (a sharded dataset), got "
                        f"the file {args.out!r}")
    if args.pushes != "random" and args.pusher is not None and args.pusher.kind != "sphere":
        raise UserError(f"--pusher: --pushes {args.pushes} pushes with a sphere, got "
                        f"{args.pusher.kind}")
    if args.pushes == "mixed" and sharded:
        raise UserError("--pushes mixed: is two collections; give a file --out, or collect "
                        "'random' and 'planner' into two folders")
    _no_overwrite(args.out, _mesh_input(args.shape))
    _out_folder(args.out, is_folder=sharded)
    start = time.perf_counter()
    extra = {"out": args.out, "resume": args.resume, "shard_size": args.shard_size} \
        if sharded else {}
    checkpoint = None
    if not sharded and args.pushes != "mixed":
        # Simulated trials go to shards beside the file as they finish (rerunning the same
        # command resumes them), so a failed final write loses none of them.
        checkpoint = args.out + CHECKPOINT_SUFFIX
        extra = {"out": checkpoint, "resume": True, "shard_size": DEFAULT_SHARD_SIZE}
    options = {"workers": args.workers, "progress": not args.no_progress,
               "pusher": args.pusher, "backend": args.backend, "address": args.address}
    if args.pushes == "mixed":  # two collections (a file --out only, checked above)
        from pushrs.plan.learning import learning_trials

        data = learning_trials(args.shape, args.trials, seed=args.seed, pushes="mixed",
                               **options)
    else:
        from pushrs.plan.learning import planner_trial

        trial = planner_trial if args.pushes == "planner" else None
        data = sim.collect(args.shape, args.trials, seed=args.seed, trial=trial, **options,
                           **extra)
    if len(data) == 0:
        first = data.failures[0]["error"] if data.failures else "no trial ran"
        raise UserError(f"collect: none of the {args.trials} trials of {_shape_label(args.shape)}"
                        f" succeeded, nothing written (first failure: {first})")
    if not sharded:
        try:
            data.save(args.out)
        except OSError as exc:
            raise UserError(f"--out: cannot write {args.out} ({exc.strerror or exc}); the "
                            f"{len(data)} simulated trials are kept in {checkpoint}: rerun the "
                            "same command to write the file without simulating again, or use "
                            "that folder as the dataset") from None
        if checkpoint is not None:
            import shutil

            shutil.rmtree(checkpoint, ignore_errors=True)
    took = time.perf_counter() - start
    counts = outcomes.outcome_counts(data)
    print(f"wrote {args.out}: {len(data)} trials, {data.n_samples} samples, "
          f"{len(data.failures)} failed, {took:.1f} s ({len(data) / took:.2f} trials/s)")
    if args.pusher is not None:
        print(f"pusher: {args.pusher}")
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def _cmd_fit(args) -> int:
    from pushrs.io import open_dataset
    from pushrs.model import PushPredictor

    _no_overwrite(args.out, ("dataset", args.dataset))
    data = _load(open_dataset, args.dataset, "dataset")
    _out_folder(args.out)
    model = PushPredictor(method=args.method, representation=args.representation,
                          bandwidth=args.bandwidth, **_de_config(args)).fit(data)
    model.save(args.out)
    print(f"wrote {args.out}: {model.n_samples} samples, method {args.method}")
    return 0


def _cmd_predict(args) -> int:
    from pushrs import outcomes, sim
    from pushrs.experiments import Row, format_table
    from pushrs.model import PushPredictor

    model = _load(PushPredictor.load, args.model, "model")
    if args.data is not None:
        from pushrs.io import open_dataset

        test = _load(open_dataset, args.data, "dataset")
        if args.shape is not None and _shape_label(args.shape) != test.shape.name:
            raise UserError(f"--shape: {_shape_label(args.shape)!r} differs from the dataset's "
                            f"shape {test.shape.name!r}; leave --shape out with --data")
        if len(test) == 0:
            raise UserError(f"--data: {args.data} holds no trials")
        from pushrs._contract import check_trials_pusher

        check_trials_pusher(model, test, f"--data: {args.data}")
    elif args.shape is None:
        raise UserError("--shape: needed to simulate test trials (or give --data)")
    else:
        # The test pushes use the pusher the model was learnt with.
        test = sim.collect(args.shape, args.trials, seed=args.seed, workers=args.workers,
                           progress=not args.no_progress, pusher=model.pusher)
    label = test.shape.name
    if args.address is not None and args.backend != "ray":
        raise UserError("--address: only with --backend ray")
    options = {"methods": args.methods, "seed": args.seed, "progress": not args.no_progress,
               "label": label}
    if args.backend == "ray":
        from pushrs.distributed import evaluate_ray

        results = evaluate_ray(model, test, address=args.address, workers=args.workers,
                               **options)
    else:
        from pushrs.evaluation import evaluate

        results = evaluate(model, test, workers=args.workers, **options)
    row = Row("/".join(s.get("name", "?") for s in model.training_shapes), label,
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

    from pushrs import metrics
    from pushrs.evaluation import seed_for
    from pushrs.model import PushPredictor
    from pushrs.render import IMAGE_EXTS, VIDEO_EXTS

    _no_overwrite(args.out, ("--model", args.model), _mesh_input(args.shape))
    for path in args.out:
        ext = os.path.splitext(path)[1].lower()
        if ext not in IMAGE_EXTS + VIDEO_EXTS:
            raise UserError(f"--out: expected a .png, .jpg, .gif or .mp4 file, got {path!r}")
        _out_folder(path)
    if args.step is not None:  # the trial's length is the protocol's: check before simulating
        from pushrs.sim import TrialConfig

        cfg = TrialConfig()
        n_steps = round(cfg.duration / cfg.sample_dt) + 1
        if not -n_steps <= args.step < n_steps:
            raise UserError(f"--step: {args.step} out of range for a trial of {n_steps} samples")
    model = None
    if args.model is not None:
        model = _load(PushPredictor.load, args.model, "model").with_config(method=args.method)
    # A model's test trials are pushed with its pusher, as 'pushrs predict' pushes them.
    trial = _test_trial(args.shape, args.seed, args.trial,
                        pusher=None if model is None else model.pusher)
    pred = None
    if model is not None:
        pred = model.predict_trajectory(trial.shape, trial.object_pose[0], trial.finger_pose,
                                        seed=seed_for(args.seed, "predict", str(args.trial)))
        err = metrics.trajectory_error(trial.shape, trial.object_pose, pred,
                                       seed=seed_for(args.seed, "points", str(args.trial)))
        print(f"trial {args.trial} (seed {args.seed}) of {_shape_label(args.shape)}: "
              f"{args.method} "
              f"E = {err * 100:.2f} cm")
    samples = None
    if args.samples and (model is None or args.method not in ("poe", "global", "local")):
        raise UserError("--samples: needs --model and a method with a product of experts "
                        "(poe, global, local)")
    if model is not None and args.samples:
        samples = model.sample_trajectories(trial.shape, trial.object_pose[0], trial.finger_pose,
                                            args.samples,
                                            seed=seed_for(args.seed, "draw", str(args.trial)))
    try:
        _render_outputs(args, trial, pred, samples)
    except RuntimeError as exc:  # no OpenGL backend
        raise UserError(str(exc)) from None
    return 0


def _test_trial(shape, seed: int, index: int, pusher=None):
    """Trial `index` of ``sim.collect(shape, n, seed=seed)`` for any n > index (what 'pushrs
    predict --seed' predicts): collections draw prefix-stable seeds and leave failed trials out."""
    from pushrs import sim
    from pushrs.errors import SimulationError
    from pushrs.sim.collect import trial_seeds

    found = -1
    for trial_seed in trial_seeds(seed, index + 1 + MAX_SKIPPED_TRIALS):
        try:
            trial = sim.run_trial(shape, trial_seed, pusher=pusher)
        except (SimulationError, ValueError):
            continue
        found += 1
        if found == index:
            return trial
    raise UserError(f"no test trial {index} for seed {seed}: too many failed simulations")


def _render_outputs(args, trial, pred, samples=None) -> None:
    import os
    import warnings

    from pushrs import render

    common = {"width": args.width, "height": args.height,
              "caption": args.title if args.title is not None else True, "samples": samples}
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

    if args.address is not None and args.backend != "ray":
        raise UserError("--address: only with --backend ray")
    _out_folder(args.out, is_folder=True)
    out = experiments.run(args.name, scale=args.scale, seed=args.seed, out_dir=args.out,
                          workers=args.workers, progress=not args.no_progress,
                          methods=args.methods, config=_de_config(args),
                          backend=args.backend, address=args.address,
                          physics=args.physics, physics_mode=args.physics_mode)
    print(f"{args.name} (scale {args.scale}, seed {args.seed}), E in cm, mean ± s.e.m.:")
    print(out["table"])
    print(f"wall time {out['seconds']:.0f} s; wrote " + ", ".join(out["files"].values()))
    return 0


def _add_import(sub) -> None:
    p = sub.add_parser(
        "import", help="convert a tracking log (CSV/TSV, or HDF5 in the MIT layout) to trials",
        description="Read a log of object poses and pusher positions with their own clocks, "
                    "fix the offset, fill dropouts, smooth, split into pushes, resample to --dt "
                    "and write a dataset (docs/data-format.md, 'Importing logs').")
    p.add_argument("log", help="the log: .csv/.tsv/.txt with a header row (or --columns), or "
                               ".json/.h5/.hdf5 in the MIT push dataset's layout")
    p.add_argument("--shape", type=_shape_name, required=True,
                   help="the pushed object: preset name, .obj/.stl mesh path, box:W,D,H "
                        "(metres) or an MIT outline PATH/get_shape.m:ID")
    p.add_argument("--out", required=True, help="dataset file to write (.npz)")
    p.add_argument("--column", action="append", default=[], metavar="KEY=NAME",
                   help="column map entry, e.g. object_x=obj_x_mm (repeat; keys: "
                        "object_time, object_x, object_y, object_yaw, pusher_time, pusher_x, "
                        "pusher_y, object_z, object_qw..object_qz, pusher_z, action)")
    p.add_argument("--columns", default=None, metavar="NAME,NAME,...",
                   help="the log has no header row: these are its columns' names, in order "
                        "(map keys to them with --column, e.g. --column object_time=time "
                        "--column pusher_time=time; a name that is a key needs no map)")
    p.add_argument("--skip-rows", type=_int_at_least(0, "a count >= 0"), default=0,
                   help="data rows to drop at the start of a CSV log (default: 0)")
    p.add_argument("--dt", type=float, default=0.1, help="sampling interval in s (default: 0.1)")
    p.add_argument("--offset", default="estimate",
                   help="seconds added to the pusher's clock, or 'estimate' (default)")
    p.add_argument("--max-offset", type=float, default=1.0,
                   help="largest offset searched by the estimate, in s (default: 1)")
    p.add_argument("--max-gap", type=float, default=0.25,
                   help="longer dropouts (s) split a trial; shorter are interpolated "
                        "(default: 0.25)")
    p.add_argument("--sentinel", type=float, default=None,
                   help="a value marking a dropout row when all its values equal it, e.g. 0")
    p.add_argument("--smooth", type=int, default=None,
                   help="running-median window in samples (odd, >= 3)")
    p.add_argument("--units", choices=("m", "cm", "mm"), default="m",
                   help="length unit of the log (default: m)")
    p.add_argument("--angles", choices=("rad", "deg"), default="rad",
                   help="angle unit of the log (default: rad)")
    p.add_argument("--time-unit", choices=("s", "ms", "us", "ns"), default="s",
                   help="time unit of the log (default: s)")
    p.add_argument("--split", choices=("pauses",), default=None,
                   help="also split at pauses of the pusher (action ids always split)")
    p.add_argument("--height", type=float, default=None,
                   help="z (m) of planar object poses (default: resting upright on the table)")
    p.add_argument("--table-z", type=float, default=0.0, help="table height in m (default: 0)")
    p.add_argument("--finger-radius", type=float, default=None,
                   help="fingertip radius in m (default: the push world's)")
    p.add_argument("--min-duration", type=float, default=0.5,
                   help="shorter trials (s) are dropped (default: 0.5)")


def _cmd_import(args) -> int:
    from pushrs import logs
    from pushrs.data import DEFAULT_FINGER_RADIUS

    columns = {}
    for item in args.column:
        key, sep, name = item.partition("=")
        if not sep or not key or not name:
            raise UserError(f"--column: expected KEY=NAME, got {item!r}")
        columns[key.strip()] = int(name) if name.strip().isdigit() else name.strip()
    offset = args.offset
    if offset != "estimate":
        try:
            offset = float(offset)
        except ValueError:
            raise UserError(f"--offset: expected seconds or 'estimate', got {offset!r}") from None
    import os

    if not os.path.exists(args.log):
        raise UserError(f"log file not found: {args.log}")
    _no_overwrite(args.out, ("log", args.log), _mesh_input(args.shape))
    _out_folder(args.out)
    # the MIT layouts' two streams share one clock: no offset unless given
    is_h5 = os.path.splitext(args.log)[1].lower() in (".h5", ".hdf5", ".hdf", ".json")
    options = {"dt": args.dt, "max_offset": args.max_offset, "max_gap": args.max_gap,
               "sentinel": args.sentinel, "smooth": args.smooth, "length_unit": args.units,
               "angle_unit": args.angles, "time_unit": args.time_unit, "height": args.height,
               "table_z": args.table_z, "min_duration": args.min_duration,
               "finger_radius": args.finger_radius or DEFAULT_FINGER_RADIUS}
    if not (is_h5 and args.offset == "estimate"):
        options["offset"] = offset
    names = None
    if args.columns is not None:
        names = [n.strip() for n in args.columns.split(",")]
    try:
        data = logs.from_log(args.log, args.shape, columns=columns or None, names=names,
                             skip_rows=args.skip_rows, split=args.split, **options)
    except ValueError as exc:
        if names is not None and str(exc).startswith("names:"):
            raise UserError(f"--columns: {str(exc).split(': ', 1)[1]}") from None
        raise
    data.save(args.out)
    offsets = sorted({t.meta["offset"] for t in data})
    print(f"wrote {args.out}: {len(data)} trials, {data.n_samples} samples at dt {args.dt} s; "
          "pusher clock offset " + ", ".join(f"{o:+.3f}" for o in offsets) + " s")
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


def _out_folder(path, *, is_folder: bool = False) -> None:
    """Check an output path before any work: create its folder (like ``mkdir -p``), make sure a
    file can be written there (a temporary file is created and removed) and that the path is not
    a folder; remove the stale temporary files of killed writes found there."""
    import os
    import tempfile

    from pushrs._io import TEMPORARY_PATTERN, remove_stale_temporaries

    folder = os.path.abspath(path) if is_folder else os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out: cannot create folder {folder}: {exc.strerror}") from None
    if not is_folder and os.path.isdir(path):
        raise UserError(f"--out: {path} is a folder, expected a file name")
    try:
        fd, probe = tempfile.mkstemp(prefix=".pushrs-", suffix=".tmp", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UserError(f"--out: cannot write in folder {folder}: {exc.strerror or exc}") from None
    for stale in remove_stale_temporaries(folder):
        print(f"pushrs: note: removed {os.path.basename(stale)}, a stale {TEMPORARY_PATTERN} file "
              f"of an interrupted write in {folder}", file=sys.stderr)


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


def _terminate_as_interrupt():
    """Turn SIGTERM and SIGHUP into KeyboardInterrupt, so that a killed command unwinds like an
    interrupted one: atomic writes remove their temporary files (pushrs._io) on the way out.

    Returns a function that puts the previous handlers back."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)

    # A parallel collect replaces it while its workers run: SIGTERM then ends everything at once
    # (pushrs.sim.collect), as a second Ctrl-C does.
    handler.pushrs_unwind = True

    previous = {}
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            sig = getattr(signal, name)
            previous[sig] = signal.signal(sig, handler)

    def restore():
        for sig, old in previous.items():
            signal.signal(sig, old)

    return restore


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
    "import": _cmd_import,
    "plan": _cmd_plan,
    "plan-suite": _cmd_plan_suite,
}


def main(argv=None) -> int:
    """Entry point of the ``pushrs`` command."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["experiment", "mit"]:
        # The real-data experiment has its own parser (pushrs.real): `--data PATH` and splits.
        from pushrs import real

        return real.main(argv[2:])
    if argv[:2] == ["experiment", "zhou"]:
        # The two-rod trajectories (pushrs.real.zhou_main): `--data PATH`.
        from pushrs import real

        return real.zhou_main(argv[2:])
    if argv[:2] == ["experiment", "scores"]:
        # The predictive distributions' scores (pushrs.uncertainty, docs/uncertainty.md).
        from pushrs import uncertainty

        return uncertainty.main(argv[2:])
    if argv[:1] == ["bench"]:
        # The benchmark has its own parser (pushrs.bench); hand it every argument unparsed.
        from pushrs import bench

        return bench.main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    import os

    debug = args.debug or os.environ.get("PUSHRS_DEBUG", "") not in ("", "0")
    restore = _terminate_as_interrupt()
    try:
        return _run(args, debug)
    except KeyboardInterrupt:
        print("pushrs: interrupted", file=sys.stderr)
        return 130
    finally:
        restore()


def _inputs(args) -> str:
    """The command's input files, for an error that names no argument itself."""
    names = [getattr(args, k, None) for k in ("dataset", "model", "data", "log")]
    names.append(_mesh_input(getattr(args, "shape", None))[1])
    names = [n for n in names if isinstance(n, str) and n not in ("random",)]
    return f" (input: {', '.join(names)})" if names else ""


def _run(args, debug: bool) -> int:
    """Run the command; every error the product raises becomes one line (not with `debug`)."""
    from pushrs.errors import PushrsError

    try:
        return COMMANDS[args.command](args)
    except (UserError, ValueError, PushrsError) as exc:
        if debug:
            raise
        print(f"pushrs: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except MemoryError:
        if debug:
            raise
        print(f"pushrs: error: {args.command}: out of memory{_inputs(args)}; the input is too "
              "large for this machine", file=sys.stderr)
        return 2
    except (KeyError, IndexError, TypeError, ArithmeticError) as exc:
        # Raised from deep inside numpy/scipy by input nothing above caught (extreme values).
        if debug:
            raise
        print(f"pushrs: error: {args.command}: cannot process the input{_inputs(args)} "
              f"({type(exc).__name__}: {_one_line(exc)}); PUSHRS_DEBUG=1 shows where",
              file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into a command that stopped reading (e.g. head)
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141
    except OSError as exc:  # a file that cannot be written: permissions, a full disk
        if debug:
            raise
        where = f": {exc.filename}" if exc.filename else ""
        print(f"pushrs: error: {_one_line(exc.strerror or exc)}{where}", file=sys.stderr)
        return 2


def _one_line(exc) -> str:
    text = " ".join(str(exc).split())
    return text[:2000] + ("..." if len(text) > 2000 else "")


if __name__ == "__main__":
    sys.exit(main())
