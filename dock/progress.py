"""Progress of long work on stderr, fit for wherever stderr goes.

A terminal gets a tqdm bar, redrawn in place. A file or a pipe (``2> log``, CI, a cluster's job log) gets no
carriage returns and no redraws — thousands of them make a log unreadable — but whole lines:

* :class:`Stages`: one line per stage of a command (``neurehab export: [2/4] calibrating int8 … (after 0.4 s)``),
  wherever stderr goes;
* :func:`progress_bar`: a counted loop (training steps, sweep rows). On a TTY the tqdm bar; elsewhere a
  :class:`LineBar` with the part of tqdm's interface the project uses, which writes one line each time
  another :data:`LINE_EVERY_PCT` % of a known total is done, and one line per stage (``set_description``),
  and nothing per step.

The elapsed times in the lines come from an injected clock (``time.monotonic`` by default); nothing here
sleeps or decides anything from the time.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

from tqdm import tqdm

#: a :class:`LineBar` with a known total writes a line each time another this many percent is done
LINE_EVERY_PCT = 10


def interactive(stream: TextIO) -> bool:
    """``stream`` is a terminal (a bar redrawn in place reads well there and nowhere else)."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except (ValueError, OSError):  # a closed stream
        return False


class LineBar:
    """tqdm's interface as the project uses it (``update``, ``set_description``, ``set_postfix``,
    ``set_postfix_str``, ``refresh``, ``write``, ``close``; ``n`` and ``total``, which a caller may set once
    it knows it), written as whole lines (module docstring)."""

    def __init__(self, total: int | None = None, initial: int = 0, desc: str = "", unit: str = "step",
                 stream: TextIO | None = None, every_pct: int = LINE_EVERY_PCT,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.total, self.n, self.desc, self.unit = total, initial, desc, unit
        self.stream = stream if stream is not None else sys.stderr
        self.every_pct = max(1, int(every_pct))
        self.postfix = ""
        self._clock = clock
        self._t0 = clock()
        self._last_pct = self._pct()
        self._closed = False

    def _pct(self) -> int:
        if not self.total:
            return 0
        return int(100 * min(self.n, self.total) / self.total) // self.every_pct * self.every_pct

    def _line(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def _count(self) -> str:
        of = f"/{self.total}" if self.total else ""
        pct = f" ({100 * min(self.n, self.total) / self.total:.0f} %)" if self.total else ""
        tail = f", {self.postfix}" if self.postfix else ""
        return f"{self.n}{of} {self.unit}s{pct} after {self._clock() - self._t0:.1f} s{tail}"

    def update(self, n: int = 1) -> None:
        self.n += n
        pct = self._pct()
        if pct > self._last_pct:
            self._last_pct = pct
            self._line(f"{self.desc + ': ' if self.desc else ''}{self._count()}")

    def set_description(self, text: str) -> None:
        """A new stage: one line naming it."""
        if text != self.desc:
            self.desc = text
            self._line(f"{text} (at {self._count()})")

    def set_postfix(self, **values: Any) -> None:
        self.postfix = ", ".join(f"{k} {v}" for k, v in values.items())

    def set_postfix_str(self, text: str) -> None:
        self.postfix = text

    def refresh(self) -> None:
        self._last_pct = max(self._last_pct, self._pct())  # a total set late does not replay the lines it passed

    def write(self, text: str, file: TextIO | None = None) -> None:
        print(text, file=file if file is not None else self.stream, flush=True)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if not self.total or self._pct() < 100:
                self._line(f"{self.desc + ': ' if self.desc else ''}{self._count()}")


def progress_bar(total: int | None = None, *, desc: str = "", unit: str = "step", initial: int = 0,
                 stream: TextIO | None = None, mininterval: float = 0.1) -> Any:
    """A tqdm bar on a terminal, else a :class:`LineBar` (module docstring)."""
    out = stream if stream is not None else sys.stderr
    if interactive(out):
        return tqdm(total=total, desc=desc or None, initial=initial, unit=unit, file=out, dynamic_ncols=True,
                    mininterval=mininterval)
    return LineBar(total=total, initial=initial, desc=desc, unit=unit, stream=out)


class Stages:
    """One line per stage of a long command on ``stream`` (stderr): ``PROG: [i/n] WHAT (after S s)``.

    ``enabled=False`` writes nothing (``--quiet``, or a library call); ``total`` numbers the stages when known."""

    def __init__(self, prog: str, total: int | None = None, stream: TextIO | None = None, enabled: bool = True,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.prog, self.total, self.enabled = prog, total, enabled
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self._clock = clock
        self._t0 = clock()

    def __call__(self, what: str) -> None:
        self.stage(what)

    def stage(self, what: str) -> None:
        self.done += 1
        if not self.enabled:
            return
        where = f"[{self.done}/{self.total}] " if self.total else ""
        print(f"{self.prog}: {where}{what} (after {self._clock() - self._t0:.1f} s)", file=self.stream, flush=True)
