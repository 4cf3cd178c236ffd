"""The mutation check's entry point: ``python tools/mutation_check.py [--check | --list |
--only ID ...]``. The runner is ``tools/mutation/run.py``, the catalogue
``tools/mutation/catalogue.toml``; the workflow is in ``tools/README.md``."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mutation.run import main

if __name__ == "__main__":
    raise SystemExit(main())
