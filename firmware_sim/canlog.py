"""``--can-log FILE``: record bus traffic with python-can's own writers, read it back with python-can or cantools.

The writer is chosen by the file's suffix through :func:`can.Logger`: ``.asc`` (Vector ASCII), ``.blf``
(Vector binary), ``.log`` (Linux candump ``-l`` format), ``.db`` (SQLite), and also ``.csv``, ``.trc`` (PCAN)
and ``.txt`` (python-can's printer). Every frame is written with its timestamp in seconds of bus time (virtual
or wall, whichever clock the kernel runs on).

Reading back: ``python -m can.player FILE`` replays any of them; :func:`read_log` gives python-can messages;
:func:`decode_log` decodes them with the DBC. cantools alone reads the candump ``.log`` (and ``.trc``) format:
``cantools decode firmware_sim/neurehab.dbc < FILE.log`` or :func:`cantools_decode_log`; it has no reader for
``.asc``/``.blf``/``.db``, which go through python-can's readers.

Determinism: in virtual time the same run writes the same frames at the same timestamps. A ``.log`` file is
then byte-identical between runs; python-can's ``.asc`` writer also puts the wall-clock date in its header
line (``date …``), so two ``.asc`` files differ in that line only.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import can
import cantools

from firmware_sim.errors import BusConfigError
from firmware_sim.frames import DBC_PATH, Frame, SignalValue, decode

__all__ = ["LOG_SUFFIXES", "check_log_path", "open_log", "read_log", "decode_log", "cantools_decode_log"]

#: Suffixes python-can writes and reads without optional extras.
LOG_SUFFIXES = (".asc", ".blf", ".log", ".db", ".csv", ".trc", ".txt")


def check_log_path(path: str | Path) -> Path:
    """``path`` as a Path if python-can can write its suffix, else :class:`BusConfigError` in one line."""
    p = Path(path)
    if p.suffix.lower() not in LOG_SUFFIXES:
        raise BusConfigError(f"--can-log {str(p)!r}: unknown log format {p.suffix or '(no suffix)'!r}; "
                             f"use one of {', '.join(LOG_SUFFIXES)}")
    if not p.parent.exists():
        raise BusConfigError(f"--can-log {str(p)!r}: directory {str(p.parent)!r} does not exist")
    return p


def open_log(path: str | Path) -> can.io.generic.MessageWriter:
    """A python-can writer for ``path`` (format by suffix); call ``on_message_received(msg)`` then ``stop()``."""
    p = check_log_path(path)
    if p.suffix.lower() == ".txt":
        return can.Printer(file=p)
    return can.Logger(p)


def read_log(path: str | Path) -> Iterator[can.Message]:
    """The messages of a log written by :func:`open_log` (python-can's reader for its suffix)."""
    p = Path(path)
    with can.LogReader(p) as reader:
        yield from reader


def decode_log(path: str | Path) -> Iterator[tuple[float, Frame, dict[str, SignalValue]]]:
    """(timestamp s, frame, signals) for each frame of the log that the DBC defines (others are skipped)."""
    for msg in read_log(path):
        try:
            frame, signals = decode(msg, check_range=False)
        except ValueError:
            continue
        yield msg.timestamp, frame, signals


def cantools_decode_log(path: str | Path) -> Iterator[tuple[float, str, dict[str, SignalValue]]]:
    """Decode a candump-format log (``.log``) with cantools alone: its log reader and the DBC.

    Yields (timestamp s, frame name, signals); frames the DBC does not define are skipped.
    """
    db = cantools.database.load_file(str(DBC_PATH))
    with open(path, encoding="utf-8") as fd:
        for entry in cantools.logreader.Parser(fd):
            try:
                message = db.get_message_by_frame_id(entry.frame_id)
            except KeyError:
                continue
            ts = entry.timestamp
            seconds = ts.timestamp() if hasattr(ts, "timestamp") else ts.total_seconds() if ts is not None else 0.0
            yield seconds, message.name, message.decode(entry.data, decode_choices=False)

