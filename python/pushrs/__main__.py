"""``python -m pushrs`` runs the command line."""

import sys

from pushrs.cli import main

sys.exit(main())
