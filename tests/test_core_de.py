"""pushrs.differential_evolution with Python callables."""

import numpy as np
import pytest

from pushrs import PushrsError, differential_evolution


def rosenbrock(x):
    return float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2))


def test_sphere_and_rosenbrock():
    r = differential_evolution(lambda x: float(np.sum((x - 0.3) ** 2)), [[-1, 1]] * 3,
                               popsize=30, max_generations=500, tol=1e-12, seed=1)
    np.testing.assert_allclose(r.x, 0.3, atol=1e-5)
    assert r.fun < 1e-9 and r.converged
    assert r.nfev == 30 * (r.nit + 1)
    r = differential_evolution(rosenbrock, [[-2, 2]] * 3, popsize=40, max_generations=2000,
                               tol=1e-14, seed=2, strategy="best1bin", recombination=0.9)
    np.testing.assert_allclose(r.x, 1.0, atol=1e-4)


def test_deterministic_and_init():
    f = lambda x: float(np.sum(x**2 - 10 * np.cos(2 * np.pi * x)))
    a = differential_evolution(f, [[-5, 5]] * 2, popsize=20, max_generations=30, seed=7)
    b = differential_evolution(f, [[-5, 5]] * 2, popsize=20, max_generations=30, seed=7)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.fun == b.fun and a.nfev == b.nfev == 20 * 31
    c = differential_evolution(f, [[-5, 5]] * 2, popsize=20, max_generations=30, seed=8)
    assert not np.array_equal(a.x, c.x)
    # An initial point at the optimum (clipped in from outside is not needed) is kept.
    r = differential_evolution(f, [[-5, 5]] * 2, popsize=10, max_generations=0,
                               init=[[0.0, 0.0], [9.0, 9.0]])
    assert r.fun == -20.0 and r.nfev == 10
    np.testing.assert_array_equal(r.x, [0.0, 0.0])
    r = differential_evolution(lambda x: -float(x[0]), [[-5, 5]], popsize=5, max_generations=0,
                               init=[[9.0]], mutation=0.8)
    assert r.x[0] == 5.0  # clipped to the bound


def test_callable_errors_propagate():
    def boom(x):
        raise RuntimeError("nope")

    with pytest.raises(RuntimeError, match="nope"):
        differential_evolution(boom, [[0, 1]], popsize=5)
    with pytest.raises(TypeError):
        differential_evolution(lambda x: "a", [[0, 1]], popsize=5)
    assert issubclass(PushrsError, Exception)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"bounds": [[1.0, 0.0]]}, "bounds: expected low <= high"),
        ({"bounds": [[0.0, np.nan]]}, "bounds: expected finite"),
        ({"bounds": [0.0, 1.0]}, r"bounds: expected shape \(N, 2\)"),
        ({"bounds": np.zeros((0, 2))}, "bounds: expected shape"),
        ({"popsize": 3}, "popsize: strategy rand1bin needs at least 4"),
        ({"popsize": 4, "strategy": "rand2bin"}, "popsize: strategy rand2bin needs at least 6"),
        ({"strategy": "rand9"}, "strategy"),
        ({"init": np.zeros((2, 3))}, r"init: expected shape \(N, 1\)"),
        ({"init": np.zeros((50, 1)), "popsize": 10}, "init: expected at most popsize"),
        ({"mutation": (1.0, 0.5)}, "mutation"),
        ({"mutation": "x"}, "mutation"),
        ({"recombination": 1.5}, "recombination"),
        ({"tol": -1.0}, "tol"),
        ({"func": 3}, "func: expected a callable"),
    ],
)
def test_bad_inputs(kwargs, match):
    args = {"func": lambda x: float(x[0] ** 2), "bounds": [[0.0, 1.0]]}
    args.update(kwargs)
    func = args.pop("func")
    bounds = args.pop("bounds")
    with pytest.raises(ValueError, match=match):
        differential_evolution(func, bounds, **args)
