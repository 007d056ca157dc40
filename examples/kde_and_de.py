"""The low-level API on data that has nothing to do with pushing.

- `pushrs.KernelDensity`: a kernel density over joint samples, and its conditional p(z | y);
- `pushrs.differential_evolution`: a global optimiser for a black-box function;
- `pushrs.ProductOfExperts`: combine conditionals of several densities over a 6-D quantity and
  find the most probable value with differential evolution.

Run: ``python examples/kde_and_de.py`` (a few seconds).
"""

import numpy as np

import pushrs

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def kernel_density() -> None:
    # Noisy samples of y = sin(x): the conditional p(y | x = 1) peaks near sin(1).
    rng = np.random.default_rng(0)
    x = rng.uniform(-3, 3, 4000)
    y = np.sin(x) + rng.normal(scale=0.05, size=x.size)
    # Silverman's rule would smooth x over ~0.4 (it assumes one Gaussian blob): give the kernel
    # widths (standard deviations per column) instead.
    kde = pushrs.KernelDensity(np.column_stack([x, y]), bandwidth=[0.05, 0.05])
    # Condition on column 0 = 1.0, using samples within a squared Mahalanobis distance of 4.
    cond = kde.conditional([1.0], [0], d_max=4.0)
    print(f"KDE: p(y | x=1) from {cond.n_samples} weighted samples, mean {cond.mean()[0]:.3f} "
          f"(sin 1 = {np.sin(1):.3f}); bandwidth {np.round(kde.bandwidth, 3).tolist()}")
    grid = np.linspace(-1.5, 1.5, 301)[:, None]
    best = grid[np.argmax(cond.log_density(grid)), 0]
    print(f"     its mode is at y = {best:.3f}; 3 draws: "
          f"{np.round(cond.sample(3, seed=1)[:, 0], 3).tolist()}")
    assert abs(cond.mean()[0] - np.sin(1)) < 0.05


def optimiser() -> None:
    # The Rosenbrock function: a curved valley, minimum 0 at (1, 1, 1, 1).
    def rosenbrock(v: np.ndarray) -> float:
        return float(np.sum(100 * (v[1:] - v[:-1] ** 2) ** 2 + (1 - v[:-1]) ** 2))

    res = pushrs.differential_evolution(rosenbrock, [(-5, 5)] * 4, popsize=40,
                                        max_generations=2000, tol=1e-10, seed=0)
    print(f"DE:  Rosenbrock minimum at {np.round(res.x, 3).tolist()}, f = {res.fun:.2e} "
          f"after {res.nfev} evaluations")
    assert np.allclose(res.x, 1.0, atol=0.05)


def product_of_experts() -> None:
    # Two sensors each give a 6-D displacement [translation, rotation vector] that is ambiguous:
    # A sees "forward" or "left", B sees "forward" or "turned". Only "forward" satisfies both, and
    # that is what the product of their conditionals picks.
    rng = np.random.default_rng(2)
    forward = np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    left = np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0])
    turned = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
    noise = np.array([0.003] * 3 + [0.02] * 3)

    def expert_samples(modes, n=2000):
        reading = rng.normal(size=(n, 1))                      # what the sensor conditions on
        pick = rng.integers(len(modes), size=n)
        z = np.array(modes)[pick] + noise * rng.normal(size=(n, 6))
        return np.hstack([reading, z])

    a = pushrs.KernelDensity(expert_samples([forward, left]))
    b = pushrs.KernelDensity(expert_samples([forward, turned]))
    poe = pushrs.ProductOfExperts([a, b], [[0], [0]])           # each conditions on its column 0
    step = poe.condition([np.array([0.0]), np.array([0.0])], np.array([IDENTITY, IDENTITY]))
    pred = step.search(pushrs.Newton(), seed=0)             # the multi-start Newton search
    print(f"PoE: most probable displacement {np.round(pred.motion, 3).tolist()} "
          f"(log score {pred.log_score:.1f}, {pred.nfev} evaluations)")
    assert np.linalg.norm((pred.motion - forward) / noise) < 5


def main() -> None:
    kernel_density()
    optimiser()
    product_of_experts()


if __name__ == "__main__":
    main()
