"""``neurehab report --from PATH... --out DIR [--budget FILE.yaml]``: the timing, spike-budget and behaviour
report of what the other commands wrote (see :mod:`dock.report`); ``neurehab report --db DB (--patient ID |
--device ID) --out DIR``: a patient's (or a device's) progress across their sessions
(:mod:`dock.report.patients`: ``progress.md``, ``progress.html``, ``progress.json``).

Exit codes: 0 written (and, with ``--budget``, every measured figure within it); 1 written, but a figure is
over the budget (the over-budget table is printed and is the report's first section); 2 a usage error (a PATH
that is no input, a bad budget file, an unwritable DIR): one line on stderr naming it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dock.cli_args import device_id, patient_id
from dock.progress import Stages
from dock.report.budget_check import shown, shown_unit
from dock.report.figures import FiguresUnavailable
from dock.report.patients import STAGES as PROGRESS_STAGES, NoSessions, write_progress
from dock.report.report import STAGES as REPORT_STAGES, write_report
from dock.report.sources import ACCEPTED, SourceError
from dock.spttq.budget import BudgetError
from dock.station.store import Store, StoreError


def _patient(text: str) -> str:
    return patient_id(text, "--patient")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="neurehab report", description="Write the timing, spike-budget and behaviour report "
                                "(report.md, a self-contained report.html, report.json and the PNGs) of the given inputs.")
    p.add_argument("--from", dest="sources", type=Path, nargs="+", default=None, metavar="PATH",
                   help=f"inputs, each detected by its contents: {ACCEPTED}")
    p.add_argument("--db", default=None, metavar="FILE|URL",
                   help="the dock's store (SQLite file or postgresql:// URL): report a patient's or a device's progress "
                        "across sessions instead (with --patient and / or --device)")
    p.add_argument("--patient", type=_patient, default=None, metavar="ID", help="with --db: this patient's progress")
    p.add_argument("--device", type=device_id, default=None, metavar="ID", help="with --db: this device's sessions")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write the report into (created)")
    p.add_argument("--budget", type=Path, default=None, metavar="FILE.yaml",
                   help="budget file (dock.spttq.budget's format, as for 'neurehab optimize --budget'): exit 1 if over it")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr (one per stage)")
    return p


def main(argv: list[str]) -> int:
    """Entry point of ``neurehab report``."""
    prog = "neurehab report"
    parser = _parser()
    ns = parser.parse_args(argv)
    if (ns.sources is None) == (ns.db is None):
        parser.error("give either --from PATH... (a report of those inputs) or --db DB with --patient / --device "
                     "(a progress report)")
    if ns.db is not None:
        if ns.budget is not None:
            parser.error("--budget checks a report of --from inputs, not a progress report")
        if ns.patient is None and ns.device is None:
            parser.error("--db needs --patient ID or --device ID (whose progress to report)")
        return _progress(prog, ns)
    if ns.patient is not None or ns.device is not None:
        parser.error("--patient and --device go with --db (the dock's store)")
    result = _written(prog, ns.out, lambda: write_report(ns.sources, ns.out, ns.budget, on_stage=Stages(
        prog, REPORT_STAGES, enabled=not ns.quiet)), (SourceError, BudgetError, FiguresUnavailable))
    if result is None:
        return 2
    for a in result.absent:
        print(f"  absent: {a}")
    if result.budget is not None:
        if result.findings:
            print(f"over budget {result.budget.path or result.budget.source}:")
            w = max(len(f.source) for f in result.findings)
            print(f"  {'input':<{w}}  {'figure':<30} {'measured':>10} {'budget':>10}")
            for f in result.findings:
                print(f"  {f.source:<{w}}  {f.figure:<30} {shown(f.metric, f.measured):>10} "
                      f"{shown(f.metric, f.limit):>10} {shown_unit(f.metric)}")
        else:
            print(f"within budget {result.budget.path or result.budget.source}")
        for m, s in result.unchecked:
            print(f"  not checked (no input measures it): {m.value} ({s.value})")
    return result.exit_code


def _progress(prog: str, ns: argparse.Namespace) -> int:
    def write() -> Any:
        with Store(ns.db, create=False) as store:
            return write_progress(store, ns.out, patient=ns.patient, device=ns.device,
                                  on_stage=Stages(prog, PROGRESS_STAGES, enabled=not ns.quiet))

    return 2 if _written(prog, ns.out, write, (NoSessions, StoreError, FiguresUnavailable)) is None else 0


def _written(prog: str, out: Path, write: Callable[[], Any], refusals: tuple[type[Exception], ...]) -> Any | None:
    """Run ``write`` (a report or a progress report into ``out``) and print its verdict and files; None when it
    was refused (one line on stderr: one of ``refusals``, or ``out`` not writable)."""
    try:
        result = write()
    except refusals as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return None
    except OSError as exc:
        print(f"{prog}: error: cannot write --out {str(out)!r}: {exc.strerror or exc}", file=sys.stderr)
        return None
    print(result.verdict)
    print(f"wrote {result.markdown}, {result.html} ({len(result.figures)} figures) and {result.json}")
    return result


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:]))
