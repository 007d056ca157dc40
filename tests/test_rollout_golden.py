"""Rollouts bit for bit as the fixture's code predicted them.

``tests/fixtures/rollouts-expected.npz`` holds the poses predicted from the learning trials of
``tests/fixtures/rollouts-learn.npz``, for several settings, one trial at a time and batched
(``tests/fixtures/make_rollouts.py`` makes both files; their git history records by which
code). Every speed-up and refactor of a step must leave them unchanged; the fixture was remade
only for changes of the search itself, which moved the rollouts by micrometres.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

import pushrs

HERE = os.path.dirname(os.path.abspath(__file__))
FIXTURES = os.path.join(HERE, "fixtures")

N_LEARN = 9
"""Learning trials of the fixture's 12; the other three give the test paths."""

STEPS = 60
"""Poses of each test path (59 steps)."""

BEFORE = {"bandwidth": "silverman", "max_samples": 1024, "representation": "gravity",
          "local_linear": None}
"""The fixture's first defaults that have changed since (the bandwidth rule, the cap, the
representation and the conditional): the fixture's settings spell them out."""

GRAVITY = {"representation": "gravity", "local_linear": None}
"""The representation and the conditional of every default below until "heading" and the local
linear conditional became the defaults."""

DE = {"search": "de", "popsize": 20, "max_generations": 15}

CONFIGS = {
    "least": ({**BEFORE, "contact_constraint": "least"}, 1),
    "de-least": ({**BEFORE, **DE, "contact_constraint": "least"}, 1),
    "rescore": ({**BEFORE, "contact_constraint": "rescore"}, 1),
    "de-rescore": ({**BEFORE, **DE, "contact_constraint": "rescore"}, 1),
    "global-rescore": ({**BEFORE, "method": "global"}, 1),
    "local-rescore": ({**BEFORE, "method": "local"}, 1),
    "no-penetration": ({**BEFORE, "contact_constraint": "off"}, 1),
    "paper-off": ({**BEFORE, "representation": "paper", "contact_constraint": "off"}, 1),
    # The learning trials five times over: N >= 4096, so the conditionals go through the index.
    "indexed-least": ({**BEFORE, "contact_constraint": "least"}, 5),
    # The defaults of lcv bandwidths and the rescoring contact constraint, with the cap of 1024.
    "lcv-rescore": ({"max_samples": 1024, **GRAVITY}, 1),
    # The defaults with the cap of 512, with few samples and through the index.
    "cap512": ({"max_samples": 512, **GRAVITY}, 1),
    "cap512-indexed": ({"max_samples": 512, **GRAVITY}, 5),
    # The defaults with today's cap of 256, with few samples and through the index.
    "cap256": (GRAVITY, 1),
    "cap256-indexed": (GRAVITY, 5),
}
"""Name -> (settings, how many times the learning trials are stored)."""


def load_learning():
    """The fixture's learning trials and the three test trials (cut to :data:`STEPS` poses)."""
    trials = list(pushrs.Dataset.load(os.path.join(FIXTURES, "rollouts-learn.npz")))
    return trials[:N_LEARN], trials[N_LEARN:]


def rollouts(name: str, learn, tests, backend: str = "core"):
    """``(single, batch)``: the (3, STEPS, 7) poses of the test paths rolled out one at a time
    (seed k for trial k) and in one ``predict_trajectories`` batch (seed 0), with ``backend``."""
    config, repeats = CONFIGS[name]
    model = pushrs.PushPredictor(**config).fit(learn)
    for _ in range(repeats - 1):
        model.add(learn)
    shape = tests[0].shape
    single = np.array([model.predict_trajectory(shape, t.object_pose[0], t.finger_pose[:STEPS],
                                                seed=k, backend=backend)
                       for k, t in enumerate(tests)])
    batch = model.predict_trajectories(shape, np.array([t.object_pose[0] for t in tests]),
                                       np.array([t.finger_pose[:STEPS] for t in tests]), seed=0,
                                       backend=backend)
    return single, batch


@pytest.fixture(scope="module")
def fixture_data():
    learn, tests = load_learning()
    with np.load(os.path.join(FIXTURES, "rollouts-expected.npz")) as f:
        expected = {k: f[k] for k in f.files}
    return learn, tests, expected


LCV_TOLERANCE = 2e-5
"""Largest pose difference from the fixture of a model whose bandwidths are fitted by likelihood
cross-validation (``bandwidth="lcv"``, the default), instead of bit for bit: the fit's float32
sums and matrix products round differently on other CPUs (NumPy's and the BLAS's SIMD paths), so
its bandwidths differ in the last digits and its rollouts by up to 5.2 micrometres (measured on
an AVX-512 AMD EPYC against the fixture, which was bit for bit where it was made).
Rules of thumb (``"silverman"``) are plain sums and stay bit for bit."""


def lcv_fitted(name: str) -> bool:
    """Whether the config ``name`` fits its bandwidths by cross-validation."""
    return CONFIGS[name][0].get("bandwidth", pushrs.PredictorConfig.bandwidth) == "lcv"


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_rollouts_bit_for_bit_as_before(fixture_data, name):
    """The Python step loop (``backend="python"``: the reference) gives the fixture's poses
    (to :data:`LCV_TOLERANCE` with cross-validated bandwidths)."""
    learn, tests, expected = fixture_data
    single, batch = rollouts(name, learn, tests, backend="python")
    moved = np.linalg.norm(single[:, -1, :3] - single[:, 0, :3], axis=1)
    assert np.max(moved) > 0.01, "the fixture's pushes should move the object"
    if lcv_fitted(name):
        assert np.abs(single - expected[f"{name}/single"]).max() < LCV_TOLERANCE, name
        assert np.abs(batch - expected[f"{name}/batch"]).max() < LCV_TOLERANCE, name
        return
    assert np.array_equal(single, expected[f"{name}/single"]), name
    assert np.array_equal(batch, expected[f"{name}/batch"]), name


CORE_TOLERANCE = 1e-8
"""Largest pose difference of the core's rollouts from the fixture: only their closest points
differ from the Python loop's, at rounding level (tests/test_core_rollout.py)."""


@pytest.mark.parametrize("name", sorted(n for n, (c, _) in CONFIGS.items()
                                        if c.get("contact_constraint", "rescore") == "rescore"
                                        and "method" not in c))
def test_core_rollouts_as_before_to_rounding(fixture_data, name):
    """The settings whose rollouts run whole in the core (``backend="core"``): the fixture's
    poses to rounding, one trial at a time and batched."""
    learn, tests, expected = fixture_data
    config, _ = CONFIGS[name]
    model = pushrs.PushPredictor(**config).fit(learn)
    assert model._core_pieces(tests[0].shape) is not None
    single, batch = rollouts(name, learn, tests)
    tol = LCV_TOLERANCE if lcv_fitted(name) else CORE_TOLERANCE
    assert np.abs(single - expected[f"{name}/single"]).max() < tol, name
    assert np.abs(batch - expected[f"{name}/batch"]).max() < tol, name


@pytest.mark.parametrize("method", ["static", "regression"])
def test_batched_rollouts_of_the_methods_without_a_product(fixture_data, method):
    """``predict_trajectories`` of ``static`` and ``regression`` (no product of experts to batch)
    equals their rollouts one trial at a time."""
    learn, tests, _ = fixture_data
    model = pushrs.PushPredictor(method=method).fit(learn)
    shape = tests[0].shape
    finger = np.array([t.finger_pose[:STEPS] for t in tests])
    start = np.array([t.object_pose[0] for t in tests])
    batch = model.predict_trajectories(shape, start, finger, seeds=[0, 1, 2], threads=2)
    assert batch.shape == (3, STEPS, 7)
    for k, t in enumerate(tests):
        single = model.predict_trajectory(shape, start[k], finger[k], seed=k)
        np.testing.assert_allclose(batch[k], single, atol=1e-12)
    if method == "static":
        assert np.array_equal(batch, np.repeat(start[:, None], STEPS, axis=1))
