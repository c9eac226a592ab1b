"""Fixed-seed wheelchair sessions give the same bytes as before the per-event path was optimised.

The reference (``tests/data/reference/reference.json``) was recorded on the unchanged code by
``python -m tests.reference_outputs --write``: SHA-256 of the CAN logs (python-can's candump ``.log`` and Vector
``.asc`` writers), the telemetry JSONL and the summary of a KENV session (shipped image) and a DENV one (clinic
image, resistance patient), with and without a log writer, and the safety chain's reaction per trigger.
"""

from __future__ import annotations

import json

import pytest

from tests.reference_outputs import REFERENCE, SESSIONS, digest, reactions, record

REF = json.loads(REFERENCE.read_text())


@pytest.mark.parametrize("session", sorted(SESSIONS))
def test_session_bytes_match_the_reference(session: str) -> None:
    got = digest(record(session))
    want = REF["sessions"][session]
    assert sorted(got) == sorted(want)
    changed = {name: (got[name]["bytes"], want[name]["bytes"]) for name in want if got[name] != want[name]}
    assert not changed, f"{session}: artifacts differ from the reference (bytes now, before): {changed}"


def test_reaction_times_match_the_reference() -> None:
    got = reactions()
    changed = {name: (got[name], row) for name, row in REF["reactions"].items() if got[name] != row}
    assert not changed, f"reaction times differ from the reference (now, before): {changed}"


def test_the_artifacts_are_not_empty() -> None:
    # a reference of empty files would pass for any code: every log and telemetry file holds the session
    for session, rows in REF["sessions"].items():
        for name, row in rows.items():
            assert row["bytes"] > 1000, (session, name)
    assert all(r["pulses_after_trip"] == 0 for r in REF["reactions"].values())
