"""Fuzzing of the file formats (issue 15): 2,000 mutated files per format, each loads the
identical content or raises the format's one error type; run in child processes under a 1 GB
address-space limit and 60 s of CPU (RLIMIT_CPU, tests/fuzz_formats.py), with a wall-clock guard
of WALL_LIMIT s against hangs (a shared machine stretches the wall time, not the CPU time)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
N_FILES = 2000
WALL_LIMIT = 300


@pytest.mark.slow
def test_mutated_files_load_identically_or_raise_the_one_error():
    pytest.importorskip("hypothesis")
    procs = {kind: subprocess.Popen([sys.executable, os.path.join(HERE, "fuzz_formats.py"),
                                     kind, str(N_FILES)],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for kind in ("dataset", "model")}
    results = {}
    for kind, proc in procs.items():
        try:
            out, err = proc.communicate(timeout=WALL_LIMIT)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail(f"{kind}: fuzzing did not finish in {WALL_LIMIT} s")
        assert proc.returncode == 0, f"{kind}: child failed: {err[-3000:]}"
        assert "PanicException" not in err
        results[kind] = json.loads(out.strip().splitlines()[-1])
    for kind, r in results.items():
        assert r["tried"] >= N_FILES, r
        assert r["other"] == 0, r["others"]
        assert r["loaded"] + r["refused"] == r["tried"]
        # the mutations reach both outcomes and every kind of edit
        assert r["loaded"] > 0 and r["refused"] > 0, r
        assert set(r["by_kind"]) == {"truncate", "bitflip", "zip_header", "npy_header", "shape",
                                     "metadata"}, r["by_kind"]
        assert r["peak_rss_mb"] < 1024 and r["cpu_s"] < 60
