"""Ray vs the local process pool: collection throughput (trials/s) on the same CPUs.

    python benches/ray_throughput.py [--cpus 2] [--trials 60] [--repeats 3]

Starts one local Ray with --cpus CPUs (its start is not timed: on a cluster it is already up),
then alternates `collect(..., backend="local", workers=cpus)` and `collect(..., backend="ray")`
on the same seeds, --repeats times each, and prints the median trials/s of each and their ratio
(the issue asks for Ray >= 80% of the pool). Each timed call includes everything a user waits
for: the pool's process start, Ray's task submission, result transfer. The datasets are checked
to be identical. Medians, because the machine may be shared.

Ray renices its workers by 15 by default (`RAY_worker_niceness`), which on a busy machine gives
them a fraction of the CPU the pool's workers get; the benchmark sets it to 0 (unless already set)
so that both backends compete on equal terms.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from pushrs.sim import collect


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cpus", type=int, default=2)
    p.add_argument("--trials", type=int, default=60)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--shape", default="polyflap")
    args = p.parse_args(argv)
    import os

    os.environ.setdefault("RAY_worker_niceness", "0")
    import ray

    ray.init(num_cpus=args.cpus, include_dashboard=False, log_to_driver=False,
             configure_logging=False)
    rates: dict[str, list[float]] = {"local": [], "ray": []}
    reference = None
    for r in range(args.repeats):
        for backend in ("local", "ray"):
            start = time.perf_counter()
            data = collect(args.shape, args.trials, seed=r, progress=False, backend=backend,
                           workers=args.cpus)
            took = time.perf_counter() - start
            rates[backend].append(args.trials / took)
            if backend == "local":
                reference = data
            elif not all(a.equal(b) for a, b in zip(data, reference)) or len(data) != len(
                    reference):
                print("ray and local datasets differ", file=sys.stderr)
                return 1
            print(f"repeat {r} {backend:5s}: {args.trials / took:6.2f} trials/s ({took:.1f} s)",
                  flush=True)
    ray.shutdown()
    local, remote = statistics.median(rates["local"]), statistics.median(rates["ray"])
    print(f"median over {args.repeats}: local pool {local:.2f} trials/s, ray {remote:.2f} "
          f"trials/s, ray/local = {remote / local:.0%} ({args.cpus} CPUs, {args.trials} trials "
          f"of {args.shape})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
