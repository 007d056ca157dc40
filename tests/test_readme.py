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


def _generated_rows(flag: str) -> list[str]:
    script = README.parent / "results" / "paper" / "readme_tables.py"
    run = subprocess.run([sys.executable, str(script), flag], capture_output=True, text=True,
                         timeout=120, check=True)
    return [line for line in run.stdout.splitlines() if line.startswith("| ")]


def test_readme_tables_are_the_generators():
    """Every row of results/paper/readme_tables.py's README tables is in the README as printed."""
    rows = _generated_rows("--readme")
    assert len(rows) >= 12 + 2 + 4, "the generator lost a table"
    text = README.read_text()
    missing = [r for r in rows if r not in text]
    assert not missing, "README tables differ from the checked-in results; rerun " \
        "results/paper/readme_tables.py:\n" + "\n".join(missing[:10])


def test_results_page_tables_are_the_generators():
    rows = _generated_rows("--results")
    text = (README.parent / "docs" / "results.md").read_text()
    missing = [r for r in rows if r not in text]
    assert not missing, "docs/results.md's tables differ from the checked-in results:\n" + \
        "\n".join(missing[:10])
