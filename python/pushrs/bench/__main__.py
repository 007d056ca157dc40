"""``python -m pushrs.bench``: the benchmark's command line (see :mod:`pushrs.bench`)."""

import sys

from pushrs.bench import main

sys.exit(main())
