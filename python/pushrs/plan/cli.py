"""The ``pushrs plan`` and ``pushrs plan-suite`` subcommands (registered by `pushrs.cli`)."""

from __future__ import annotations

import csv
import io
import json
import math
import os

import numpy as np

__all__ = ["add_parsers", "cmd_plan", "cmd_plan_suite"]


def add_parsers(sub, *, shape_type, positive_int) -> None:
    """Add the two subcommands to `pushrs`'s subparsers."""
    from pushrs.plan import planner as pl
    from pushrs.plan.learning import LEARN_PUSHES, PUSH_KINDS
    from pushrs.plan.planner import DEFAULT_ITERATIONS, DEFAULT_SAMPLES
    from pushrs.plan.suites import MODELS, SUITES

    def planner_options(p):
        p.add_argument("--samples", type=positive_int, default=DEFAULT_SAMPLES,
                       help="CEM candidates per round (default: %(default)s)")
        p.add_argument("--iterations", type=positive_int, default=DEFAULT_ITERATIONS,
                       help="CEM rounds (default: %(default)s)")
        p.add_argument("--horizon", type=positive_int, default=1,
                       help="pushes per plan, the first executed (default: %(default)s)")
        p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
        p.add_argument("--search", choices=("newton", "de", "model"), default=pl.DEFAULT_SEARCH,
                       help="the learnt model's search in planning rollouts; 'model': the "
                            "model's own (default: %(default)s)")
        p.add_argument("--threads", type=positive_int, default=pl.DEFAULT_THREADS,
                       help="threads of a batched rollout (default: %(default)s)")
        p.add_argument("--rollout-settle", type=float, default=pl.DEFAULT_ROLLOUT_SETTLE,
                       help="seconds of the finger's final rest rolled out (default: "
                            "%(default)s)")
        p.add_argument("--length-scale", type=float, default=pl.DEFAULT_LENGTH_SCALE,
                       help="pushes at most this times the goal's distance plus "
                            "--length-margin (default: %(default)s, off)")
        p.add_argument("--length-margin", type=float, default=pl.DEFAULT_LENGTH_MARGIN,
                       help="metres (default: %(default)s)")
        p.add_argument("--length-turn", action="store_true",
                       help="the push length bound also counts the turn left to make")
        p.add_argument("--motion-weight", type=float, default=pl.DEFAULT_MOTION_WEIGHT,
                       help="cost per predicted displacement over the tolerance (default: "
                            "%(default)s)")
        p.add_argument("--early-stop", type=float, default=pl.DEFAULT_EARLY_STOP,
                       help="stop the CEM at a best cost this low (default: %(default)s)")
        p.add_argument("--cost", choices=pl.COSTS, default=pl.DEFAULT_COST,
                       help="candidate cost (default: %(default)s)")
        p.add_argument("--rotation-weight", type=float, default=pl.DEFAULT_ROTATION_WEIGHT,
                       help="times the goal's heading weight in the candidate cost (default: "
                            "%(default)s)")
        p.add_argument("--rollout-seeds", type=positive_int, default=pl.DEFAULT_ROLLOUT_SEEDS,
                       help="rollouts per candidate, its cost their mean (default: "
                            "%(default)s)")

    p = sub.add_parser(
        "plan", help="push an object to a goal with a model, closed loop in MuJoCo",
        description="Plan pushes with MODEL (cross-entropy method), execute each in MuJoCo with "
                    "the arm, observe and replan until the goal is reached or the pushes run "
                    "out. Rendering needs MUJOCO_GL=osmesa (or egl) without a display.")
    p.add_argument("--model", required=True,
                   help="model file written by 'pushrs fit', or 'random' for random pushes")
    p.add_argument("--shape", type=shape_type, required=True, help="object preset")
    p.add_argument("--start", type=float, nargs=3, default=(0.33, 0.0, 90.0),
                   metavar=("X", "Y", "YAW"),
                   help="where the object is dropped upright: metres, degrees "
                        "(default: 0.33 0 90)")
    p.add_argument("--goal", type=float, nargs=3, required=True, metavar=("DX", "DY", "DYAW"),
                   help="planar goal relative to the start: metres along world x and y, "
                        "degrees of turn")
    p.add_argument("--tolerance", type=float, nargs=2, default=(0.02, 15.0),
                   metavar=("M", "DEG"), help="goal tolerance (default: 0.02 15)")
    p.add_argument("--max-pushes", type=positive_int, default=8,
                   help="pushes allowed (default: %(default)s)")
    planner_options(p)
    p.add_argument("--render", nargs="+", default=[], metavar="PATH",
                   help="also render: .png (the last step), .gif/.mp4 (every step)")
    p.add_argument("--json", default=None, help="write the run's summary here")

    p = sub.add_parser(
        "plan-suite", help="run a planning suite for several models; CSV, JSON, bar plot",
        description="Run the first TASKS tasks of a suite (pushrs.plan.suite) for each model. "
                    "Results go to OUT/<suite>-rows.json after every task; a second run with "
                    "the same OUT resumes. Then OUT/<suite>.csv, .json and .png summarise.")
    p.add_argument("--suite", choices=sorted(SUITES), required=True)
    p.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    p.add_argument("--tasks", type=positive_int, default=50, help="tasks (default: 50)")
    p.add_argument("--learn-trials", type=positive_int, default=100,
                   help="learning trials of the learnt and follow models (default: 100)")
    p.add_argument("--learn-pushes", choices=PUSH_KINDS, default=LEARN_PUSHES,
                   help="the learning trials of the learnt and follow models: the paper's "
                        "random trials, the planner's random pushes, or half each (default: "
                        f"{LEARN_PUSHES}; pushrs.plan.learning_trials)")
    p.add_argument("--bandwidth", default=None,
                   help="the learnt model's bandwidth rule (pushrs.model.config.BANDWIDTH_RULES, "
                        "e.g. lcv; default: the predictor's default)")
    p.add_argument("--out", default="results/plan", help="folder (default: results/plan)")
    p.add_argument("--chunk", type=positive_int, default=None,
                   help="run the models in turn on rounds of this many tasks (default: all "
                        "tasks of one model, then the next)")
    planner_options(p)
    p.add_argument("--no-progress", action="store_true", help="no line per task")


#: Ceilings of 'pushrs plan-suite --tasks' and '--learn-trials' (every learning trial is
#: simulated, every task planned and pushed).
MAX_TASKS = 10_000
MAX_LEARN_TRIALS = 100_000


def _ceiling(option: str, value: int, maximum: int, user_error) -> None:
    if value > maximum:
        raise user_error(f"{option}: expected a positive integer <= {maximum}, got {value}")


def planner_kwargs(args, *, user_error) -> dict:
    """The `pushrs.plan.run` planner settings of parsed arguments, checked (a bad one raises
    ``user_error`` naming its option)."""
    from pushrs.plan.planner import PlannerConfig

    kw = {"horizon": args.horizon, "samples": args.samples, "iterations": args.iterations,
          "search": None if args.search == "model" else args.search, "threads": args.threads,
          "rollout_settle": args.rollout_settle, "length_scale": args.length_scale,
          "length_margin": args.length_margin, "length_turn": args.length_turn,
          "motion_weight": args.motion_weight,
          "early_stop": args.early_stop, "cost": args.cost,
          "rotation_weight": args.rotation_weight, "rollout_seeds": args.rollout_seeds}
    try:
        PlannerConfig(**kw)
    except ValueError as exc:
        name, _, rest = str(exc).partition(":")
        raise user_error(f"--{name.replace('_', '-')}:{rest}") from None
    return kw


def _start_pose(shape, x: float, y: float, yaw_deg: float) -> np.ndarray:
    from pushrs.sim import TrialConfig, World, settle_object

    yaw = math.radians(yaw_deg)
    pose, _ = settle_object(World(shape), (x, y),
                            np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]),
                            TrialConfig(settle_time=(0.5, 2.0)))
    return pose


def _no_overwrite(args, user_error) -> None:
    """Refuse a --json or --render output that is the --model file."""
    from pushrs._files import refuse_same_file

    if args.model == "random":
        return
    for name, paths in (("--json", [args.json]), ("--render", args.render)):
        for path in paths:
            try:
                refuse_same_file(path, [("--model", args.model)], name)
            except ValueError as exc:
                raise user_error(str(exc)) from None


def cmd_plan(args, *, load, user_error, out_folder) -> int:
    from pushrs import plan, shapes
    from pushrs.model import PushPredictor
    from pushrs.render import IMAGE_EXTS, VIDEO_EXTS

    for path in args.render:
        if os.path.splitext(path)[1].lower() not in IMAGE_EXTS + VIDEO_EXTS:
            raise user_error(f"--render: expected a .png, .jpg, .gif or .mp4 file, got {path!r}")
        out_folder(path)
    options = planner_kwargs(args, user_error=user_error)
    from pushrs.plan.loop import MAX_PUSHES

    _ceiling("--max-pushes", args.max_pushes, MAX_PUSHES, user_error)
    _no_overwrite(args, user_error)
    model = "random" if args.model == "random" else load(PushPredictor.load, args.model, "model")
    shape = shapes.preset(args.shape)
    if model != "random":  # the arm pushes with the push world's sphere
        from pushrs._contract import check_pusher
        from pushrs.sim import World

        check_pusher(model, World(shape).pusher, f"--model: {args.model}: the planner's arm")
    x, y, yaw = args.start
    dx, dy, dyaw = args.goal
    goal = plan.PlanarGoal(x + dx, y + dy, math.radians(yaw + dyaw),
                           tolerance=args.tolerance[0],
                           yaw_tolerance=math.radians(args.tolerance[1]))
    goal.check(shape)  # before the object is even dropped
    start = _start_pose(shape, x, y, yaw)
    goal = plan.PlanarGoal(goal.x, goal.y,
                           float(plan.yaw_of(start)) + math.radians(dyaw),
                           tolerance=goal.tolerance, yaw_tolerance=goal.yaw_tolerance)
    res = plan.run(shape, model, start, goal, max_pushes=args.max_pushes, seed=args.seed,
                   **options)
    for k, (p, s) in enumerate(zip(res.pushes, res.planning_seconds)):
        print(f"push {k + 1}: angle {math.degrees(p.angle):.0f} deg, direction "
              f"{math.degrees(p.direction):.0f} deg, length {100 * p.length:.1f} cm, speed "
              f"{100 * p.speed:.1f} cm/s, height {p.height:.2f}; planned in {s:.1f} s")
    e = res.final_error
    print(f"{'reached' if res.success else 'not reached'} after {res.n_pushes} pushes: error "
          f"{100 * e['translation']:.1f} cm, {math.degrees(e['rotation']):.1f} deg")
    if args.json:
        from pushrs._io import atomic_write_text

        out_folder(args.json)
        atomic_write_text(args.json, json.dumps(res.to_dict(), indent=1))
        print(f"wrote {args.json}")
    if args.render:
        from pushrs import render
        from pushrs.plan.render import run_frames

        if not res.trials:
            raise user_error("--render: no push was executed; nothing to render")
        frames = None
        title = f"{args.shape}: {'reached' if res.success else 'not reached'}, " \
                f"{res.n_pushes} pushes   green: goal"
        for path in args.render:
            try:
                if os.path.splitext(path)[1].lower() in IMAGE_EXTS:
                    written = render.save(run_frames(res, shape, start, step=-1, title=title),
                                          path)
                else:
                    if frames is None:
                        frames = run_frames(res, shape, start, stride=2, title=title)
                    written = render.save(frames, path, fps=5)
            except RuntimeError as exc:  # no OpenGL backend
                raise user_error(str(exc)) from None
            print(f"wrote {written}")
    return 0 if res.success else 1


def _csv(rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = ["suite", "model", "tasks", "success_rate", "mean_pushes", "final_translation",
            "final_rotation", "plan_seconds_per_push", "plan_cpu_seconds_per_push"]
    w.writerow(cols)
    for r in rows:
        w.writerow([r[c] if isinstance(r[c], str) else f"{r[c]:.6g}" for c in cols])
    return buf.getvalue()


def markdown(rows) -> str:
    """The suite table in Markdown: success %, mean pushes, final error (cm, deg), s per push."""
    lines = [("| suite | model | tasks | success | mean pushes | final error [cm] | "
             "final error [deg] | planning [s/push] | planning CPU [s/push] |"),
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['suite']} | {r['model']} | {r['tasks']} | "
                     f"{100 * r['success_rate']:.0f}% | {r['mean_pushes']:.1f} | "
                     f"{100 * r['final_translation']:.1f} | "
                     f"{math.degrees(r['final_rotation']):.0f} | "
                     f"{r['plan_seconds_per_push']:.1f} | "
                     f"{r['plan_cpu_seconds_per_push']:.1f} |")
    return "\n".join(lines)


def bar_plot(rows, path) -> str:
    """Bar plot of the success rates per model."""
    from pushrs.plots import pyplot, save

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(1.2 + 0.9 * len(rows), 3.2))
    names = [r["model"] for r in rows]
    ax.bar(names, [100 * r["success_rate"] for r in rows], color="#3a7dc9")
    for i, r in enumerate(rows):
        ax.text(i, 100 * r["success_rate"] + 2, f"{100 * r['success_rate']:.0f}%", ha="center",
                fontsize=8)
    ax.set_ylim(0, 110)
    ax.set_ylabel("success [%]")
    ax.set_title(f"{rows[0]['suite']}: {rows[0]['tasks']} tasks" if rows else "")
    plt.setp(ax.get_xticklabels(), rotation=30, ha="right")
    fig.tight_layout()
    return save(fig, path)


def cmd_plan_suite(args, *, user_error, out_folder) -> int:
    from pushrs._io import atomic_write_text
    from pushrs.model.config import BANDWIDTH_RULES
    from pushrs.plan.suites import SUITES, build_model, run_suite, summarise

    options = planner_kwargs(args, user_error=user_error)
    _ceiling("--tasks", args.tasks, MAX_TASKS, user_error)
    _ceiling("--learn-trials", args.learn_trials, MAX_LEARN_TRIALS, user_error)
    if args.bandwidth is not None and args.bandwidth not in BANDWIDTH_RULES:
        raise user_error(f"--bandwidth: expected one of {', '.join(BANDWIDTH_RULES)}, got "
                         f"{args.bandwidth!r}")
    os.makedirs(args.out, exist_ok=True)
    learned = SUITES[args.suite][0]
    rows_path = os.path.join(args.out, f"{args.suite}-rows.json")
    models = {}
    for name in args.models:
        try:
            models[name] = build_model(name, learned, learn_trials=args.learn_trials,
                                       cache_dir=os.path.join(args.out, "models"),
                                       progress=not args.no_progress,
                                       bandwidth=args.bandwidth if name == "learnt" else None,
                                       learn_pushes=args.learn_pushes)
        except ImportError as exc:
            raise user_error(f"--models: {name} needs pushrs.baselines ({exc})") from None
    # In rounds of --chunk tasks, every model in turn: a run stopped early has the same first
    # tasks for every model.
    chunk = args.chunk or args.tasks
    for n in [*range(chunk, args.tasks, chunk), args.tasks]:
        all_rows = []
        for name, model in models.items():
            all_rows += run_suite(args.suite, model, model_name=name, n=n, seed=args.seed,
                                  results=rows_path, progress=not args.no_progress, **options)
    summary = summarise(all_rows)
    base = os.path.join(args.out, args.suite)
    atomic_write_text(base + ".csv", _csv(summary))
    atomic_write_text(base + ".json", json.dumps({"suite": args.suite, "seed": args.seed,
                                                  "tasks": args.tasks, "samples": args.samples,
                                                  "iterations": args.iterations,
                                                  "horizon": args.horizon,
                                                  "planner": options,
                                                  "learn_trials": args.learn_trials,
                                                  "learn_pushes": args.learn_pushes,
                                                  "bandwidth": args.bandwidth,
                                                  "summary": summary}, indent=1))
    bar_plot(summary, base + ".png")
    print(markdown(summary))
    print(f"wrote {base}.csv, {base}.json, {base}.png")
    return 0

