"""The model package's layers: each module imports only the modules below it, and none reaches
back up to the package face (``import pushrs``) or to the modules built on the model."""

from __future__ import annotations

import ast
import os

import pytest

PACKAGE = os.path.join(os.path.dirname(__file__), "..", "python", "pushrs")
MODEL = os.path.join(PACKAGE, "model")

LAYERS = ["config", "bandwidth", "state", "contact", "legacy", "format", "step", "rollout",
          "sample", "physics", "predictor", "__init__"]
"""Bottom first."""

ABOVE = ("pushrs.predictor", "pushrs.baselines", "pushrs.experiments", "pushrs.plan",
         "pushrs.cli", "pushrs.distributed")


def _is_module(name: str) -> bool:
    """Whether ``pushrs.<name>`` is a module or subpackage (not a name of the package face)."""
    path = os.path.join(PACKAGE, name)
    return os.path.isdir(path) or any(os.path.exists(path + ext) for ext in (".py", ".pyi"))


def imports(name: str) -> set[str]:
    """The modules ``pushrs.model.<name>`` imports (``"pushrs"`` for the package face)."""
    with open(os.path.join(MODEL, f"{name}.py")) as f:
        tree = ast.parse(f.read())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module == "pushrs":
            out |= {f"pushrs.{a.name}" if _is_module(a.name) else "pushrs" for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return out


def test_every_module_of_the_package_has_a_layer():
    found = {f[:-3] for f in os.listdir(MODEL) if f.endswith(".py")}
    assert found == set(LAYERS)


@pytest.mark.parametrize("name", LAYERS)
def test_a_module_imports_only_layers_below_it(name):
    got = imports(name)
    assert "pushrs" not in got, f"{name} imports the package face"
    assert not [m for m in got if m.startswith(ABOVE)], name
    for m in got:
        if m.startswith("pushrs.model."):
            below = m.split(".")[2]
            if below in LAYERS:
                assert LAYERS.index(below) < LAYERS.index(name), f"{name} imports {below}"
