#!/usr/bin/env python
"""Run every tutorial notebook headless with its tiny configuration into notebooks/build/.

    python notebooks/run_all.py                 # all notebooks, tiny configs (about a minute each)
    python notebooks/run_all.py 00 05           # only those whose names start with 00 or 05
    python notebooks/run_all.py --prepare-only  # inject the parameters without executing
    python notebooks/run_all.py --full          # the real experiments (the notebooks' defaults)

A key in notebooks/configs/tiny/<notebook>.yaml that the notebook's `parameters` cell does not
define is an error (exit 2). See metareg/notebooks.py.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's metareg, uninstalled too

from metareg.notebooks import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
