"""The benchmark command runs and its Rust and NumPy/SciPy steps agree (no timing assertions)."""

import json
import subprocess
import sys


def test_bench_small_run_writes_consistent_json(tmp_path):
    out = tmp_path / "bench.json"
    run = subprocess.run(
        [sys.executable, "-m", "pushrs.bench", "--sizes", "400", "--queries", "2",
         "--no-rollout", "--uncapped-max", "0", "--json", str(out)],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert run.returncode == 0, run.stderr
    assert "numpy/scipy" in run.stdout and "mujoco" in run.stdout
    result = json.loads(out.read_text())
    (size,) = result["sizes"]
    assert size["n"] == 400
    rust, ref = size["rust_2t"], size["reference"]
    # Same seeds, same DE budget: the two implementations land on equally good motions.
    assert rust["n_selected"] == ref["n_selected"]
    assert abs(rust["t_err_mm"] - ref["t_err_mm"]) < 0.5 * max(rust["t_err_mm"], ref["t_err_mm"])
    assert rust["t_err_mm"] < 5.0
    # 1 and 2 threads give the same predictions.
    assert size["rust_1t"]["t_err_mm"] == rust["t_err_mm"]
    assert result["mujoco"]["mj_steps"] > 0
    one = result["mujoco_nstep"]
    assert one["nstep"] and one["mj_steps"] == result["mujoco"]["mj_steps"] and one["median_s"] > 0
    push = result["mujoco_push"]
    assert push["blocks_in_contact"] > 0 and push["median_s"] > 0
    # The Newton step and MuJoCo's 0.1 s timed in turn: 4 rounds of the queries.
    turn = size["newton_vs_mujoco"]
    assert turn["pairs"] == 4 * 2 and turn["step_median_s"] > 0 and turn["mujoco_median_s"] > 0
    assert turn["ratio_median"] > 0


def test_newton_targets_report_the_bar_and_each_mujoco_timing_beside_it(monkeypatch):
    from pushrs import bench

    monkeypatch.setattr(bench, "score_comparison", lambda a, b: (True, "scores"))
    monkeypatch.setattr(bench, "error_comparison", lambda a, b: (True, "errors"))
    res = {"mujoco": {"median_s": 1.5e-4}, "mujoco_nstep": {"median_s": 1.4e-4},
           "mujoco_push": {"median_s": 3e-4},
           "sizes": [{"n": 100_000, "newton_1t": {"median_s": 2e-4},
                      "rust_1t": {"median_s": 1e-3},
                      "newton_vs_mujoco": {"step_median_s": 1.9e-4, "mujoco_median_s": 2e-4,
                                           "ratio_median": 0.96, "pairs": 96}}]}
    bar, turn, one, push = bench.newton_target_lines(res)[:4]
    assert "0.200 ms vs MuJoCo 0.1 s 0.150 ms (target: at most): NOT met" in bar
    assert "in turn (96 pairs): 0.190 vs 0.200 ms, median ratio 0.96" in turn
    assert turn.endswith("(target: at most 1): met")
    assert "in one call 0.140 ms" in one and one.endswith("above")
    assert "pushing 0.300 ms" in push and push.endswith("below")
