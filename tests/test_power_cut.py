"""The power-cut benchmark's harness at a small size (``benchmarks/power_cut.py`` runs 10 000 cuts): no chair
bricked, no floor lowered, no record lost, doubled or refused; and the harness is not blind — a chair that
erases records before the dock committed them is caught."""

from __future__ import annotations

from benchmarks.power_cut import Chair, Telemetry, batches, run


def test_cuts_at_every_kind_of_flash_write_leave_nothing_wrong() -> None:
    counts = run(cuts=150, records=12, seed=3)
    assert counts.cuts == 150 and counts.ops_per_scenario > 20
    assert counts.bad == 0, counts.errors


class EraseFirst(Chair):
    """The wrong order: acknowledge (erase) a batch, then have the dock store it."""

    def upload(self) -> None:
        tel = Telemetry(self.flash, ram_records=16)
        for batch in batches(tel.unsent(), 5):
            tel.acknowledge(batch[-1]["seq"])
            self.store.store_telemetry("chair", self.docking, batch)


def test_the_harness_catches_a_chair_that_erases_before_the_dock_stored() -> None:
    counts = run(cuts=150, records=12, seed=3, chair_cls=EraseFirst)
    assert counts.rows_lost > 0
