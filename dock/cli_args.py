"""Argument types and arguments the dock's commands share, in a module no command owns (command modules are
leaves: the library and the other commands import these, never a command module)."""

from __future__ import annotations

import argparse

from rehab_link.messages import DEVICE_ID
from rehab_link.records import RecordError, check_patient_id

#: the longest time argument a dock command takes (a day): beyond it a timeout is a typo, not a choice
MAX_SECONDS = 86400.0


def positive_int(text: str) -> int:
    """argparse type: an integer ≥ 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def seconds(text: str) -> float:
    """argparse type: a number of seconds in (0, :data:`MAX_SECONDS`)."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0 < x < MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"{text!r} must be a number of seconds in (0, {MAX_SECONDS:.0f})")
    return x


def device_id(text: str) -> str:
    """argparse type: a device id as the link spells it (:data:`rehab_link.messages.DEVICE_ID`)."""
    if not DEVICE_ID.match(text):
        raise argparse.ArgumentTypeError(f"{text!r} is not a device id (1-64 of A-Z a-z 0-9 _ . -)")
    return text


def patient_id(text: str, where: str = "patient id") -> str:
    """argparse type: a pseudonymous patient id (:func:`rehab_link.records.check_patient_id`; ``where`` names it
    in the error, e.g. ``"--patient"``)."""
    try:
        return check_patient_id(text, where)
    except RecordError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def db_arg(ap: argparse.ArgumentParser) -> None:
    """Add ``--db FILE|URL`` (required): the dock's store."""
    # str, not Path: a PostgreSQL URL's "//" must survive
    ap.add_argument("--db", required=True, metavar="FILE|URL",
                    help="the dock's database: an SQLite file, or postgresql://USER@HOST:PORT/DB (needs psycopg)")
