"""Hostile files and absurd arguments (issue 15): each gives one clear error, never a crash, a
hang or a memory blow-up.

Calls that crashed or exhausted the machine before the fix run in a child process under a memory
and time limit (`run_limited`), so that a regression fails this test instead of killing the run.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

import pushrs
from pushrs import cli, sim
from pushrs.errors import DatasetFormatError, ModelFormatError

HERE = os.path.dirname(os.path.abspath(__file__))
DATASET = os.path.join(HERE, "fixtures", "dataset-v1.npz")
MODEL = os.path.join(HERE, "fixtures", "model-v1.npz")
MB = 1 << 20

LIMITED = """
import json, resource, sys, traceback
resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
import numpy as np
import pushrs
from pushrs.errors import DatasetFormatError, ModelFormatError
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
out = {{}}
try:
{body}
    out["result"] = "ok"
except BaseException as exc:
    out["error"] = type(exc).__name__
    out["message"] = str(exc)
out["grew_mb"] = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024
print("RESULT " + json.dumps(out))
"""


def run_limited(body: str, *, limit: int = 1 << 30, timeout: float = 60) -> dict:
    """Run `body` in a child Python under an address-space limit; its outcome as a dict."""
    code = LIMITED.format(limit=limit, body=textwrap.indent(textwrap.dedent(body), "    "))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout, check=False)
    assert "PanicException" not in proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert lines, f"child died (rc {proc.returncode}): {proc.stderr[-2000:]}"
    return json.loads(lines[-1][len("RESULT "):])


def _rewrite(src, dst, **changes):
    """Copy the npz `src` to `dst` with some entries replaced (arrays) or dropped (None)."""
    with np.load(src) as f:
        arrays = {k: f[k] for k in f.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    np.savez(dst, **arrays)
    return dst


def _meta(path, key):
    with np.load(path) as f:
        return json.loads(f[key].tobytes())


def _with_meta(src, dst, key, meta):
    return _rewrite(src, dst, **{key: np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)})


# ---------------------------------------------------------------------------------- not files

def test_a_link_to_dev_zero_is_refused_without_reading(tmp_path):
    link = tmp_path / "zero.npz"
    os.symlink("/dev/zero", link)
    out = run_limited(f"""
        for load, error in [(pushrs.Dataset.load, DatasetFormatError),
                            (pushrs.PushPredictor.load, ModelFormatError)]:
            try:
                load({str(link)!r})
                raise AssertionError("loaded")
            except error as exc:
                assert "not a regular file (a character device)" in str(exc), exc
    """, limit=1 << 30, timeout=30)
    assert out.get("result") == "ok", out
    assert out["grew_mb"] < 50


@pytest.mark.parametrize("load", [pushrs.Dataset.load, pushrs.PushPredictor.load])
def test_a_fifo_is_refused_without_blocking(tmp_path, load):
    fifo = tmp_path / "pipe.npz"
    os.mkfifo(fifo)
    result = {}

    def target():
        try:
            load(fifo)
        except ValueError as exc:
            result["error"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(5)
    if t.is_alive():  # unblock the reader before failing
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        t.join(5)
        pytest.fail("loading a FIFO blocked")
    assert "not a regular file (a FIFO)" in str(result["error"])


@pytest.mark.parametrize("load", [pushrs.Dataset.load, pushrs.PushPredictor.load])
def test_a_directory_is_refused(tmp_path, load):
    with pytest.raises(ValueError, match="not a regular file"):
        load(tmp_path)


# ---------------------------------------------------------------------------------- zip bombs

def _bomb(path, entries, meta_key, meta, big, rows, cols):
    """An npz with `meta` and the entry `big` declared (rows, cols) float64 of deflated zeros."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        for name, arr in entries.items():
            with z.open(f"{name}.npy", "w") as f:
                np.lib.format.write_array(f, np.asarray(arr))
        with z.open(f"{meta_key}.npy", "w") as f:
            np.lib.format.write_array(f, np.frombuffer(json.dumps(meta).encode(), np.uint8))
        with z.open(f"{big}.npy", "w", force_zip64=True) as f:
            header = {"descr": "<f8", "fortran_order": False, "shape": (rows, cols)}
            np.lib.format.write_array_header_1_0(f, header)
            chunk = bytes(8 * MB)
            left = rows * cols * 8
            while left:
                f.write(chunk[: min(left, len(chunk))])
                left -= min(left, len(chunk))
    return path


def test_a_compressed_dataset_is_not_unpacked_beyond_a_bound(tmp_path):
    meta = _meta(DATASET, "metadata")
    rows = 150 * MB // 56
    meta["trials"] = meta["trials"][:1]
    meta["n_trials"] = 1
    path = _bomb(tmp_path / "bomb.npz", {"offsets": np.array([0, rows]),
                                          "object_pose": np.zeros((rows, 7))[:0].reshape(0, 7)},
                 "metadata", meta, "finger_pose", rows, 7)
    assert os.path.getsize(path) < 2 * MB
    out = run_limited(f"pushrs.Dataset.load({str(path)!r})")
    assert out.get("error") == "DatasetFormatError", out
    assert "finger_pose" in out["message"] and "expand" in out["message"]
    assert out["grew_mb"] < 50


def test_a_compressed_model_is_not_unpacked_beyond_a_bound(tmp_path):
    meta = _meta(MODEL, "meta")
    rows = 1_000_000
    dims = (len(meta["global_bandwidth"]), len(meta["local_bandwidth"]))
    path = tmp_path / "bomb.npz"
    # global_samples first (small, valid count check is against it), local_samples the bomb.
    with np.load(MODEL) as f:
        g = f["global_samples"]
    _bomb(path, {"global_samples": np.tile(g[:1], (rows, 1))[:0]}, "meta", meta,
          "local_samples", rows, dims[1])
    out = run_limited(f"pushrs.PushPredictor.load({str(path)!r})")
    assert out.get("error") == "ModelFormatError", out
    assert out["grew_mb"] < 50
    # and a model whose samples themselves are the bomb
    _bomb(path, {"local_samples": np.zeros((0, dims[1]))}, "meta", meta, "global_samples",
          rows, dims[0])
    out = run_limited(f"pushrs.PushPredictor.load({str(path)!r})")
    assert out.get("error") == "ModelFormatError", out
    assert "expand" in out["message"]
    assert out["grew_mb"] < 50


# ------------------------------------------------------------------- damaged or foreign models

def test_truncated_and_empty_models_raise_one_error_type(tmp_path):
    raw = Path(MODEL).read_bytes()
    for n in [0, 1, 10, 100, len(raw) // 2, len(raw) - 100, len(raw) - 1]:
        p = tmp_path / f"cut{n}.npz"
        p.write_bytes(raw[:n])
        with pytest.raises(ModelFormatError, match=str(p)):
            pushrs.PushPredictor.load(p)


def test_the_cli_prints_one_line_for_a_damaged_model(tmp_path, capsys):
    p = tmp_path / "cut.npz"
    p.write_bytes(Path(MODEL).read_bytes()[:3000])
    rc = cli.main(["predict", str(p), "--shape", "box", "--trials", "1", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("pushrs: error: ")
    assert "cut.npz" in err[0]


def test_a_model_config_is_validated_on_load(tmp_path):
    meta = _meta(MODEL, "meta")
    for key, value in [("popsize", 2**61), ("k_nearest", 0), ("max_generations", 2**40),
                       ("n_modes", -1), ("d_max", -1.0), ("method", "magic"), ("bogus", 1)]:
        bad = dict(meta, config={**meta["config"], key: value})
        p = _with_meta(MODEL, tmp_path / f"{key}.npz", "meta", bad)
        with pytest.raises(ModelFormatError, match=key):
            pushrs.PushPredictor.load(p)


def test_experts_with_different_sample_counts_are_refused(tmp_path):
    with np.load(MODEL) as f:
        lo = f["local_samples"]
    p = _rewrite(MODEL, tmp_path / "m.npz", local_samples=lo[:-1])
    with pytest.raises(ModelFormatError, match="local_samples"):
        pushrs.PushPredictor.load(p)


def test_a_model_with_the_wrong_sample_width_is_refused(tmp_path):
    with np.load(MODEL) as f:
        g = f["global_samples"]
    p = _rewrite(MODEL, tmp_path / "m.npz", global_samples=g[:, :-1])
    with pytest.raises(ModelFormatError, match="global_samples"):
        pushrs.PushPredictor.load(p)


# ---------------------------------------------------------------------------------- datasets

def test_offsets_that_skip_rows_are_refused(tmp_path):
    with np.load(DATASET) as f:
        offsets = f["offsets"].copy()
    n = offsets[-1]
    assert len(offsets) == 3  # the fixture's two trials
    for bad in ([3, offsets[1], n], [0, n + 1, n], [0, 1, n], [n, offsets[1], 0]):
        bad = np.array(bad)
        p = _rewrite(DATASET, tmp_path / "d.npz", offsets=bad.astype(np.int64))
        with pytest.raises(DatasetFormatError):
            pushrs.Dataset.load(p)


def test_pose_arrays_of_different_lengths_are_refused(tmp_path):
    with np.load(DATASET) as f:
        op = f["object_pose"]
    p = _rewrite(DATASET, tmp_path / "d.npz", object_pose=np.vstack([op, op[:1]]))
    with pytest.raises(DatasetFormatError, match="object_pose"):
        pushrs.Dataset.load(p)


def test_entries_of_the_wrong_dtype_are_refused(tmp_path):
    with np.load(DATASET) as f:
        fp = f["finger_pose"]
    p = _rewrite(DATASET, tmp_path / "d.npz", finger_pose=fp.astype(np.float32))
    with pytest.raises(DatasetFormatError, match="dtype"):
        pushrs.Dataset.load(p)


# ---------------------------------------------------------------------------------- sizes

ABSURD = {
    "de_popsize": "pushrs.differential_evolution(lambda x: 0.0, [[0, 1]], popsize=10**9)",
    "sample": "k = pushrs.KernelDensity(np.random.default_rng(0).normal(size=(20, 8)))\n"
              "k.conditional(np.zeros(2), [0, 1], fallback='nearest').sample(10**9)",
    "poe_popsize": "pushrs.DE(popsize=2**61, max_generations=1)",
    "build_index": "k = pushrs.KernelDensity(np.random.default_rng(0).normal(size=(20, 8)))\n"
                   "k.build_index([])",
    "se3_exp": "pushrs.se3.exp(np.full(6, 1e154))",
    "de_bounds": "pushrs.differential_evolution(lambda x: float(x[0]), [[-1e308, 1e308]], "
                 "popsize=8, max_generations=2)",
    "threads": "k = pushrs.KernelDensity(np.random.default_rng(0).normal(size=(20, 8)))\n"
               "pushrs.ProductOfExperts([k], [[0, 1]]).condition([np.zeros(2)], "
               "[0, 0, 0, 1, 0, 0, 0], threads=10**7)",
}
NAMED = {"de_popsize": "popsize", "sample": "n:", "poe_popsize": "popsize",
         "build_index": "dims", "se3_exp": "rotation vector", "de_bounds": "bounds",
         "threads": "threads"}


def test_absurd_sizes_give_a_value_error_naming_them():
    # One child for all cases (each start costs ~2 s); a crash in any fails the test.
    out = run_limited(f"""
        cases = {ABSURD!r}
        out["cases"] = {{}}
        for name, code in cases.items():
            try:
                exec(code)
                out["cases"][name] = "returned"
            except BaseException as exc:
                out["cases"][name] = type(exc).__name__ + ": " + str(exc)
    """, timeout=120)
    assert out.get("result") == "ok", out
    for name, got in out["cases"].items():
        assert got.startswith("ValueError: ") and NAMED[name] in got, (name, got)
    assert out["grew_mb"] < 200


def test_predictor_config_ceilings():
    for key in ("popsize", "max_generations", "n_modes", "candidate_modes", "k_nearest"):
        with pytest.raises(ValueError, match=key):
            pushrs.PushPredictor(**{key: 2**61})
        pushrs.PushPredictor(**{key: pushrs.predictor.CONFIG_CEILINGS[key]})


# ---------------------------------------------------------------------------------- small ones

def test_seeds_are_named_and_never_truncated():
    for bad in (-1, 1.5, True, 2**64, "1"):
        with pytest.raises(ValueError, match="seed"):
            pushrs.PushPredictor(seed=bad)
        with pytest.raises(ValueError, match="seed"):
            sim.trial_seeds(bad, 2)
        with pytest.raises(ValueError, match="seed"):
            sim.run_trial("box", bad)
    model = pushrs.PushPredictor.load(MODEL)
    pose = [0, 0, 0, 1, 0, 0, 0]
    with pytest.raises(ValueError, match="seed"):
        model.predict_step("box", [0.3, 0, 0.02, 1, 0, 0, 0], pose, pose, seed=1.5)
    with pytest.raises(ValueError, match="seed"):
        model.predict_trajectory("box", [0.3, 0, 0.02, 1, 0, 0, 0], [pose, pose], seed=-1)


def test_fit_on_something_that_is_not_trials():
    for bad in ([1, 2], 5, ["trial"]):
        with pytest.raises(ValueError, match="dataset"):
            pushrs.PushPredictor().fit(bad)


def test_trial_duration_is_finite_and_bounded():
    for bad in (float("inf"), float("nan"), 1e7, -1.0):
        with pytest.raises(ValueError, match="duration"):
            sim.TrialConfig(duration=bad)
    with pytest.raises(ValueError, match="sample_dt"):
        sim.TrialConfig(duration=100.0, sample_dt=1e-5)
    assert sim.TrialConfig(duration=sim.trials.MAX_DURATION).duration == sim.trials.MAX_DURATION


# ---------------------------------------------------------------------------------- the CLI

def _no_simulation(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("simulated before checking the arguments")

    monkeypatch.setattr(sim, "collect", boom)
    monkeypatch.setattr(sim, "run_trial", boom)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc")
def test_collect_checks_its_output_before_simulating(monkeypatch, capsys, tmp_path):
    _no_simulation(monkeypatch)
    assert cli.main(["collect", "--shape", "box", "--trials", "1", "--out", "/proc/ds.npz"]) == 2
    assert "--out" in capsys.readouterr().err
    # (An existing folder is a sharded collection's --out, docs/scale.md; a folder that cannot
    # be made is refused.)
    blocker = tmp_path / "a-file"
    blocker.write_bytes(b"")
    assert cli.main(["collect", "--shape", "box", "--trials", "1", "--out",
                     str(blocker / "shards")]) == 2
    assert "cannot create folder" in capsys.readouterr().err


def test_render_bounds_the_trial_index(monkeypatch, capsys, tmp_path):
    _no_simulation(monkeypatch)
    with pytest.raises(SystemExit) as exc:
        cli.main(["render", "--shape", "box", "--trial", "100000", "--out",
                  str(tmp_path / "a.png")])
    assert exc.value.code == 2
    assert "--trial" in capsys.readouterr().err


def test_render_checks_the_step_before_simulating(monkeypatch, capsys, tmp_path):
    _no_simulation(monkeypatch)
    assert cli.main(["render", "--shape", "box", "--step", "5000", "--out",
                     str(tmp_path / "a.png")]) == 2
    assert "--step" in capsys.readouterr().err


@pytest.mark.parametrize("args", [
    ["collect", "--shape", "box", "--trials", str(10**9), "--out", "x.npz"],
    ["collect", "--shape", "box", "--trials", "1", "--out", "x.npz", "--seed", "-1"],
    ["predict", MODEL, "--shape", "box", "--workers", str(10**6)],
    ["fit", DATASET, "--out", "m.npz", "--popsize", str(2**61)],
    ["render", "--shape", "box", "--out", "a.png", "--width", str(10**6)],
])
def test_counts_out_of_range_are_refused_by_the_parser(monkeypatch, capsys, tmp_path, args):
    _no_simulation(monkeypatch)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        cli.main(args)
    assert exc.value.code == 2
    assert "Traceback" not in capsys.readouterr().err


def test_a_terminated_save_leaves_no_temporary_file(tmp_path):
    shutil.copy(DATASET, tmp_path / "d.npz")
    script = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        from pushrs import cli
        real = np.savez
        def slow(f, **arrays):
            real(f, **arrays)
            f.flush()
            print("writing", flush=True)
            time.sleep(60)
        np.savez = slow
        sys.exit(cli.main(["fit", {str(tmp_path / "d.npz")!r}, "--out",
                           {str(tmp_path / "m.npz")!r}, "--popsize", "8"]))
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "writing"
        assert any(n.endswith(".tmp") for n in os.listdir(tmp_path))
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert sorted(os.listdir(tmp_path)) == ["d.npz"]


def test_stale_temporary_files_are_removed_on_start(tmp_path, capsys):
    stale = tmp_path / ".pushrs-old.tmp"
    fresh = tmp_path / ".pushrs-new.tmp"
    stale.write_bytes(b"x")
    fresh.write_bytes(b"x")
    two_days_ago = time.time() - 2 * 86400
    os.utime(stale, (two_days_ago, two_days_ago))
    rc = cli.main(["fit", DATASET, "--out", str(tmp_path / "m.npz"), "--popsize", "8",
                   "--generations", "2"])
    assert rc == 0
    assert not stale.exists() and fresh.exists()
    assert ".pushrs-old.tmp" in capsys.readouterr().err
