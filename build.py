#!/usr/bin/env python3
"""Regenerate the controllers of every registered model into generated/.

    python build.py            # build what is missing or stale, reuse the rest
    python build.py --check    # exit 1 when a build is missing or stale
"""

import sys

from cogsym.buildtool import main

if __name__ == "__main__":
    sys.exit(main())
