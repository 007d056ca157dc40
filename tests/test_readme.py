"""The README's Python example runs as printed (with fewer trials)."""

import re
import subprocess
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs(tmp_path):
    text = README.read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    assert blocks, "README has no Python example"
    code = blocks[0]
    assert len(code.strip().splitlines()) <= 16
    small = code.replace('collect("polyflap", 100,', 'collect("polyflap", 8,')
    small = small.replace('collect("polyflap-skewed-30", 5,', 'collect("polyflap-skewed-30", 1,')
    assert small != code, "the example's sizes changed: update this test"
    run = subprocess.run([sys.executable, "-c", small], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600, check=False)
    assert run.returncode == 0, run.stderr
    assert re.search(r"E = \d+\.\d\d cm, outcome (none|slide|tilt|topple)", run.stdout)
    assert (tmp_path / "polyflap-model.npz").exists()
