"""Progress of a fan-out on stderr: one line per finished job and, on a terminal only, a bar with done /
running / failed (a bar's redraws in a log or pipe are carriage returns, :mod:`dock.progress`).

"running" is what the executor can hold at once, capped by what is left: ``min(slots, total − finished)``
— Ray does not tell a driver cheaply which of its queued tasks have started, and with the grid's resources
declared the first ``slots`` queued tasks are the ones running.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TextIO

from tqdm import tqdm

from dock.progress import interactive


class Progress:
    """Counts and draws: ``finished(key, failed, error, log)`` once per job, ``close()`` at the end."""

    def __init__(self, total: int, slots: int, title: str = "jobs", enabled: bool = True, stream: TextIO | None = None) -> None:
        self.total, self.slots, self.title = total, max(1, slots), title
        self.done = self.failed = 0
        self.stream = stream or sys.stderr
        self.bar = None
        if enabled and total and interactive(self.stream):  # a log or pipe gets the per-job lines alone
            self.bar = tqdm(total=total, desc=title, unit="run", file=self.stream, dynamic_ncols=True, mininterval=0.5)
            self._postfix()

    @property
    def running(self) -> int:
        return min(self.slots, self.total - self.done - self.failed)

    def _postfix(self) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(f"done {self.done}, running {self.running}, failed {self.failed}")

    def _print(self, line: str) -> None:
        if self.bar is not None:
            self.bar.write(line, file=self.stream)
        else:
            print(line, file=self.stream, flush=True)

    def finished(self, key: str, failed: bool, error: str | None = None, log: Path | None = None, extra: str = "") -> None:
        if failed:
            self.failed += 1
        else:
            self.done += 1
        n = self.done + self.failed
        if failed:
            where = f" (log: {log})" if log is not None else ""
            self._print(f"[{n}/{self.total}] FAILED {key}: {error}{where}")
        else:
            self._print(f"[{n}/{self.total}] done {key}" + (f": {extra}" if extra else ""))
        if self.bar is not None:
            self.bar.update(1)
            self._postfix()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
