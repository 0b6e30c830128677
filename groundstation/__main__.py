"""``python -m groundstation`` = the ``groundstation`` command."""

from __future__ import annotations

import sys

from groundstation.cli.main import main

if __name__ == "__main__":  # not when multiprocessing's spawn imports it
    sys.exit(main())
