"""Collections that never lose finished work: shards, resume after SIGKILL, dead workers, signals.

Real child processes get real signals; trials are short (TrialConfig below) so 200 fit the
test budget.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

import pushrs
from pushrs.sim import TrialConfig, collect, trial_seeds

SHORT = TrialConfig(duration=0.5, settle_time=(0.1, 0.2))
N = 200
SEED = 5


@pytest.fixture(scope="module")
def reference():
    """The uninterrupted collection, in memory."""
    return collect("box", N, seed=SEED, workers=2, progress=False, config=SHORT)


def _same(a, b) -> bool:
    return len(a) == len(b) and all(x.equal(y) and x.meta == y.meta for x, y in zip(a, b))


CHILD = textwrap.dedent("""
    import sys
    from pushrs.sim import TrialConfig, collect
    if __name__ == "__main__":
        collect("box", {n}, seed={seed}, workers=2, progress=False, out=sys.argv[1],
                resume=True, shard_size=int(sys.argv[2]),
                config=TrialConfig(duration=0.5, settle_time=(0.1, 0.2)))
""")


def _shards(folder) -> list[str]:
    return sorted(f for f in os.listdir(folder) if f.startswith("shard-")) \
        if os.path.isdir(folder) else []


def _descendants(pid: int) -> set[int]:
    """Every live process below `pid` (from /proc)."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _alive(pids) -> set[int]:
    alive = set()
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] != "Z":
                    alive.add(p)
        except OSError:
            pass
    return alive


def _wait_gone(pids, timeout=5.0) -> set[int]:
    end = time.monotonic() + timeout
    while _alive(pids) and time.monotonic() < end:
        time.sleep(0.05)
    return _alive(pids)


def _wait_for_shards(folder, at_least: int, proc, timeout=120.0) -> None:
    end = time.monotonic() + timeout
    while len(_shards(folder)) < at_least:
        assert proc.poll() is None, "the collection ended before it was killed"
        assert time.monotonic() < end, "no shard appeared"
        time.sleep(0.02)


@pytest.mark.slow
def test_collect_killed_twice_and_resumed_equals_the_uninterrupted_collection(tmp_path,
                                                                             reference):
    script = tmp_path / "child.py"
    script.write_text(CHILD.format(n=N, seed=SEED))
    out = tmp_path / "shards"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    for kills, at in enumerate((3, 9)):
        proc = subprocess.Popen([sys.executable, str(script), str(out), "10"], env=env,
                                start_new_session=True)
        _wait_for_shards(out, at, proc)
        below = _descendants(proc.pid)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        assert not _wait_gone(below), "workers outlived the killed collection"
        with pytest.raises(pushrs.errors.DatasetFormatError, match="incomplete collection"):
            pushrs.Dataset.open(out)
        partial = pushrs.shards.open_sharded(out, partial=True)
        assert not partial.complete and len(partial) < N and partial.missing
    proc = subprocess.Popen([sys.executable, str(script), str(out), "10"], env=env)
    assert proc.wait(300) == 0
    data = pushrs.Dataset.open(out)
    assert data.complete and len(data) == len(reference) == N - len(reference.failures)
    assert _same(data, reference)  # trial for trial, bit for bit, in seed order
    assert [f["seed"] for f in data.failures] == [f["seed"] for f in reference.failures]
    assert list(data.indices) == sorted(set(data.indices))  # nothing duplicated
    assert data.n_samples == reference.n_samples


def test_a_worker_killed_mid_trial_is_recorded_and_retried():
    n = 30
    reference = collect("box", n, seed=SEED, workers=1, progress=False, config=SHORT)
    stop = threading.Event()
    killed = []

    def killer():
        import multiprocessing

        while not stop.is_set():
            workers = [p for p in multiprocessing.active_children() if p.pid]
            if len(workers) >= 2:
                time.sleep(0.3)
                os.kill(workers[0].pid, signal.SIGKILL)
                killed.append(workers[0].pid)
                return
            time.sleep(0.01)

    thread = threading.Thread(target=killer)
    thread.start()
    try:
        data = collect("box", n, seed=SEED, workers=2, progress=False, config=SHORT)
    finally:
        stop.set()
        thread.join()
    assert killed
    died = [f for f in data.failures if f["error"].startswith("WorkerDied")]
    assert len(died) == 1
    (f,) = died
    assert "SIGKILL" in f["error"] and f["retried"] and f["attempt"] == 1
    assert f["seed"] == trial_seeds(SEED, n)[f["index"]]
    # the retried trial and every other one are kept: the same as without the kill
    assert _same(data, reference)


def test_sharded_collect_in_process_equals_memory_and_refuses_a_foreign_folder(tmp_path):
    reference = collect("box", 12, seed=SEED, workers=1, progress=False, config=SHORT)
    out = tmp_path / "s"
    data = collect("box", 12, seed=SEED, workers=1, progress=False, config=SHORT, out=out,
                   shard_size=5)
    assert isinstance(data, pushrs.shards.ShardedDataset)
    assert len(_shards(out)) == 3
    assert _same(data, reference)
    assert data[-1].equal(data[len(data) - 1]) and len(data[2:5]) == 3
    again = collect("box", 12, seed=SEED, workers=1, progress=False, config=SHORT, out=out,
                    resume=True, shard_size=5)
    assert _same(again, data) and len(_shards(out)) == 3  # nothing left to do
    with pytest.raises(ValueError, match="already holds a collection"):
        collect("box", 12, seed=SEED, workers=1, progress=False, config=SHORT, out=out)
    with pytest.raises(ValueError, match="seed differs"):
        collect("box", 12, seed=SEED + 1, workers=1, progress=False, config=SHORT, out=out,
                resume=True)
    with pytest.raises(ValueError, match="resume"):
        collect("box", 1, seed=0, resume=True)
    one = tmp_path / "one.npz"
    data.save(one)  # a sharded dataset saves as one file
    assert _same(pushrs.Dataset.open(one), data)
    with pytest.raises(pushrs.errors.DatasetFormatError, match="without collection.json"):
        pushrs.Dataset.open(tmp_path)


def _as_in_a_terminal():
    """SIGINT as a terminal's foreground job has it. A job started in the background (`cmd &`
    in a script, as CI runners may start the tests) inherits SIGINT ignored, and Python then
    keeps ignoring it: the CLI would never see the test's Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_cli(out, trials=400):
    # PYTHONFAULTHANDLER: a SIGABRT makes the CLI print every thread's stack (_communicate).
    return subprocess.Popen(
        [sys.executable, "-m", "pushrs", "collect", "--shape", "box", "--trials", str(trials),
         "--out", str(out), "--workers", "2", "--shard-size", "3", "--no-progress",
         "--resume"],
        start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONFAULTHANDLER": "1"},
        # It only resets a signal disposition between fork and exec: no lock to deadlock on.
        preexec_fn=_as_in_a_terminal)  # noqa: PLW1509


def _communicate(proc, timeout=10):
    """``proc.communicate``; if the CLI has not ended within ``timeout`` s, the test fails with
    the stacks of its threads (SIGABRT under PYTHONFAULTHANDLER) instead of a bare timeout."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        below = _descendants(proc.pid)
        for pid in [proc.pid, *below]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGABRT)
        try:
            _, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            err = "(no stderr: the CLI did not end on SIGABRT either)"
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail(f"the CLI did not end within {timeout} s (processes below it: {sorted(below)});"
                    f" its stderr and its processes' stacks:\n{err}")


@pytest.mark.slow
def test_ctrl_c_stops_within_two_seconds_and_sigterm_kills_everything(tmp_path):
    out = tmp_path / "cli"
    # One Ctrl-C (SIGINT to the whole process group, as a terminal sends it).
    proc = _start_cli(out)
    _wait_for_shards(out, 1, proc)
    below = _descendants(proc.pid)
    assert len(below) >= 2  # the workers
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = _communicate(proc)
    took = time.monotonic() - t0
    assert proc.returncode == 130, err
    assert took < 2.0, took
    assert "interrupted" in err
    assert not _wait_gone(below)
    kept = pushrs.shards.open_sharded(out, partial=True)
    assert len(kept) >= 3 and not kept.complete
    # SIGTERM: everything ends at once, no orphans.
    proc = _start_cli(out)
    _wait_for_shards(out, len(_shards(out)) + 1, proc)
    below = _descendants(proc.pid)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _communicate(proc)
    assert proc.returncode in (-signal.SIGTERM, 128 + signal.SIGTERM)
    assert time.monotonic() - t0 < 2.0
    assert not _wait_gone(below)
    # Two Ctrl-Cs in a row: ends at once too.
    proc = _start_cli(out)
    _wait_for_shards(out, len(_shards(out)) + 1, proc)
    below = _descendants(proc.pid)
    os.killpg(proc.pid, signal.SIGINT)
    time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _communicate(proc)
    assert proc.returncode in (130, -signal.SIGINT)
    assert not _wait_gone(below)
    data = pushrs.shards.open_sharded(out, partial=True)  # every shard whole, nothing twice
    assert len(set(data.indices)) == len(data) and np.all(np.diff(data.indices) > 0)
    assert all(t.meta["seed"] == trial_seeds(0, 400)[i] for t, i in zip(data, data.indices))


def test_a_script_without_the_main_guard_gets_a_clear_error(tmp_path):
    script = tmp_path / "noguard.py"
    script.write_text("from pushrs.sim import TrialConfig, collect\n"
                      "collect('box', 4, seed=0, workers=2, progress=False, "
                      "config=TrialConfig(duration=0.5))\n")
    run = subprocess.run([sys.executable, str(script)], check=False, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode != 0
    assert "if __name__ ==" in run.stderr and "RuntimeError" in run.stderr
