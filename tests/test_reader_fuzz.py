"""Fuzzing of the readers besides the `.npz` loader (issue 34): mutated CSV logs, HDF5 logs and
meshes each give a complete checked result or a ValueError, never a hang, another exception or a
silent partial result; run in child processes under a 1 GB address-space limit and 60 s of CPU
each (tests/fuzz_readers.py), with a wall-clock guard against hangs. A small slice always runs;
the full counts (2,000 CSV, 2,000 HDF5 in four children, 1,000 meshes) are marked slow."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
WALL_LIMIT = 600


def _fuzz(jobs: list[tuple[str, int, int]]) -> dict[str, dict]:
    procs = [(kind, subprocess.Popen([sys.executable, os.path.join(HERE, "fuzz_readers.py"),
                                      kind, str(n), str(seed)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
             for kind, n, seed in jobs]
    totals: dict[str, dict] = {}
    for kind, proc in procs:
        try:
            out, err = proc.communicate(timeout=WALL_LIMIT)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail(f"{kind}: fuzzing did not finish in {WALL_LIMIT} s")
        assert proc.returncode == 0, f"{kind}: child failed: {err[-3000:]}"
        r = json.loads(out.strip().splitlines()[-1])
        assert r["other"] == 0 and r["hang"] == 0, r["others"]
        assert r["read"] + r["refused"] == r["tried"]
        assert r["peak_rss_mb"] < 1024 and r["cpu_s"] < 60, r
        t = totals.setdefault(kind, {"tried": 0, "read": 0, "refused": 0})
        for key in t:
            t[key] += r[key]
    for kind, t in totals.items():  # the mutations reach both outcomes
        assert t["read"] > 0 and t["refused"] > 0, (kind, t)
    return totals


def _kinds() -> list[str]:
    try:
        import h5py  # noqa: F401
    except ImportError:
        return ["csv", "mesh"]
    return ["csv", "hdf5", "mesh"]


def test_a_slice_of_mutated_logs_and_meshes_read_completely_or_raise_value_error():
    sizes = {"csv": 150, "hdf5": 60, "mesh": 150}
    totals = _fuzz([(k, sizes[k], 100) for k in _kinds()])
    assert all(t["tried"] == sizes[k] for k, t in totals.items())


@pytest.mark.slow
def test_thousands_of_mutated_logs_and_meshes_read_completely_or_raise_value_error():
    jobs = {"csv": [("csv", 2000, 0)], "hdf5": [("hdf5", 500, s) for s in range(4)],
            "mesh": [("mesh", 1000, 0)]}
    totals = _fuzz([j for k in _kinds() for j in jobs[k]])
    print(json.dumps(totals))
    assert totals["csv"]["tried"] >= 2000 and totals["mesh"]["tried"] >= 1000
    if "hdf5" in totals:
        assert totals["hdf5"]["tried"] >= 2000
