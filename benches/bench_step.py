"""Python benchmark entry point (off by default in the test suite): ``python benches/bench_step.py``.

Same as ``python -m pushrs.bench``; see docs/benchmarks.md for the measured table.
"""

import sys

from pushrs.bench import main

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
