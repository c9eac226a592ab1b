"""Cuts at random byte offsets of dockings (uploads and flashes) leave nothing lost, duplicated or unverified.

The same harness as ``benchmarks/link_reliability.py`` (which runs ≥ 1000 cuts and writes the counts to
``benchmarks/results/link_reliability.json``), here with fixed seeds and ≥ 200 cuts.
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

from benchmarks.link_reliability import run


def test_random_cuts_lose_and_duplicate_nothing_and_never_activate_an_unverified_image(tmp_path: Path, caplog) -> None:
    caplog.set_level(logging.ERROR, "neurehab.dock")  # each cut is an expected "peer closed" warning
    counts = asyncio.run(asyncio.wait_for(run(trials=80, cuts=4, seed=7, workdir=tmp_path, records=(10, 60)), 300))
    assert counts.cuts >= 200, counts
    # Cuts landed in every part of a docking, and interrupted image uploads were resumed.
    assert {"handshake", "status and telemetry", "image transfer"} <= set(counts.cuts_by_phase), counts.cuts_by_phase
    assert counts.resumed_uploads > 0
    assert counts.telemetry_records > 1000 and counts.dockings_completed >= counts.trials
    assert (counts.rows_lost, counts.rows_duplicated, counts.rows_mismatched) == (0, 0, 0), counts.errors
    assert (counts.unverified_active, counts.stops_not_by_design, counts.previous_actor_replaced) == (0, 0, 0), counts.errors
    assert counts.final_state_wrong == 0, counts.errors
