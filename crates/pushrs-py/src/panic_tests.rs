//! No panic crosses the FFI: every `#[pyfunction]` and `#[pymethods]` entry point of `_core` runs
//! on degenerate input (empty, zero, the largest values) in an embedded interpreter, under
//! `catch_unwind`; each call must return or raise an ordinary exception, never
//! `PanicException` (which escapes `except Exception`) nor a `MemoryError`.
//!
//! `CASES` names each entry point (`function`, `Class.method`, `Class.property`) with the Python
//! statements that exercise it. A new entry point needs a row here: the test lists the module's
//! functions and the classes' methods and properties, and fails naming any without one.

use pyo3::ffi::c_str;
use pyo3::panic::PanicException;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::ffi::CString;
use std::panic::{catch_unwind, AssertUnwindSafe};

/// Fixtures and helpers every case can use: `m` (the module), `np`, degenerate `ARRAYS`,
/// `COUNTS` (0, 1, 2^31, 2^63 - 1, 2^64 - 1), `FLOATS`, and fitted objects `kde`, `cond`,
/// `empty_cond`, `poe`, `pred`, `de`, `copts`, `de_opts`, `step`, `rcfg`. `call(f, ...)` swallows
/// ordinary exceptions only.
const PRELUDE: &std::ffi::CStr = c_str!(
    r#"
import warnings
warnings.simplefilter("ignore")
import numpy as np
BIG = float(np.finfo(np.float64).max)
COUNTS = [0, 1, 2**31, 2**63 - 1, 2**64 - 1]
FLOATS = [0.0, -0.0, 1e-300, BIG, -BIG, float("inf"), float("nan")]
ARRAYS = [np.zeros(0), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((0, 6)), np.zeros((0, 7)),
          np.zeros((3, 0)), np.zeros(2), np.zeros(6), np.zeros(7), np.zeros((2, 6)),
          np.zeros((2, 7)), np.zeros((2, 8)), np.full((2, 6), BIG), np.full((2, 7), -BIG),
          np.full(7, BIG), np.full(6, 1e154), np.full((2, 8), BIG), np.full((2, 2), BIG),
          np.array([[np.nan] * 7]), np.zeros((1, 1)), np.zeros((2, 2, 2)), []]
POSE = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])

def call(f, *args, **kwargs):
    try:
        f(*args, **kwargs)
    except MemoryError:
        raise
    except Exception:
        pass

rng = np.random.default_rng(0)
kde = m.KernelDensity(rng.normal(size=(40, 8)))
cond = kde.conditional(np.zeros(2), [0, 1], fallback="nearest")
empty_cond = kde.conditional(np.full(2, 50.0), [0, 1])
poe = m.ProductOfExperts([kde], [[0, 1]])
Y = [np.zeros(2)]
pred = poe.condition(Y, POSE).search(m.DE(popsize=8, max_generations=2), 0)
de = m.differential_evolution(lambda x: float(x @ x), [[-1.0, 1.0]], popsize=8,
                              max_generations=2)
copts = m.CondOptions()
de_opts = m.DE()
step = poe.condition(Y, POSE)
rcfg = m.RolloutConfig(cond=m.CondOptions(d_max=[1.0, 2.0]), rest_threshold=0.0,
                       contact_depth=0.0, contact_tolerance=0.0, contact_max_iterations=1,
                       contact_min_horizontal=0.0)
"#
);

/// (entry point, Python statements exercising it on degenerate input).
const CASES: &[(&str, &str)] = &[
    ("se3_exp", "for a in ARRAYS: call(m.se3_exp, a)"),
    (
        "step_features",
        r#"
P2 = np.tile(POSE, (2, 1))
V2 = np.zeros((2, 3))
good = [P2, P2, P2, V2, V2, np.tile([0.0, 0.0, 1.0], (2, 1))]
for i in range(6):
    for a in ARRAYS + [np.full((2, 3), np.nan), np.full((2, 3), BIG), np.zeros((3, 3))]:
        args = list(good)
        args[i] = a
        for rep in ("paper", "gravity"):
            call(m.step_features, *args, rep)
for rep in ("", "other", "gravity"):
    for axes in ([], [0, 1, 2], [3], [2**63 - 1], [0] * 1000):
        call(m.step_features, *good, rep, axes)
"#,
    ),
    (
        "rollouts",
        r#"
kg = m.KernelDensity(rng.normal(size=(60, 16)))
kl = m.KernelDensity(rng.normal(size=(60, 18)))
poe2 = m.ProductOfExperts([kg, kl], [list(range(10)), list(range(12))])
BOX = np.r_[[0.08, 0.025, 0.06], [0.0, 0.0, 0.0], np.eye(3).ravel()][None]
F = np.tile(POSE, (1, 3, 1))
RKW = dict(cond=m.CondOptions(d_max=[40.0, 48.0], k_nearest=32, max_samples=512), n_modes=8,
           representation="gravity", rest_shortcut=True, rest_threshold=0.02,
           rest_translation=5e-4, rest_rotation=0.004, contact_depth=0.001,
           contact_tolerance=1e-6, contact_max_iterations=8, contact_min_horizontal=0.1)
def rc(**kw):
    try:
        return m.RolloutConfig(**{**RKW, **kw})
    except MemoryError:
        raise
    except Exception:
        return None
def opt(f, **kw):
    try:
        return f(**kw)
    except MemoryError:
        raise
    except Exception:
        return None
def roll(config, args=None, **kw):
    if config is not None:
        call(m.rollouts, *(args or good), config, **kw)
cfg = rc()
good = [poe2, BOX, 0.01, POSE[None], F, [[1, 2, 3]]]
for i in range(1, 5):
    for a in ARRAYS + [np.full((1, 15), BIG), np.full((1, 3, 7), BIG), np.zeros((1, 0, 7))]:
        args = list(good)
        args[i] = a
        roll(cfg, args)
for v in FLOATS:
    roll(cfg, [poe2, BOX, v, POSE[None], F, [[1, 2, 3]]])
    for key in ("rest_threshold", "rest_translation", "rest_rotation", "contact_depth",
                "contact_tolerance", "contact_min_horizontal"):
        roll(rc(**{key: v}))
    c = opt(m.CondOptions, d_max=[v, v])
    if c is not None:
        roll(rc(cond=c))
    d = opt(m.DE, popsize=8, max_generations=2, tol=v)
    if d is not None:
        roll(rc(search=d))
for c in COUNTS:
    for key in ("n_modes", "contact_max_iterations"):
        roll(rc(**{key: c}))
    for key in ("k_nearest", "max_samples"):
        o = opt(m.CondOptions, d_max=[40.0, 48.0], **{key: c})
        if o is not None:
            roll(rc(cond=o))
    for key in ("popsize", "max_generations"):
        d = opt(m.DE, **{key: c})
        if d is not None and c < 2**31:
            roll(rc(search=d))
    roll(cfg, threads=c)
    roll(cfg, [poe2, BOX, 0.01, POSE[None], F, [[c, c, c]]])
roll(rc(search=m.DE(popsize=8, max_generations=2)))
roll(cfg, [poe, BOX, 0.01, POSE[None], F, [[1, 2, 3]]])
roll(cfg, good[:5] + [[[-1, 2, 3]]])
roll(rcfg)
roll(rcfg, threads=1, symmetries=np.eye(3))
roll(cfg, symmetries=np.eye(3))
call(m.rollouts, *good, 1)
call(m.rollouts, *good)
call(m.rollouts, *good, cfg, n_modes=2)
"#,
    ),
    (
        "box_proximity",
        r#"
BOX = np.r_[[0.08, 0.025, 0.06], [0.0, 0.0, 0.0], np.eye(3).ravel()][None]
for a in ARRAYS:
    call(m.box_proximity, a, 0.01, POSE[None], POSE[None])
    call(m.box_proximity, BOX, 0.01, a, a)
    call(m.box_proximity, BOX, 0.01, a, POSE[None])
for v in FLOATS:
    call(m.box_proximity, BOX, v, POSE[None], POSE[None])
    call(m.box_proximity, np.full((1, 15), v), 0.01, POSE[None], POSE[None])
"#,
    ),
    ("se3_log", "for a in ARRAYS: call(m.se3_log, a)"),
    ("se3_compose", "for a in ARRAYS:\n for b in ARRAYS: call(m.se3_compose, a, b)"),
    ("se3_inverse", "for a in ARRAYS: call(m.se3_inverse, a)"),
    ("se3_relative", "for a in ARRAYS:\n for b in ARRAYS: call(m.se3_relative, a, b)"),
    ("se3_express", "for a in ARRAYS:\n for b in ARRAYS: call(m.se3_express, a, b)"),
    (
        "se3_transform_points",
        "for a in ARRAYS:\n for b in ARRAYS: call(m.se3_transform_points, a, b)",
    ),
    (
        "differential_evolution",
        r#"
f = lambda x: float(np.sum(x))
for b in ARRAYS + [[[-BIG, BIG]], [[0.0, 0.0]], [[1.0, 0.0]]]:
    call(m.differential_evolution, f, b, max_generations=1)
for c in COUNTS:
    call(m.differential_evolution, f, [[0.0, 1.0]], popsize=c, max_generations=1)
    call(m.differential_evolution, f, [[0.0, 1.0]], popsize=8, max_generations=c, tol=1.0)
for v in FLOATS:
    call(m.differential_evolution, f, [[0.0, 1.0]], popsize=8, max_generations=1, tol=v)
    call(m.differential_evolution, f, [[0.0, 1.0]], popsize=8, max_generations=1,
         recombination=v)
    call(m.differential_evolution, f, [[0.0, 1.0]], popsize=8, max_generations=1, mutation=v)
    call(m.differential_evolution, lambda x: v, [[0.0, 1.0]], popsize=8, max_generations=1)
for a in ARRAYS:
    call(m.differential_evolution, f, [[0.0, 1.0]], popsize=8, max_generations=1, init=a)
call(m.differential_evolution, f, [[0.0, 1.0]], seed=-1)
call(m.differential_evolution, f, [[0.0, 1.0]], seed=2**64)
call(m.differential_evolution, f, [[0.0, 1.0]], strategy="")
call(m.differential_evolution, 0, [[0.0, 1.0]])
"#,
    ),
    (
        "KernelDensity.__new__",
        r#"
for a in ARRAYS:
    call(m.KernelDensity, a)
    for bw in ARRAYS + ["", None, 0.0]:
        call(m.KernelDensity, a, bandwidth=bw)
"#,
    ),
    (
        "KernelDensity.add",
        "k = m.KernelDensity(np.zeros((2, 2)))\nfor a in ARRAYS: call(k.add, a)",
    ),
    (
        "KernelDensity.log_density",
        "for a in ARRAYS: call(kde.log_density, a)",
    ),
    (
        "KernelDensity.conditional",
        r#"
for dims in [[], [0], [0, 1], [7, 7], [8], [-1], [2**62], list(range(8))]:
    for y in ARRAYS:
        call(kde.conditional, y, dims)
for c in COUNTS:
    call(kde.conditional, np.zeros(2), [0, 1], fallback="nearest", k_nearest=c)
    call(kde.conditional, np.zeros(2), [0, 1], max_samples=c, use_index=True)
    call(kde.conditional, np.zeros(2), [0, 1], max_samples=c, use_index=False)
for v in FLOATS:
    call(kde.conditional, np.zeros(2), [0, 1], d_max=v)
call(kde.conditional, np.zeros(2), [0, 1], fallback="")
"#,
    ),
    (
        "KernelDensity.build_index",
        "for dims in [[], [0], [0, 0], [8], [-1], [2**62], list(range(8)), list(range(9))]:\n call(kde.build_index, dims)",
    ),
    ("KernelDensity.bandwidth", "kde.bandwidth"),
    ("KernelDensity.n_samples", "kde.n_samples"),
    ("KernelDensity.dim", "kde.dim"),
    ("KernelDensity.column_bytes", "kde.column_bytes"),
    ("KernelDensity.samples", "kde.samples"),
    ("KernelDensity.__repr__", "repr(kde)"),
    (
        "Conditional.sample",
        r#"
for c in [cond, empty_cond]:
    for n in COUNTS:
        call(c.sample, n)
        call(c.sample, n, seed=n)
    call(c.sample, 1, seed=-1)
    call(c.sample, 1, seed=1.5)
"#,
    ),
    (
        "Conditional.log_density",
        "for c in [cond, empty_cond]:\n for a in ARRAYS: call(c.log_density, a)",
    ),
    ("Conditional.mean", "call(cond.mean)\ncall(empty_cond.mean)"),
    ("Conditional.weights", "cond.weights, empty_cond.weights"),
    ("Conditional.log_weights", "cond.log_weights, empty_cond.log_weights"),
    ("Conditional.samples", "cond.samples, empty_cond.samples"),
    ("Conditional.bandwidth", "cond.bandwidth, empty_cond.bandwidth"),
    ("Conditional.dims", "cond.dims, empty_cond.dims"),
    ("Conditional.indices", "cond.indices, empty_cond.indices"),
    ("Conditional.sq_distances", "cond.sq_distances, empty_cond.sq_distances"),
    ("Conditional.empty", "cond.empty, empty_cond.empty"),
    ("Conditional.fallback_used", "cond.fallback_used, empty_cond.fallback_used"),
    ("Conditional.n_within", "cond.n_within, empty_cond.n_within"),
    ("Conditional.dropped_mass", "cond.dropped_mass, empty_cond.dropped_mass"),
    ("Conditional.stats_exact", "cond.stats_exact, empty_cond.stats_exact"),
    ("Conditional.n_samples", "cond.n_samples, empty_cond.n_samples"),
    ("Conditional.__len__", "len(cond), len(empty_cond)"),
    ("Conditional.__repr__", "repr(cond), repr(empty_cond)"),
    ("DEResult.x", "de.x"),
    ("DEResult.fun", "de.fun"),
    ("DEResult.nfev", "de.nfev"),
    ("DEResult.nit", "de.nit"),
    ("DEResult.converged", "de.converged"),
    ("DEResult.__repr__", "repr(de)"),
    (
        "ProductOfExperts.__new__",
        r#"
for experts in [[], [kde], [kde, kde], [0]]:
    for dims in [[], [[]], [[0, 1]], [[0, 1], [0, 1]], [[8]], [[-1]], [[2**62]], [list(range(8))]]:
        call(m.ProductOfExperts, experts, dims)
for ll in FLOATS + [None, True, "x", [], [None], [0.1, 0.1], [BIG], [float("nan")], 2**64, -1]:
    call(m.ProductOfExperts, [kde], [[0, 1]], local_linear=ll)
    call(m.ProductOfExperts, [kde, kde], [[0, 1], [0, 1]], local_linear=ll)
# Local linear conditionals on degenerate steps: far queries (the nearest fallback), huge ridges.
for ll in [1e-300, 0.05, BIG]:
    q = m.ProductOfExperts([kde], [[0, 1]], local_linear=ll)
    for y in [np.zeros(2), np.full(2, 1e6), np.full(2, 1e154)]:
        for search in [m.Newton(), m.DE(popsize=8, max_generations=1)]:
            call(lambda: q.condition([y], POSE).search(search))
    call(lambda: q.search_batch(q.condition_batch([np.zeros((2, 2))], np.tile(POSE, (2, 1, 1)))))
    call(lambda: q.condition([np.zeros(2)], POSE).log_score(np.zeros((2, 6))))
"#,
    ),
    (
        "PendingBatch.wait",
        r#"
steps = poe.condition_batch([np.zeros((2, 2))], np.tile(POSE, (2, 1, 1)))
job = poe.search_batch_start(steps)
call(job.wait)
call(job.wait)
# Steps of which one expert abstained ("skip"); every expert abstaining is an error.
half = m.ProductOfExperts([kde, kde], [[0, 1], [0, 1]])
call(half.condition_batch, [np.full((2, 2), 1e6)] * 2, np.tile(POSE, (2, 2, 1)),
     m.CondOptions(fallback="skip"))
skipped = half.condition_batch([np.full((2, 2), 1e6), np.zeros((2, 2))],
                               np.tile(POSE, (2, 2, 1)), m.CondOptions(fallback="skip"))
for search in [m.Newton(), m.DE(popsize=8, max_generations=1)]:
    job = half.search_batch_start(skipped, search)
    call(job.wait)
"#,
    ),
    (
        "PendingBatch.__repr__",
        r#"
job = poe.search_batch_start(poe.condition_batch([np.zeros((2, 2))], np.tile(POSE, (2, 1, 1))))
repr(job)
call(job.wait)
repr(job)
"#,
    ),
    (
        "PendingBatch.done",
        r#"
job = poe.search_batch_start(poe.condition_batch([np.zeros((2, 2))], np.tile(POSE, (2, 1, 1))))
call(lambda: job.done)
call(job.wait)
call(lambda: job.done)
"#,
    ),
    (
        "CondOptions.__new__",
        r#"
for v in FLOATS + [None, [], [1.0], [1.0, 2.0], [float("nan")], "x", 2**64]:
    call(m.CondOptions, d_max=v)
for c in COUNTS + [None]:
    call(m.CondOptions, k_nearest=c)
    call(m.CondOptions, max_samples=c)
    call(m.CondOptions, fallback="skip", k_nearest=c)
for f in ["", "nearest", "skip", "error", None]:
    call(m.CondOptions, fallback=f)
call(m.CondOptions, use_index=None)
"#,
    ),
    ("CondOptions.__repr__", "repr(copts); repr(m.CondOptions(d_max=[1.0, 2.0]))"),
    ("CondOptions.d_max", "copts.d_max"),
    ("CondOptions.fallback", "copts.fallback"),
    ("CondOptions.k_nearest", "copts.k_nearest"),
    ("CondOptions.max_samples", "copts.max_samples"),
    ("CondOptions.use_index", "copts.use_index"),
    ("CondOptions.__eq__", "copts == copts; copts == 1"),
    ("CondOptions.__ne__", "copts != copts"),
    ("CondOptions.__lt__", "call(lambda: copts < copts)"),
    ("CondOptions.__le__", "call(lambda: copts <= copts)"),
    ("CondOptions.__gt__", "call(lambda: copts > copts)"),
    ("CondOptions.__ge__", "call(lambda: copts >= copts)"),
    ("CondOptions.__hash__", "call(hash, copts)"),
    ("Newton.__new__", "m.Newton(); call(m.Newton, 1)"),
    ("Newton.__repr__", "repr(m.Newton())"),
    ("Newton.__eq__", "m.Newton() == m.Newton(); m.Newton() == copts"),
    ("Newton.__ne__", "m.Newton() != m.Newton()"),
    ("Newton.__lt__", "call(lambda: m.Newton() < m.Newton())"),
    ("Newton.__le__", "call(lambda: m.Newton() <= m.Newton())"),
    ("Newton.__gt__", "call(lambda: m.Newton() > m.Newton())"),
    ("Newton.__ge__", "call(lambda: m.Newton() >= m.Newton())"),
    ("Newton.__hash__", "call(hash, m.Newton())"),
    (
        "DE.__new__",
        r#"
for c in COUNTS:
    for name in ["popsize", "max_generations"]:
        call(m.DE, **{name: c})
    call(m.DE, popsize=c, strategy="best2bin")
for v in FLOATS:
    for name in ["tol", "recombination", "mutation"]:
        call(m.DE, **{name: v})
    call(m.DE, mutation=(v, v))
for kw in [{"strategy": ""}, {"precision": ""}, {"mutation": "x"}, {"mutation": (2.0, 0.0)},
           {"precision": "f64"}, {"strategy": "best1exp"}]:
    call(m.DE, **kw)
"#,
    ),
    ("DE.__repr__", "repr(de_opts); repr(m.DE(mutation=0.5))"),
    ("DE.popsize", "de_opts.popsize"),
    ("DE.max_generations", "de_opts.max_generations"),
    ("DE.tol", "de_opts.tol"),
    ("DE.strategy", "de_opts.strategy"),
    ("DE.mutation", "de_opts.mutation; m.DE(mutation=0.5).mutation"),
    ("DE.recombination", "de_opts.recombination"),
    ("DE.precision", "de_opts.precision"),
    ("DE.__eq__", "de_opts == de_opts; de_opts == 1"),
    ("DE.__ne__", "de_opts != de_opts"),
    ("DE.__lt__", "call(lambda: de_opts < de_opts)"),
    ("DE.__le__", "call(lambda: de_opts <= de_opts)"),
    ("DE.__gt__", "call(lambda: de_opts > de_opts)"),
    ("DE.__ge__", "call(lambda: de_opts >= de_opts)"),
    ("DE.__hash__", "call(hash, de_opts)"),
    (
        "ProductOfExperts.condition",
        r#"
for ys in [[], Y, Y * 2] + [[a] for a in ARRAYS]:
    for off in ARRAYS + [POSE]:
        call(poe.condition, ys, off)
for c in [None, copts, 1, "x", m.CondOptions(d_max=[1.0, 2.0]), m.CondOptions(fallback="skip"),
          m.CondOptions(fallback="error"), m.CondOptions(use_index=False, max_samples=None)]:
    call(poe.condition, Y, POSE, c)
    call(poe.condition, [np.full(2, 1e6)], POSE, c)
for t in COUNTS:
    call(poe.condition, Y, POSE, threads=t)
"#,
    ),
    (
        "ProductOfExperts.condition_batch",
        r#"
YB = [np.zeros((2, 2))]
OB = np.tile(POSE, (2, 1, 1))
for ys in [[], YB, YB * 2, [np.zeros((3, 2))]] + [[a] for a in ARRAYS]:
    for off in ARRAYS + [OB, POSE, np.tile(POSE, (3, 1, 1))]:
        call(poe.condition_batch, ys, off)
for c in [None, copts, 1, m.CondOptions(fallback="error")]:
    call(poe.condition_batch, [np.full((2, 2), 1e6)], OB, c)
for t in COUNTS:
    call(poe.condition_batch, YB, OB, threads=t)
"#,
    ),
    (
        "ProductOfExperts.search_batch",
        r#"
far = poe.condition([np.full(2, 1e6)], POSE)
for steps in [[], [step], [step, far], [step, 1], [None], "x"]:
    for search in [None, m.Newton(), m.DE(popsize=8, max_generations=1), "de", 1]:
        call(poe.search_batch, steps, search)
for c in COUNTS:
    call(poe.search_batch, [step], seeds=[c])
    call(poe.search_batch, [step], n_modes=c)
    call(poe.search_batch, [step], threads=c)
call(poe.search_batch, [step], seeds=[])
call(poe.search_batch, [step], seeds=[1.5])
"#,
    ),
    (
        "ProductOfExperts.search_batch_start",
        r#"
def sbs(*args, **kw):
    try:
        job = poe.search_batch_start(*args, **kw)
    except MemoryError:
        raise
    except Exception:
        return
    call(job.wait)
    call(job.wait)
for steps in [[], [step], [step, step], [step, 1]]:
    for search in [None, m.Newton(), m.DE(popsize=8, max_generations=1), "de"]:
        sbs(steps, search)
for c in COUNTS:
    sbs([step], seeds=[c])
    sbs([step], n_modes=c)
    sbs([step], threads=c)
"#,
    ),
    (
        "Step.search",
        r#"
for s in [step, poe.condition([np.full(2, 1e6)], POSE)]:
    for search in [None, m.Newton(), m.DE(popsize=8, max_generations=1),
                   m.DE(popsize=8, max_generations=1, precision="f64"), "newton", 1, copts]:
        call(s.search, search)
    for c in COUNTS + [-1, 1.5, None, rng]:
        call(s.search, seed=c)
    for c in COUNTS:
        call(s.search, n_modes=c)
        call(s.search, threads=c)
"#,
    ),
    (
        "Step.log_score",
        r#"
# Also a step of which one expert abstained (the "skip" fallback).
half = m.ProductOfExperts([kde, kde], [[0, 1], [0, 1]])
skipped = half.condition([np.full(2, 1e6), np.zeros(2)], np.tile(POSE, (2, 1)),
                         m.CondOptions(fallback="skip"))
for s in [step, skipped]:
    for a in ARRAYS + [np.full(6, 1e300), np.full((3, 6), -BIG)]:
        call(s.log_score, a)
    for c in COUNTS:
        call(s.log_score, np.zeros(6), threads=c)
"#,
    ),
    (
        "Step.hessian",
        r#"
for s in [step, skipped]:
    for a in ARRAYS + [np.full(6, 1e300), np.full((3, 6), -BIG)]:
        call(s.hessian, a)
"#,
    ),
    ("Step.empty", "step.empty"),
    ("Step.n_selected", "step.n_selected"),
    ("Step.time_conditional", "step.time_conditional"),
    ("Step.__repr__", "repr(step)"),
    (
        "RolloutConfig.__new__",
        r#"
good = dict(cond=m.CondOptions(d_max=[1.0, 2.0]), rest_threshold=0.0, contact_depth=0.0,
            contact_tolerance=0.0, contact_max_iterations=1, contact_min_horizontal=0.0)
call(m.RolloutConfig, **good)
for key in ["rest_threshold", "contact_depth", "contact_tolerance", "contact_min_horizontal",
            "rest_translation", "rest_rotation"]:
    for v in FLOATS:
        call(m.RolloutConfig, **{**good, key: v})
for c in COUNTS:
    call(m.RolloutConfig, **{**good, "contact_max_iterations": c})
    call(m.RolloutConfig, **{**good, "n_modes": c})
for kw in [{"cond": None}, {"cond": copts}, {"cond": 1}, {"search": "x"}, {"search": m.DE()},
           {"representation": ""}, {"representation": "heading"}]:
    call(m.RolloutConfig, **{**good, **kw})
"#,
    ),
    ("RolloutConfig.n_modes", "rcfg.n_modes"),
    ("RolloutConfig.representation", "rcfg.representation"),
    ("RolloutConfig.__repr__", "repr(rcfg)"),
    ("ProductOfExperts.n_experts", "poe.n_experts"),
    ("ProductOfExperts.cond_dims", "poe.cond_dims"),
    ("ProductOfExperts.local_linear", "poe.local_linear"),
    ("ProductOfExperts.__repr__", "repr(poe)"),
    ("Prediction.motion", "pred.motion"),
    ("Prediction.log_score", "pred.log_score"),
    ("Prediction.nfev", "pred.nfev"),
    ("Prediction.nit", "pred.nit"),
    ("Prediction.converged", "pred.converged"),
    ("Prediction.modes", "pred.modes"),
    ("Prediction.mode_scores", "pred.mode_scores"),
    ("Prediction.empty", "pred.empty"),
    ("Prediction.n_selected", "pred.n_selected"),
    ("Prediction.n_within", "pred.n_within"),
    ("Prediction.dropped_mass", "pred.dropped_mass"),
    ("Prediction.stats_exact", "pred.stats_exact"),
    ("Prediction.bounds", "pred.bounds"),
    ("Prediction.time_conditional", "pred.time_conditional"),
    ("Prediction.time_optimise", "pred.time_optimise"),
    ("Prediction.__repr__", "repr(pred)"),
];

/// Every entry point of the module: its public functions, and each class's methods and
/// properties (everything in the class's own namespace but `__doc__` and `__module__`).
const ENTRY_POINTS: &std::ffi::CStr = c_str!(
    r#"
import inspect
ENTRIES = []
for name, obj in vars(m).items():
    if name.startswith("_"):
        continue
    if inspect.isclass(obj):
        if issubclass(obj, BaseException):
            continue
        ENTRIES += [f"{name}.{a}" for a in vars(obj) if a not in ("__doc__", "__module__")]
    elif callable(obj):
        ENTRIES.append(name)
"#
);

fn run_case(py: Python<'_>, globals: &Bound<'_, PyDict>, code: &str) -> Result<(), String> {
    let code = CString::new(code).map_err(|e| e.to_string())?;
    let outcome = catch_unwind(AssertUnwindSafe(|| py.run(&code, Some(globals), None)));
    match outcome {
        Err(_) => Err("a Rust panic unwound out of the call".to_string()),
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) if e.is_instance_of::<PanicException>(py) => Err(format!("PanicException: {e}")),
        Ok(Err(e)) => Err(format!("{e}")),
    }
}

#[test]
fn no_entry_point_panics_on_degenerate_input() {
    Python::initialize();
    Python::attach(|py| {
        add_site_packages(py);
        let module = pyo3::wrap_pymodule!(super::_core)(py);
        let globals = PyDict::new(py);
        globals.set_item("m", module.bind(py)).expect("set m");
        py.run(PRELUDE, Some(&globals), None)
            .unwrap_or_else(|e| panic!("prelude failed: {e}"));

        let mut failures = Vec::new();
        for (entry, code) in CASES {
            if let Err(why) = run_case(py, &globals, code) {
                failures.push(format!("{entry}: {why}"));
            }
        }

        py.run(ENTRY_POINTS, Some(&globals), None)
            .unwrap_or_else(|e| panic!("listing entry points failed: {e}"));
        let entries: Vec<String> = globals
            .get_item("ENTRIES")
            .expect("ENTRIES")
            .expect("ENTRIES set")
            .extract()
            .expect("a list of str");
        assert!(
            entries.len() > 40,
            "found only {} entry points",
            entries.len()
        );
        for entry in &entries {
            if !CASES.iter().any(|(name, _)| name == entry) {
                failures.push(format!("{entry}: no case in CASES"));
            }
        }
        assert!(failures.is_empty(), "{}", failures.join("\n"));
    });
}

/// Puts the site-packages of the Python on `PATH` (or `PYO3_PYTHON`) on the embedded
/// interpreter's `sys.path`, so that it finds NumPy there: the embedded interpreter is the
/// libpython the loader finds, whose own prefix need not hold NumPy (a pyenv or venv Python
/// builds the extension, the system's libpython runs the test).
fn add_site_packages(py: Python<'_>) {
    let python = std::env::var("PYO3_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let Ok(out) = std::process::Command::new(python)
        .args([
            "-c",
            "import site, sys; print('\\n'.join(site.getsitepackages() + sys.path))",
        ])
        .output()
    else {
        return;
    };
    let paths: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|p| p.contains("site-packages") || p.contains("dist-packages"))
        .map(str::to_owned)
        .collect();
    let sys = py.import("sys").expect("import sys");
    let path = sys.getattr("path").expect("sys.path");
    for p in paths {
        if !path.contains(&p).unwrap_or(true) {
            path.call_method1("append", (p,)).expect("sys.path.append");
        }
    }
}
