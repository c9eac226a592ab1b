"""``neurehab report --from PATH... --out DIR [--budget FILE.yaml]``: the timing, spike-budget and behaviour
report of what the other commands wrote (see :mod:`dock.report`).

Exit codes: 0 written (and, with ``--budget``, every measured figure within it); 1 written, but a figure is
over the budget (the over-budget table is printed and is the report's first section); 2 a usage error (a PATH
that is no input, a bad budget file, an unwritable DIR): one line on stderr naming it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dock.report.sources import ACCEPTED


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="neurehab report", description="Write the timing, spike-budget and behaviour report "
                                "(report.md, a self-contained report.html, report.json and the PNGs) of the given inputs.")
    p.add_argument("--from", dest="sources", type=Path, nargs="+", required=True, metavar="PATH",
                   help=f"inputs, each detected by its contents: {ACCEPTED}")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write the report into (created)")
    p.add_argument("--budget", type=Path, default=None, metavar="FILE.yaml",
                   help="budget file (dock.spttq.budget's format, as for 'neurehab optimize --budget'): exit 1 if over it")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr (one per stage)")
    return p


def main(argv: list[str]) -> int:
    """Entry point of ``neurehab report``."""
    from dock.spttq.budget import BudgetError
    from dock.report.budget_check import shown, shown_unit
    from dock.report.figures import FiguresUnavailable
    from dock.progress import Stages
    from dock.report.report import STAGES, write_report
    from dock.report.sources import SourceError

    prog = "neurehab report"
    ns = _parser().parse_args(argv)
    try:
        result = write_report(ns.sources, ns.out, ns.budget, on_stage=Stages(prog, STAGES, enabled=not ns.quiet))
    except (SourceError, BudgetError, FiguresUnavailable) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{prog}: error: cannot write --out {str(ns.out)!r}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(result.verdict)
    print(f"wrote {result.markdown}, {result.html} ({len(result.figures)} figures) and {result.json}")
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


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:]))
