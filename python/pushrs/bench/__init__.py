"""Benchmark of the prediction step: Rust core vs the NumPy/SciPy reference vs MuJoCo.

Run ``python -m pushrs.bench`` (all sizes, about 10 minutes on 2 cores) or
``python -m pushrs.bench --quick`` (N = 1,000 and 10,000, fewer queries). It prints an aligned
table and writes JSON (``--json``, default ``bench.json``).

The data are synthetic, drawn from a known generating function, so that the prediction error of
both implementations can be measured against the truth: a latent push parameter ``u`` (4-D,
uniform in ``[-1, 1]``) determines a global conditioning vector (18-D), a local one (12-D), the
local expert's frame ``L(u)`` and the object's motion ``m(u)`` (6-D, with noise). The global
expert's joint samples are ``[y_g, m]`` (frame: identity), the local expert's
``[y_l, log(L^-1 exp(m) L)]``, exactly the layout of the real experts (``pushrs.features``). A
query draws a fresh ``u``; the error is that of the predicted motion against ``m(u)``.

Every step uses the same settings on both sides: population 90, at most 100 generations,
absolute tolerance ``DEFAULT_TOL`` on the population's log scores, ``d_max`` of 4 per
conditioning dimension (72 and 48, as ``PushPredictor`` uses), and the same ``max_samples`` cap.

Rows:

- ``rust`` (DE) / ``newton`` / ``reference``: median and p90 wall time of one step, its split
  into conditional build and search, and the translation (mm) and rotation (deg) error against
  ``m(u)``; ``newton`` is the multi-start Newton search (``search="newton"``) on the same
  queries and seeds as DE, compared with it per query on log score
  (:func:`score_comparison`) and error (:func:`error_comparison`);
- the same on a second generator, :class:`SwitchSynthetic`, whose queries lie near a
  push/topple switch where the product has two modes (``--switch-sizes``);
- ``rust 1 thread`` vs ``rust 2 threads`` (a cached rayon pool of that size; the answers are
  identical), each after untimed warm-up steps (a fresh pool runs its first steps slower);
- ``rust 2 thr., no index``: the same step with the conditionals scanned instead of selected
  through the k-d index (same answers); the index's build time and size are reported apart;
- ``mujoco``: ``mj_step`` for 0.1 s of the full arm scene (``World(preset("polyflap"))``), the
  arm at rest, one call a physics step as a Python loop makes them (the issue's bar);
  ``mujoco_nstep``: the same 0.1 s in one ``mj_step(m, d, nstep)`` call, without the loop's
  per-call overhead (information: MuJoCo at its fastest from Python); ``mujoco_push``: the
  same 0.1 s while the finger pushes the polyflap (every physics step of 6 random trials
  timed, the blocks in contact; :func:`bench_mujoco_push`);
- ``newton_vs_mujoco`` (each size and generator): the Newton step and MuJoCo's 0.1 s at rest
  timed in turn, one of each per query with their order swapped every query
  (:func:`time_in_turn`): both see the shared machine in the same state, where the rows above
  are timed minutes apart and its speed moves by up to 2x between minutes; the median of the
  per-pair ratios is reported beside the bar;
- ``rollout``: a 100-step ``PushPredictor.predict_trajectory`` with the real predictor, with
  each search, and ``predict_trajectories`` over 64 trials on 1 and 2 threads;
- memory per stored joint sample (both experts);
- the issue's targets against the run, the error comparison paired per query
  (:func:`error_comparison`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence

import numpy as np

from pushrs import _core, se3
from pushrs._io import atomic_write_text
from pushrs.bench import reference as ref

__all__ = ["SwitchSynthetic", "Synthetic", "main", "run"]

LATENT = 4
KG, KL = 18, 12
# Per-dimension d_max, scaled by each expert's conditioning dimension (as PushPredictor does).
D_MAX_PER_DIM = 4.0
MOTION_NOISE = np.array([1e-3, 1e-3, 3e-4, 3e-3, 3e-3, 1e-2])
Y_NOISE = 0.02
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
SIZES = (1_000, 10_000, 100_000, 1_000_000)


class Synthetic:
    """The generating function of the benchmark's push data (fixed for a seed, whatever N)."""

    def __init__(self, seed: int = 2026) -> None:
        r = np.random.default_rng(seed)
        self.ag = r.normal(size=(KG, LATENT))
        self.bg = r.normal(scale=0.3, size=KG)
        self.al = r.normal(size=(KL, LATENT))
        self.bl = r.normal(scale=0.3, size=KL)

    @staticmethod
    def motion(u: np.ndarray) -> np.ndarray:
        """(n, 4) latent -> (n, 6) object motion [t (m), rotvec (rad)] in the object frame."""
        u0, u1, u2, u3 = u.T
        return np.column_stack([
            0.02 * (1 + 0.5 * u0), 0.01 * u1, 0.002 * u0 * u1,
            0.02 * u3, 0.02 * u2 * u0, 0.3 * np.sin(2 * u2) + 0.1 * u3,
        ])

    @staticmethod
    def frame(u: np.ndarray) -> np.ndarray:
        """(n, 4) latent -> (n, 7) pose of the local expert's frame in the object frame."""
        n = len(u)
        z = np.zeros(n)
        return se3.exp(np.column_stack(
            [0.05 * u[:, 0], 0.05 * u[:, 1], np.full(n, 0.01), z, z, 0.8 * u[:, 3]]))

    def conditions(self, u: np.ndarray, rng: np.random.Generator):
        yg = np.tanh(u @ self.ag.T + self.bg) + Y_NOISE * rng.standard_normal((len(u), KG))
        yl = np.tanh(u @ self.al.T + self.bl) + Y_NOISE * rng.standard_normal((len(u), KL))
        return yg, yl

    def samples(self, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Joint samples of the global (n, 24) and local (n, 18) experts."""
        rng = np.random.default_rng(seed)
        u = rng.uniform(-1, 1, (n, LATENT))
        yg, yl = self.conditions(u, rng)
        m = self.motion(u) + MOTION_NOISE * rng.standard_normal((n, 6))
        zl = se3.log(se3.express(se3.exp(m), self.frame(u)))
        return np.hstack([yg, m]), np.hstack([yl, zl])

    def queries(self, q: int, seed: int):
        """q steps: global ys (q, 18), local ys (q, 12), local frames (q, 7), true motions (q, 6)."""
        rng = np.random.default_rng(seed)
        u = rng.uniform(-0.8, 0.8, (q, LATENT))
        yg, yl = self.conditions(u, rng)
        return yg, yl, self.frame(u), self.motion(u)


class SwitchSynthetic(Synthetic):
    """A second generator with two modes near a switch: the object slides (``u0 > 0``, the
    motion of :class:`Synthetic`) or topples (``u0 <= 0``: it tips up about its y axis by
    0.6 rad). Queries lie near the switch (``|u0| < 0.05``), where the conditioning vectors of
    both branches overlap within their noise, so every conditional, and the product, has a mode
    for each branch; the truth is the query's own branch."""

    @staticmethod
    def motion(u: np.ndarray) -> np.ndarray:
        u0, u1, u2, u3 = u.T
        topple = np.column_stack([
            0.01 * (1 + 0.3 * u1), 0.005 * u2, np.full(len(u), 0.01),
            0.05 * u3, 0.6 + 0.1 * u1, 0.05 * u2,
        ])
        return np.where((u0 > 0)[:, None], Synthetic.motion(u), topple)

    def queries(self, q: int, seed: int):
        rng = np.random.default_rng(seed)
        u = rng.uniform(-0.8, 0.8, (q, LATENT))
        u[:, 0] = rng.uniform(-0.05, 0.05, q)
        yg, yl = self.conditions(u, rng)
        return yg, yl, self.frame(u), self.motion(u)


GENERATORS = {"synthetic": Synthetic, "switch": SwitchSynthetic}
"""The benchmark's data generators: the default one and the two-mode switch."""


def motion_errors(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Translation error (mm) and rotation error (deg, angle of the relative rotation)."""
    t = 1e3 * float(np.linalg.norm(pred[:3] - truth[:3]))
    rel = se3.relative(se3.exp(np.r_[0, 0, 0, truth[3:]]), se3.exp(np.r_[0, 0, 0, pred[3:]]))
    return t, math.degrees(float(np.linalg.norm(se3.log(rel)[3:])))


def _rss_bytes() -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _stats(ts: Sequence[float]) -> dict:
    a = np.asarray(ts, dtype=float)
    return {"median_s": float(np.median(a)), "p90_s": float(np.percentile(a, 90)), "n": len(a)}


def _step_settings(max_samples: int | None) -> dict:
    return {"popsize": 90, "max_generations": 100, "tol": _core.DEFAULT_TOL,
            "d_max": [D_MAX_PER_DIM * KG, D_MAX_PER_DIM * KL], "max_samples": max_samples,
            "fallback": "nearest", "k_nearest": _core.DEFAULT_K_NEAREST}


def core_options(settings: dict, search: str, use_index: bool = True):
    """The core's ``(CondOptions, Newton() or DE(...))`` of the step settings ``settings``
    (:func:`_step_settings`) and the search ``search`` ("newton" or "de")."""
    cond = _core.CondOptions(d_max=settings["d_max"], fallback=settings["fallback"],
                             k_nearest=settings["k_nearest"],
                             max_samples=settings["max_samples"], use_index=use_index)
    if search == "de":
        return cond, _core.DE(popsize=settings["popsize"],
                              max_generations=settings["max_generations"], tol=settings["tol"])
    return cond, _core.Newton()


#: Untimed steps before each timed row, and the least time they take: a fresh thread pool runs
#: its first ~10 steps up to 1.5x slower (until the scheduler spreads its workers over the
#: cores), and a planner calling thousands of steps sees the steady state.
WARMUP_STEPS, WARMUP_S = 8, 0.05


def _time_steps(step, truth: np.ndarray, queries: int, warmup: bool = True) -> dict:
    """Times ``step(i) -> (motion, time_conditional, time_optimise, nit, n_selected[,
    log_score])``."""
    if warmup:
        t0, k = time.perf_counter(), 0
        while k < WARMUP_STEPS or time.perf_counter() - t0 < WARMUP_S:
            step(k % queries)
            k += 1
    ts, tc, to, te, re, nit, nsel, ls = [], [], [], [], [], [], [], []
    for i in range(queries):
        t0 = time.perf_counter()
        motion, c, o, it, ns, *score = step(i)
        ts.append(time.perf_counter() - t0)
        ls.append(float(score[0]) if score else float("nan"))
        tc.append(c)
        to.append(o)
        e = motion_errors(np.asarray(motion), truth[i])
        te.append(e[0])
        re.append(e[1])
        nit.append(it)
        nsel.append(ns)
    return {**_stats(ts), "conditional_s": float(np.median(tc)),
            "optimise_s": float(np.median(to)), "t_err_mm": float(np.mean(te)),
            "r_err_deg": float(np.mean(re)), "nit": float(np.mean(nit)),
            "n_selected": float(np.mean(nsel)),
            "t_err_mm_each": [float(v) for v in te], "r_err_deg_each": [float(v) for v in re],
            "log_score_each": ls}


def bench_size(n: int, *, queries: int, reference: bool, uncapped: bool,
               max_samples: int | None, seed: int = 0, generator: str = "synthetic",
               de_rows: bool = True, physics=None) -> dict:
    """One row group: the Rust and reference steps at N = n joint samples per expert.

    The Rust step runs with both searches: ``rust_*`` rows are DE, ``newton_*`` rows the
    multi-start Newton search, on the same queries and seeds (with ``de_rows`` False, only DE's
    1-thread row, the comparison's baseline). With ``uncapped``, also both implementations
    without the ``max_samples`` cap (the paper's algorithm as written), on at most 4 queries.
    With ``physics`` (a timer of MuJoCo's 0.1 s, :func:`mujoco_at_rest`), also the 1-thread
    Newton step and it timed in turn (:func:`time_in_turn`).
    """
    synth = GENERATORS[generator]()
    g, lo = synth.samples(n, seed + 1)
    rss0 = _rss_bytes()
    kg, kl = _core.KernelDensity(g), _core.KernelDensity(lo)
    rss1 = _rss_bytes()
    poe = _core.ProductOfExperts([kg, kl], [list(range(KG)), list(range(KL))])
    yg, yl, frames, truth = synth.queries(queries, seed + 2)
    settings = _step_settings(max_samples)
    out: dict = {"n": n, "generator": generator, "settings": settings,
                 "bytes_per_sample_layout": 8 * (kg.dim + kl.dim)}
    if rss0 is not None and rss1 is not None:
        out["bytes_per_sample_rss"] = (rss1 - rss0) / n

    # The k-d indexes of the conditioning columns (built once per memory; PushPredictor.fit
    # builds them too), timed apart from the steps.
    t0 = time.perf_counter()
    index_bytes = kg.build_index(list(range(KG))) + kl.build_index(list(range(KL)))
    out["index_build_s"] = time.perf_counter() - t0
    out["index_bytes_per_sample"] = index_bytes / n
    # Once an index holds a density's samples, the density drops its own columns: what a
    # fitted model keeps per sample is the columns still held plus the indexes.
    out["bytes_per_sample"] = (kg.column_bytes + kl.column_bytes + index_bytes) / n
    rss2 = _rss_bytes()
    if rss0 is not None and rss2 is not None:
        out["bytes_per_sample_rss_indexed"] = (rss2 - rss0) / n

    def rust(threads, cap, use_index=True, search="de"):
        cond, found = core_options({**settings, "max_samples": cap}, search, use_index)

        def step(i):
            s = poe.condition([yg[i], yl[i]], np.array([IDENTITY, frames[i]]), cond,
                              threads=threads)
            p = s.search(found, i, threads=threads)
            # The step's conditioning and the search's own setup.
            return (p.motion, s.time_conditional + p.time_conditional, p.time_optimise, p.nit,
                    int(sum(p.n_selected)), p.log_score)
        return step

    out["rust_1t"] = _time_steps(rust(1, max_samples), truth, queries)
    out["newton_1t"] = _time_steps(rust(1, max_samples, search="newton"), truth, queries)
    out["newton_2t"] = _time_steps(rust(2, max_samples, search="newton"), truth, queries)
    if physics is not None:
        out["newton_vs_mujoco"] = time_in_turn(rust(1, max_samples, search="newton"), physics,
                                               queries)
    if de_rows:
        out["rust_2t"] = _time_steps(rust(2, max_samples), truth, queries)
    if max_samples is not None and de_rows:
        out["rust_scan"] = _time_steps(rust(2, max_samples, use_index=False), truth, queries)
    few = min(queries, 4)
    if uncapped and max_samples is not None and de_rows:
        out["rust_uncapped"] = _time_steps(rust(2, None), truth, few)
    if reference:
        rpoe = ref.ReferenceProductOfExperts(
            [ref.ReferenceKDE(g, kg.bandwidth), ref.ReferenceKDE(lo, kl.bandwidth)],
            [list(range(KG)), list(range(KL))])

        def numpy_step(cap):
            def step(i):
                p = rpoe.predict([yg[i], yl[i]], [IDENTITY, frames[i]], seed=i,
                                 **{**settings, "max_samples": cap})
                return (p.motion, p.time_conditional, p.time_optimise, p.nit,
                        int(sum(p.n_selected)))
            return step

        # One untimed step is warm-up enough for NumPy (no pool; 50-800 ms a step).
        numpy_step(max_samples)(0)
        out["reference"] = _time_steps(numpy_step(max_samples), truth, queries, warmup=False)
        if uncapped and max_samples is not None:
            out["reference_uncapped"] = _time_steps(numpy_step(None), truth, few, warmup=False)
    return out


def mujoco_at_rest(nstep: bool = False):
    """A function timing one 0.1 s of the full arm scene from rest with the arm at home, in
    seconds: one ``mj_step`` call a physics step, or with ``nstep`` all of them in one call; and
    the physics steps it takes, and the timestep."""
    import mujoco

    from pushrs import shapes
    from pushrs.sim.world import World

    world = World(shapes.preset("polyflap"))
    m, d = world.model, world.data
    steps = round(0.1 / m.opt.timestep)

    def once() -> float:
        mujoco.mj_resetData(m, d)
        world.set_arm(d.qpos[world.arm_qpos].copy())
        t0 = time.perf_counter()
        if nstep:
            mujoco.mj_step(m, d, nstep=steps)
        else:
            for _ in range(steps):
                mujoco.mj_step(m, d)
        return time.perf_counter() - t0

    return once, steps, float(m.opt.timestep)


def bench_mujoco(repeats: int = 30, nstep: bool = False) -> dict:
    """``mj_step`` for 0.1 s of the full arm scene, from rest with the arm at home: one call a
    physics step, or with ``nstep`` all of them in one call (:func:`mujoco_at_rest`)."""
    once, steps, timestep = mujoco_at_rest(nstep)
    ts = [once() for _ in range(repeats)]
    return {**_stats(ts), "mj_steps": steps, "timestep": timestep, "nstep": nstep}


def time_in_turn(step, physics, queries: int, rounds: int = 4) -> dict:
    """``step(i)`` (a prediction step) and ``physics()`` (one 0.1 s of MuJoCo, returning its
    seconds) timed in turn: for each of ``rounds`` x ``queries`` pairs one of each, the step
    first on even pairs and the physics first on odd ones, after untimed warm-up. The medians
    of both and of the per-pair ratios step / physics, and each pair's times."""
    for k in range(WARMUP_STEPS):
        step(k % queries)
        physics()
    ts, tp = [], []
    for k in range(rounds * queries):
        i = k % queries
        if k % 2:
            tp.append(physics())
        t0 = time.perf_counter()
        step(i)
        ts.append(time.perf_counter() - t0)
        if not k % 2:
            tp.append(physics())
    a, b = np.asarray(ts), np.asarray(tp)
    return {"step_median_s": float(np.median(a)), "mujoco_median_s": float(np.median(b)),
            "ratio_median": float(np.median(a / b)), "pairs": len(a),
            "step_each_s": ts, "mujoco_each_s": tp}


def bench_mujoco_push(shape: str = "polyflap", trials: int = 6, seed: int = 100) -> dict:
    """MuJoCo's 0.1 s of the arm scene while the finger pushes: every physics step of ``trials``
    random trials of ``shape`` (``run_trial(..., step_times=...)``) timed, less the timer's own
    cost, and summed over blocks of 0.1 s; the blocks in which the fingertip touched the object
    are the push proper (:func:`bench_mujoco` times the arm at rest, the cheapest case)."""
    from pushrs.sim.trials import run_trial
    from pushrs.sim.world import World

    clock = time.perf_counter
    overhead = []
    for _ in range(2000):
        t0 = clock()
        overhead.append(clock() - t0)
    tick = float(np.median(overhead))
    steps = round(0.1 / World(shape).model.opt.timestep)
    per_block, touched = [], []
    for s in range(trials):
        rec: list = []
        try:
            run_trial(shape, seed + s, step_times=rec)
        except ValueError:  # no reachable push for this seed
            continue
        for a in range(0, len(rec) - steps + 1, steps):
            block = rec[a:a + steps]
            per_block.append(sum(max(t - tick, 0.0) for t, _ in block))
            touched.append(any(c for _, c in block))
    blocks, touched = np.asarray(per_block), np.asarray(touched, dtype=bool)
    contact = blocks[touched]
    return {**_stats(contact if len(contact) else blocks), "shape": shape,
            "blocks": len(blocks), "blocks_in_contact": int(touched.sum()),
            "median_all_s": float(np.median(blocks)) if len(blocks) else float("nan"),
            "timer_s": tick}


def bench_rollout(n_trials: int = 30, steps: int = 100, seed: int = 0, repeats: int = 5,
                  batch: int = 64) -> dict:
    """Rollouts with the real predictor, trained on ``n_trials`` simulated pushes: a
    ``steps``-step ``predict_trajectory`` with each search (median wall time of ``repeats``,
    and the least CPU time, which other processes on a shared machine inflate less), and
    ``predict_trajectories`` over ``batch`` trials (the learning trials' finger paths, cycled)
    on 1 and 2 threads (best of 2 each; wall, process CPU and the calling thread's CPU)."""
    try:
        from pushrs import sim
        from pushrs.data import Dataset
        from pushrs.model import PushPredictor

        t0 = time.perf_counter()
        data = sim.collect("polyflap", n_trials + 1, seed=seed, workers=1, progress=False)
        t_collect = time.perf_counter() - t0
        trials = list(data)
        test, train = trials[0], trials[1:]
        train_set = Dataset(train)
        model = PushPredictor(method="poe").fit(train_set)
        finger = test.finger_pose[: steps + 1]
        out = {"ok": True, "steps": len(finger) - 1, "train_trials": len(train),
               "collect_s": t_collect, "default_search": model.config.search,
               "bandwidth": model.config.bandwidth,
               "contact_constraint": model.config.contact_constraint,
               "n_samples": int(sum(len(tr.object_pose) - 1 for tr in train))}
        for search in ("newton", "de"):
            m = model.with_config(search=search)
            ts, cpu = [], []
            for _ in range(repeats if search == "newton" else min(repeats, 3)):
                t0, c0 = time.perf_counter(), time.process_time()
                poses = m.predict_trajectory(test.shape, test.object_pose[0], finger, seed=0)
                ts.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            t = float(np.median(ts))
            out[search] = {"total_s": t, "per_step_s": t / (len(finger) - 1), "runs_s": ts,
                           "cpu_s": float(min(cpu)), "cpu_runs_s": cpu,
                           "final_position_error_mm": float(1e3 * np.linalg.norm(
                               poses[-1, :3] - test.object_pose[len(finger) - 1, :3]))}
        # The default search's figures where older readers look for them.
        out.update({k: out[model.config.search][k] for k in ("total_s", "per_step_s",
                                                              "final_position_error_mm")})
        src = [tr for tr in train if len(tr.finger_pose) > steps] or [test]
        init = np.array([src[k % len(src)].object_pose[0] for k in range(batch)])
        fing = np.array([src[k % len(src)].finger_pose[: steps + 1] for k in range(batch)])
        by_threads, cpu, main = {}, {}, {}
        for threads in (1, 2, 1, 2):
            t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
            model.predict_trajectories(test.shape, init, fing, seed=0, threads=threads)
            by_threads.setdefault(threads, []).append(time.perf_counter() - t0)
            cpu.setdefault(threads, []).append(time.process_time() - c0)
            main.setdefault(threads, []).append(time.thread_time() - m0)
        best = {n: int(np.argmin(v)) for n, v in by_threads.items()}
        out["batch"] = {"trials": batch, "steps": steps,
                        "t1_s": float(min(by_threads[1])), "t2_s": float(min(by_threads[2])),
                        "runs_s": by_threads, "cpu_runs_s": cpu, "main_thread_runs_s": main,
                        "cpu1_s": cpu[1][best[1]], "cpu2_s": cpu[2][best[2]],
                        "main1_s": main[1][best[1]], "main2_s": main[2][best[2]]}
        return out
    except Exception as e:  # noqa: BLE001  (the rollout is optional: report why, go on)
        return {"ok": False, "note": f"{type(e).__name__}: {e}"}


def run(sizes: Sequence[int], *, queries: int, reference_max: int, uncapped_max: int,
        max_samples: int | None, rollout: bool, log=print,
        switch_sizes: Sequence[int] = (10_000, 100_000)) -> dict:
    """Run every benchmark; returns the JSON-able result."""
    res: dict = {
        "date": time.strftime("%Y-%m-%d"),
        "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                    "cpus": os.cpu_count(), "processor": _cpu_name(),
                    "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")},
        "sizes": [],
    }
    res["mujoco"] = bench_mujoco()
    log(f"mujoco 0.1 s: {res['mujoco']['median_s'] * 1e3:.3f} ms")
    res["mujoco_nstep"] = bench_mujoco(nstep=True)
    log(f"mujoco 0.1 s in one call: {res['mujoco_nstep']['median_s'] * 1e3:.3f} ms")
    res["mujoco_push"] = bench_mujoco_push()
    log(f"mujoco 0.1 s pushing: {res['mujoco_push']['median_s'] * 1e3:.3f} ms "
        f"({res['mujoco_push']['blocks_in_contact']} blocks in contact)")
    physics = mujoco_at_rest()[0]
    for n in sizes:
        r = bench_size(n, queries=queries, reference=n <= reference_max,
                       uncapped=n <= uncapped_max, max_samples=max_samples, physics=physics)
        res["sizes"].append(r)
        log(f"N={n}: rust DE {r['rust_2t']['median_s'] * 1e3:.2f} ms, newton 1 thread "
            f"{r['newton_1t']['median_s'] * 1e3:.3f} ms"
            + (f", reference {r['reference']['median_s'] * 1e3:.1f} ms" if "reference" in r
               else ""))
    res["switch"] = []
    for n in [n for n in sizes if n in switch_sizes]:
        r = bench_size(n, queries=queries, reference=n <= reference_max, uncapped=False,
                       max_samples=max_samples, generator="switch", de_rows=False,
                       physics=physics)
        res["switch"].append(r)
        log(f"switch N={n}: newton 1 thread {r['newton_1t']['median_s'] * 1e3:.3f} ms")
    if rollout:
        res["rollout"] = bench_rollout()
        log(f"rollout: {res['rollout']}")
    return res


def format_table(res: dict) -> str:
    """The aligned text table of a result."""
    mj = res["mujoco"]["median_s"]
    head = ["N", "impl", "median ms", "p90 ms", "cond ms", "search ms", "t err mm",
            "r err deg", "x numpy", "/ mujoco"]
    rows = []
    for r in [*res["sizes"], *res.get("switch", [])]:
        refm = r.get("reference", {}).get("median_s")
        refu = r.get("reference_uncapped", {}).get("median_s")
        tag = "switch " if r.get("generator") == "switch" else ""
        for key, name in (("rust_1t", "DE 1 thread"), ("rust_2t", "DE 2 threads"),
                          ("newton_1t", "newton 1 thread"), ("newton_2t", "newton 2 threads"),
                          ("rust_scan", "DE 2 thr., no index"), ("reference", "numpy/scipy"),
                          ("rust_uncapped", "DE, no cap"),
                          ("reference_uncapped", "numpy/scipy, no cap")):
            if key not in r:
                continue
            s = r[key]
            base = {"rust_uncapped": refu, "reference": None, "reference_uncapped": None}.get(
                key, refm)
            speed = f"{base / s['median_s']:.1f}" if base else ""
            rows.append([f"{tag}{r['n']:,}", name, f"{s['median_s'] * 1e3:.3f}",
                         f"{s['p90_s'] * 1e3:.3f}", f"{s['conditional_s'] * 1e3:.3f}",
                         f"{s['optimise_s'] * 1e3:.3f}", f"{s['t_err_mm']:.3f}",
                         f"{s['r_err_deg']:.3f}", speed, f"{s['median_s'] / mj:.2f}"])
    widths = [max(len(h), *(len(row[i]) for row in rows)) if rows else len(h)
              for i, h in enumerate(head)]
    fmt = lambda row: "  ".join(c.rjust(w) for c, w in zip(row, widths))
    lines = [fmt(head), fmt(["-" * w for w in widths])] + [fmt(row) for row in rows]
    lines.append("")
    lines.append(f"mujoco: 0.1 s of the arm scene ({res['mujoco']['mj_steps']} mj_step): "
                 f"median {mj * 1e3:.3f} ms, p90 {res['mujoco']['p90_s'] * 1e3:.3f} ms")
    if "mujoco_nstep" in res:
        ns = res["mujoco_nstep"]
        lines.append(f"mujoco: the same in one mj_step(nstep={ns['mj_steps']}) call: median "
                     f"{ns['median_s'] * 1e3:.3f} ms, p90 {ns['p90_s'] * 1e3:.3f} ms")
    for r in res["sizes"]:
        if "reference_uncapped" in r:
            u = r["reference_uncapped"]["median_s"] / r["rust_2t"]["median_s"]
            lines.append(f"N={r['n']:,}: numpy/scipy without cap / rust default (capped) = "
                         f"{u:.1f}x")
    sizes = {r["n"]: r for r in res["sizes"]}
    if 10_000 in sizes and 1_000_000 in sizes:
        g = sizes[1_000_000]["rust_2t"]["median_s"] / sizes[10_000]["rust_2t"]["median_s"]
        lines.append(f"rust step growth N=10,000 -> 1,000,000: {g:.2f}x")
    for r in res["sizes"]:
        s1, s2 = r["rust_1t"]["median_s"], r["rust_2t"]["median_s"]
        lines.append(f"N={r['n']:,}: 1 thread / 2 threads = {s1 / s2:.2f}x; memory "
                     f"{r['bytes_per_sample_layout']} B per joint sample (both experts, layout)"
                     + (f", {r['bytes_per_sample_rss']:.0f} B measured (RSS)"
                        if r.get("bytes_per_sample_rss") is not None and r["n"] >= 100_000
                        else "")
                     + (f", + {r['index_bytes_per_sample']:.0f} B of k-d index (built in "
                        f"{r['index_build_s'] * 1e3:.1f} ms)" if "index_build_s" in r else ""))
        if "bytes_per_sample" in r:
            lines.append(f"N={r['n']:,}: stored {r['bytes_per_sample']:.0f} B per joint sample "
                         "with its indexes (target <= 400)"
                         + (f", {r['bytes_per_sample_rss_indexed']:.0f} B measured (RSS)"
                            if r.get("bytes_per_sample_rss_indexed") is not None else ""))
    if 100_000 in sizes and 1_000_000 in sizes:
        g = (sizes[1_000_000]["newton_1t"]["median_s"]
             / sizes[100_000]["newton_1t"]["median_s"])
        lines.append(f"newton step (1 thread) growth N=100,000 -> 1,000,000: {g:.2f}x "
                     "(target <= 1.3)")
    lines.extend(target_lines(res))
    ro = res.get("rollout")
    if ro is not None:
        if ro.get("ok"):
            for search in ("newton", "de"):
                if search not in ro:
                    continue
                x = ro[search]
                cfg = (f", the default configuration (bandwidth={ro['bandwidth']!r}, "
                       f"contact_constraint={ro['contact_constraint']!r})"
                       if "contact_constraint" in ro and search == ro.get("default_search")
                       else "")
                lines.append(f"rollout, search={search}{cfg}: {ro['steps']} steps with "
                             f"PushPredictor(method='poe') trained on {ro['train_trials']} "
                             f"trials ({ro['n_samples']} samples): {x['total_s'] * 1e3:.1f} ms "
                             f"({x['per_step_s'] * 1e3:.2f} ms per step, median of "
                             f"{len(x['runs_s'])})"
                             + (f"; CPU {x['cpu_s'] * 1e3:.1f} ms (least of "
                                f"{len(x['cpu_runs_s'])})" if "cpu_s" in x else ""))
            if "batch" in ro:
                b = ro["batch"]
                lines.append(f"predict_trajectories, {b['trials']} trials x {b['steps']} steps: "
                             f"1 thread {b['t1_s']:.2f} s, 2 threads {b['t2_s']:.2f} s "
                             f"({b['t1_s'] / b['t2_s']:.2f}x; best of 2 each)")
                if "cpu1_s" in b:
                    lines.append(f"predict_trajectories CPU (those runs): 1 thread {b['cpu1_s']:.2f} s "
                                 f"(calling thread {b['main1_s']:.2f} s), 2 threads "
                                 f"{b['cpu2_s']:.2f} s (calling thread {b['main2_s']:.2f} s)")
        else:
            lines.append(f"rollout: skipped ({ro['note']})")
    return "\n".join(lines)


#: The speed targets of issue 5: N -> least NumPy/SciPy-to-Rust ratio at equal or better error.
RATIO_TARGETS = {10_000: 30.0, 100_000: 50.0}


def error_comparison(rust: dict, ref_: dict) -> tuple[bool, str]:
    """Is the Rust step's error equal to or better than the reference's, and the figures.

    The two implementations draw different random numbers, so their errors on the same queries
    differ by chance. The comparison is paired: per query, Rust's error minus NumPy's, for the
    translation and the rotation; "equal or better" unless a mean difference is positive by
    more than two standard errors (Rust significantly worse).
    """
    verdict, parts = True, []
    for key, unit in (("t_err_mm_each", "mm"), ("r_err_deg_each", "deg")):
        a, b = np.asarray(rust[key]), np.asarray(ref_[key])
        d = a - b
        se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else float("inf")
        worse = float(d.mean()) > 2 * se
        verdict &= not worse
        parts.append(f"{a.mean():.3f} vs {b.mean():.3f} {unit}, paired difference "
                     f"{d.mean():+.3f} +- {se:.3f}")
    return verdict, "; ".join(parts)


def target_lines(res: dict) -> list[str]:
    """The issue's targets against this run: met or not, with the figures."""
    out = ["", "targets (rust = 2 threads, default settings):"]
    mj = res["mujoco"]["median_s"]
    sizes = {r["n"]: r for r in res["sizes"]}
    for n, want in RATIO_TARGETS.items():
        r = sizes.get(n)
        if r is None or "reference" not in r:
            continue
        rust, ref_ = r["rust_2t"], r["reference"]
        ratio = ref_["median_s"] / rust["median_s"]
        equal, err = error_comparison(rust, ref_)
        met = "met" if ratio >= want and equal else "NOT met"
        out.append(f"  N={n:,}: {ratio:.1f}x faster than NumPy/SciPy (target {want:.0f}x at equal "
                   f"or better error; {err}): {met}")
    if 10_000 in sizes and 1_000_000 in sizes:
        g = sizes[1_000_000]["rust_2t"]["median_s"] / sizes[10_000]["rust_2t"]["median_s"]
        out.append(f"  growth N=10,000 -> 1,000,000: {g:.2f}x (target < 10x): "
                   + ("met" if g < 10 else "NOT met"))
    out.extend(newton_target_lines(res))
    fastest = min(r["rust_2t"]["median_s"] for r in res["sizes"])
    out.append(f"  fastest step {fastest * 1e3:.2f} ms vs MuJoCo 0.1 s {mj * 1e3:.3f} ms "
               f"(target: faster): " + ("met" if fastest < mj else "NOT met"))
    gains = [r["rust_1t"]["median_s"] / r["rust_2t"]["median_s"] for r in res["sizes"]]
    out.append("  2 threads over 1: " + ", ".join(f"{g:.2f}x" for g in gains)
               + " (target > 1): " + ("met" if all(g > 1 for g in gains) else "NOT met"))
    return out


#: Issue 10's targets for the Newton search: N -> least NumPy/SciPy-to-Newton (1 thread) ratio.
NEWTON_RATIO_TARGETS = {10_000: 100.0, 100_000: 200.0}


def score_comparison(newton: dict, de: dict) -> tuple[bool, str]:
    """Newton's log score against DE's, per query: at least DE's on at least 99% of the
    queries (within 1e-9 nats) and never more than 0.1 nats below it."""
    d = np.asarray(newton["log_score_each"]) - np.asarray(de["log_score_each"])
    frac = float(np.mean(d >= -1e-9))
    ok = frac >= 0.99 and float(d.min()) >= -0.1
    return ok, (f">= DE on {100 * frac:.1f}% of {len(d)} queries, worst {d.min():+.4f} nats, "
                f"median {np.median(d):+.4f}")


MUJOCO_INFORMATION = (
    ("mujoco_nstep", "in one call", "without the Python loop, stricter than the issue's bar"),
    ("mujoco_push", "pushing", "the push in contact, not the issue's bar"),
)
"""The MuJoCo timings reported beside the bar: the result's key, what it times, and why."""


def newton_target_lines(res: dict) -> list[str]:
    """Issue 10's targets: below the physics, as good a maximiser, against NumPy, rollouts."""
    out = []
    mj = res["mujoco"]["median_s"]
    for r in [*res["sizes"], *res.get("switch", [])]:
        if "newton_1t" not in r:
            continue
        tag = f"{r.get('generator', 'synthetic')} N={r['n']:,}"
        nw, de = r["newton_1t"], r["rust_1t"]
        if r["n"] == 100_000:
            out.append(f"  {tag}: newton step, 1 thread, {nw['median_s'] * 1e3:.3f} ms vs MuJoCo "
                       f"0.1 s {mj * 1e3:.3f} ms (target: at most): "
                       + ("met" if nw["median_s"] <= mj else "NOT met"))
            turn = r.get("newton_vs_mujoco")
            if turn:
                out.append(f"  {tag}: newton step, 1 thread, and MuJoCo 0.1 s timed in turn "
                           f"({turn['pairs']} pairs): {turn['step_median_s'] * 1e3:.3f} vs "
                           f"{turn['mujoco_median_s'] * 1e3:.3f} ms, median ratio "
                           f"{turn['ratio_median']:.2f} (target: at most 1): "
                           + ("met" if turn["ratio_median"] <= 1.0 else "NOT met"))
            for key, what, why in MUJOCO_INFORMATION:
                other = res.get(key, {}).get("median_s")
                if other:
                    out.append(f"  {tag}: newton step, 1 thread, {nw['median_s'] * 1e3:.3f} ms "
                               f"vs MuJoCo 0.1 s {what} {other * 1e3:.3f} ms (information: "
                               f"{why}): " + ("below" if nw["median_s"] <= other else "above"))
        ok, text = score_comparison(nw, de)
        out.append(f"  {tag}: newton log score {text}: " + ("met" if ok else "NOT met"))
        equal, err = error_comparison(nw, de)
        out.append(f"  {tag}: newton error vs DE ({err}): " + ("met" if equal else "NOT met"))
        want = NEWTON_RATIO_TARGETS.get(r["n"])
        if want is not None and "reference" in r:
            ratio = r["reference"]["median_s"] / nw["median_s"]
            out.append(f"  {tag}: newton (1 thread) {ratio:.0f}x faster than NumPy/SciPy "
                       f"(target {want:.0f}x): " + ("met" if ratio >= want else "NOT met"))
        out.append(f"  {tag}: newton over DE, 1 thread: {de['median_s'] / nw['median_s']:.1f}x")
    ro = res.get("rollout") or {}
    if ro.get("ok") and "newton" in ro:
        t = ro["newton"]["total_s"]
        out.append(f"  rollout {ro['steps']} steps (newton): {t * 1e3:.1f} ms (target <= 30 ms): "
                   + ("met" if t <= 0.03 else "NOT met")
                   + (f" (CPU {ro['newton']['cpu_s'] * 1e3:.1f} ms: "
                      + ("met" if ro["newton"]["cpu_s"] <= 0.03 else "NOT met") + ")"
                      if "cpu_s" in ro["newton"] else ""))
    if ro.get("ok") and "batch" in ro:
        g = ro["batch"]["t1_s"] / ro["batch"]["t2_s"]
        out.append(f"  predict_trajectories {ro['batch']['trials']} trials, 2 threads over 1: "
                   f"{g:.2f}x (target >= 1.7x): " + ("met" if g >= 1.7 else "NOT met"))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m pushrs.bench [--quick] [--sizes 1000,10000] [--json PATH]``."""
    ap = argparse.ArgumentParser(prog="pushrs bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default=None,
                    help="comma-separated N (joint samples per expert); default 1e3,1e4,1e5,1e6")
    ap.add_argument("--quick", action="store_true",
                    help="N = 1,000 and 10,000, 4 queries, no rollout")
    ap.add_argument("--queries", type=int, default=None, help="steps timed per size (default 24)")
    ap.add_argument("--reference-max", type=int, default=1_000_000,
                    help="largest N for the NumPy/SciPy reference")
    ap.add_argument("--max-samples", default=str(_core.DEFAULT_MAX_SAMPLES),
                    help="cap on each conditional ('none' for the uncapped paper algorithm)")
    ap.add_argument("--uncapped-max", type=int, default=100_000,
                    help="largest N for the extra rows without the max_samples cap")
    ap.add_argument("--blas-threads", default="1",
                    help="OPENBLAS_NUM_THREADS for the reference (default 1: on a busy 2-core "
                         "machine threaded BLAS made the reference up to 30x slower)")
    ap.add_argument("--no-rollout", action="store_true", help="skip the predictor rollout")
    ap.add_argument("--switch-sizes", default="10000,100000",
                    help="N of the second generator (two modes near a switch); '' for none")
    ap.add_argument("--json", default="bench.json", help="where to write the JSON result")
    a = ap.parse_args(argv)
    if a.blas_threads and os.environ.get("OPENBLAS_NUM_THREADS") != a.blas_threads:
        # BLAS reads its thread count at import, long done: rerun in a fresh interpreter.
        import subprocess

        env = {**os.environ, "OPENBLAS_NUM_THREADS": a.blas_threads,
               "OMP_NUM_THREADS": a.blas_threads, "MKL_NUM_THREADS": a.blas_threads}
        args = list(argv) if argv is not None else sys.argv[1:]
        return subprocess.run([sys.executable, "-m", "pushrs.bench", *args], env=env,
                              check=False).returncode
    try:
        sizes = ([int(float(s)) for s in a.sizes.split(",")] if a.sizes
                 else list(SIZES[:2] if a.quick else SIZES))
    except ValueError:
        ap.error(f"--sizes: expected comma-separated integers, got {a.sizes!r}")
    if any(n < 100 for n in sizes):
        ap.error("--sizes: every N must be >= 100")
    queries = a.queries if a.queries is not None else (4 if a.quick else 24)
    if queries < 1:
        ap.error("--queries: expected >= 1")
    max_samples = None if a.max_samples.lower() == "none" else int(a.max_samples)
    switch = [int(float(v)) for v in a.switch_sizes.split(",") if v.strip()]
    res = run(sizes, queries=queries, reference_max=a.reference_max,
              uncapped_max=a.uncapped_max, max_samples=max_samples,
              rollout=not (a.no_rollout or a.quick), log=lambda s: print(s, file=sys.stderr),
              switch_sizes=switch)
    res["command"] = "python -m pushrs.bench " + " ".join(
        argv if argv is not None else sys.argv[1:])
    table = format_table(res)
    print(table)
    res["table"] = table
    atomic_write_text(a.json, json.dumps(res, indent=2) + "\n")
    return 0


