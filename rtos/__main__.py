"""``python -m rtos demo``: the kernel's own sample task set (see :mod:`rtos.cli`)."""

from __future__ import annotations

import sys

from rtos.cli import main

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
