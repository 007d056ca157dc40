"""Every script in examples/ runs end to end and prints what it promises."""

import os
import subprocess
import sys

import pytest

EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")


@pytest.mark.parametrize("name,expect", [
    ("kde_and_de.py", ["KDE:", "DE:", "PoE:"]),
    ("own_trials.py", ["held-out push", "predicted with E ="]),
    ("learn_and_predict.py", ["learned 2000 samples", "mean E over 4 trials"]),
    ("plan_push.py", ["learned 1000 samples", "push 1: angle", "after 2 pushes"]),
])
def test_example_runs(name, expect, tmp_path):
    proc = subprocess.run([sys.executable, os.path.join(EXAMPLES, name)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    for text in expect:
        assert text in proc.stdout


def test_every_example_is_tested():
    names = sorted(f for f in os.listdir(EXAMPLES) if f.endswith(".py"))
    assert names == ["kde_and_de.py", "learn_and_predict.py", "own_trials.py",
                     "plan_push.py"]
