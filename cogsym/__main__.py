"""``python -m cogsym``: the same command line as ``cogsym``."""

import sys

from cogsym.cli import main

sys.exit(main())
