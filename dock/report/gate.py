"""The flash gate: whether a report folder lets an image be queued (``neurehab dock flash --report DIR``).

A report written with ``--budget`` records its verdict in ``DIR/report.json`` (:mod:`dock.report.report`). An
image may be queued when that verdict passed and, if the report measured wheelchair sessions, the image is
one of the images those sessions ran (a report about another image says nothing about this one).
:func:`refusal` returns why not (the flash exits 1 unless forced); :class:`GateError` is a report folder that
cannot be used as a gate at all (no report.json, or written without a budget): a usage error.
"""

from __future__ import annotations

import json
from pathlib import Path

from dock.report.report import REPORT_JSON


class GateError(ValueError):
    """``--report DIR`` is not a report written with ``--budget`` (one line naming it)."""


def refusal(report_dir: Path, image_sha256: str) -> str | None:
    """Why the report at ``report_dir`` refuses the image whose SHA-256 (of the file) is ``image_sha256`` (hex), or None."""
    path = Path(report_dir) / REPORT_JSON
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise GateError(f"{str(path)!r} does not exist; write the report with 'neurehab report --from ... --out "
                        f"{report_dir} --budget FILE.yaml'") from None
    except (OSError, ValueError) as exc:
        raise GateError(f"{str(path)!r} cannot be read as a report verdict: {exc}") from None
    budget = doc.get("budget") if isinstance(doc, dict) else None
    if not isinstance(budget, dict) or "passed" not in budget:
        raise GateError(f"the report in {str(report_dir)!r} was written without --budget, so it has no verdict to gate on")
    images = doc.get("images") or []
    if images and image_sha256 not in images:
        return (f"the report in {str(report_dir)!r} measured image(s) {', '.join(i[:12] for i in images)}, not this one "
                f"({image_sha256[:12]})")
    if not budget["passed"]:
        over = "; ".join(f"{o['source']}: {o['metric']} {o['statistic']} {o['measured']:.4g} > {o['budget']:.4g}"
                         for o in budget.get("over", []))
        return f"its report fails budget {budget.get('file')}: {over}"
    return None
