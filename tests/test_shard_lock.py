"""Shard folders (issue 34): one writer at a time, a full identity on resume, no missing or
foreign shard read without a word."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time

import pytest
from test_hostile import run_limited

import pushrs
from pushrs import pushers
from pushrs.errors import DatasetFormatError
from pushrs.shards import open_sharded
from pushrs.sim import TrialConfig, collect

SHORT = TrialConfig(duration=0.5, settle_time=(0.1, 0.2))
ROUNDS = 20
#: Trials per collection: enough that the winner still holds the lock when the loser starts on
#: a loaded machine (a few seconds).
N = 10

RACER = textwrap.dedent("""
    import json, os, sys, time
    from pushrs.sim import TrialConfig, collect
    base, name, rounds, n = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    for k in range(rounds):
        go = os.path.join(base, f"go-{k}")
        while not os.path.exists(go):
            time.sleep(0.001)
        try:
            collect("box", n, seed=0, workers=1, progress=False, out=os.path.join(base, f"r{k}"),
                    config=TrialConfig(duration=0.5, settle_time=(0.1, 0.2)), shard_size=2)
            result = {"ok": True}
        except Exception as exc:
            result = {"ok": False, "error": type(exc).__name__, "message": str(exc)}
        with open(os.path.join(base, f"{name}-{k}.json"), "w") as f:
            json.dump(result, f)
""")


def _same(a, b) -> bool:
    return len(a) == len(b) and all(x.equal(y) and x.meta == y.meta for x, y in zip(a, b))


def _wait(path, proc, timeout=120.0):
    end = time.monotonic() + timeout
    while not os.path.exists(path):
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        assert time.monotonic() < end, f"no {path}"
        time.sleep(0.01)
    time.sleep(0.01)
    with open(path) as f:
        return json.load(f)


@pytest.mark.slow
def test_two_concurrent_collects_into_one_folder_one_wins_twenty_times(tmp_path):
    script = tmp_path / "racer.py"
    script.write_text(RACER)
    procs = {name: subprocess.Popen([sys.executable, str(script), str(tmp_path), name,
                                     str(ROUNDS), str(N)], stderr=subprocess.PIPE, text=True)
             for name in ("a", "b")}
    reference = collect("box", N, seed=0, workers=1, progress=False, config=SHORT)
    try:
        for k in range(ROUNDS):
            (tmp_path / f"go-{k}").touch()
            results = [_wait(tmp_path / f"{name}-{k}.json", proc) for name, proc in procs.items()]
            assert sorted(r["ok"] for r in results) == [False, True], (k, results)
            (loser,) = [r for r in results if not r["ok"]]
            assert loser["error"] == "FolderBusyError", loser
            assert "being written by another collection (pid " in loser["message"]
            assert _same(pushrs.Dataset.open(tmp_path / f"r{k}"), reference)
    finally:
        for proc in procs.values():
            proc.kill()
            proc.wait()


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    from pushrs._files import FolderBusyError, FolderLock

    with FolderLock(tmp_path), pytest.raises(FolderBusyError, match=f"pid {os.getpid()} on "):
        collect("box", 1, seed=0, workers=1, progress=False, config=SHORT, out=tmp_path)
    assert not os.path.exists(tmp_path / "collection.json")  # refused before anything


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("shards") / "box"
    collect("box", 6, seed=3, workers=1, progress=False, config=SHORT, out=out, shard_size=2)
    return out


def test_resume_compares_the_pusher_and_the_shard_size(folder, tmp_path):
    out = tmp_path / "c"
    shutil.copytree(folder, out)
    with pytest.raises(ValueError, match="pusher differs"):
        collect("box", 6, seed=3, workers=1, progress=False, config=SHORT, out=out,
                resume=True, pusher=pushers.rod(0.005, 0.1))
    with pytest.raises(ValueError, match="shard_size differs"):
        collect("box", 6, seed=3, workers=1, progress=False, config=SHORT, out=out,
                resume=True, shard_size=3)
    # without a shard size, a resume takes the folder's
    again = collect("box", 6, seed=3, workers=1, progress=False, config=SHORT, out=out,
                    resume=True)
    assert _same(again, pushrs.Dataset.open(folder))


def test_a_deleted_shard_is_refused_or_read_partially_saying_what_is_missing(folder, tmp_path):
    out = tmp_path / "c"
    shutil.copytree(folder, out)
    os.unlink(out / "shard-0000002.npz")
    with pytest.raises(DatasetFormatError, match=r"2 of 6 trials are in no shard \(2-3\)"):
        pushrs.Dataset.open(out)
    part = open_sharded(out, partial=True)
    assert part.missing == [2, 3] and not part.complete
    assert len(part) == len(pushrs.Dataset.open(folder)) - 2


def test_a_shard_of_another_collection_is_refused(folder, tmp_path):
    other = tmp_path / "sphere"
    collect("box-enlarged-30", 6, seed=3, workers=1, progress=False, config=SHORT, out=other,
            shard_size=2)
    out = tmp_path / "c"
    shutil.copytree(folder, out)
    shutil.copy(other / "shard-0000002.npz", out / "shard-0000002.npz")
    with pytest.raises(DatasetFormatError, match="not a shard of this collection"):
        pushrs.Dataset.open(out)
    # a shard renamed: its name no longer matches its first trial
    shutil.copytree(folder, tmp_path / "d")
    os.rename(tmp_path / "d" / "shard-0000002.npz", tmp_path / "d" / "shard-0000003.npz")
    with pytest.raises(DatasetFormatError, match="name does not match"):
        open_sharded(tmp_path / "d", partial=True)


def test_a_manifest_declaring_absurd_n_trials_is_refused(folder, tmp_path):
    out = tmp_path / "c"
    shutil.copytree(folder, out)
    manifest = json.loads((out / "collection.json").read_text())
    manifest["n_trials"] = 10**12
    (out / "collection.json").write_text(json.dumps(manifest))
    # in a child under a memory limit: a regression would build a set of 10^12 indices
    r = run_limited(f"pushrs.Dataset.open({str(out)!r})", timeout=60)
    assert r.get("error") == "DatasetFormatError" and "n_trials must be an int" in r["message"], r
