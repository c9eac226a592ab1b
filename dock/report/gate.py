"""The flash gate: whether a report folder lets an image be queued (``neurehab dock flash --report DIR``).

A report written with ``--budget`` records its verdict in ``DIR/report.json`` (:mod:`dock.report.report`). An
image may be queued when that verdict passed and, if the report measured wheelchair sessions, the image is
one of the images those sessions ran (a report about another image says nothing about this one).
:func:`refusal` returns why not (the flash exits 1 unless forced); :class:`GateError` is a report folder that
cannot be used as a gate at all (no report.json, or written without a budget): a usage error.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from dock.report.report import REPORT_JSON
from envs.config import MAX_BLOB_BYTES, ConfigError, read_user_file, shown


class GateError(ValueError):
    """``--report DIR`` is not a report written with ``--budget`` (one line naming it)."""


def refusal(report_dir: Path, image_sha256: str) -> str | None:
    """Why the report at ``report_dir`` refuses the image whose SHA-256 (of the file) is ``image_sha256`` (hex), or None.

    The verdict is read strictly, in this order, as a gate must: ``budget.passed`` a boolean (a string ``"false"``
    is not a pass), ``images`` a list of SHA-256 hex strings (a string would match by substring), ``budget.over``
    a list of the limits it failed; anything else is a :class:`GateError` naming the field."""
    path = Path(report_dir) / REPORT_JSON
    if not path.exists():
        raise GateError(f"{str(path)!r} does not exist; write the report with 'neurehab report --from ... --out "
                        f"{report_dir} --budget FILE.yaml'")
    try:
        doc = json.loads(read_user_file(path, "report verdict", MAX_BLOB_BYTES).decode("utf-8"))
    except ConfigError as exc:  # a directory, a FIFO, too large: one line
        raise GateError(str(exc)) from None
    except (ValueError, RecursionError) as exc:
        raise GateError(f"{str(path)!r} cannot be read as a report verdict: {str(exc)[:120]}") from None
    budget = doc.get("budget") if isinstance(doc, dict) else None
    if not isinstance(budget, dict) or "passed" not in budget:
        raise GateError(f"the report in {str(report_dir)!r} was written without --budget, so it has no verdict to gate on")
    damaged = f"{str(path)!r} is damaged (rewrite it with 'neurehab report ... --budget')"
    if not isinstance(budget["passed"], bool):
        raise GateError(f"{damaged}: budget.passed is {shown(budget['passed'])}, not true or false")
    images = doc.get("images") or []
    if not isinstance(images, list) or not all(isinstance(i, str) and _SHA256.fullmatch(i) for i in images):
        raise GateError(f"{damaged}: images is {shown(images)}, not a list of SHA-256 hex digests")
    if images and image_sha256 not in images:
        return (f"the report in {str(report_dir)!r} measured image(s) {', '.join(i[:12] for i in images)}, not this one "
                f"({image_sha256[:12]})")
    if not budget["passed"]:
        over = budget.get("over", [])
        fields = ("source", "metric", "statistic", "measured", "budget")
        if not isinstance(over, list) or not all(isinstance(o, dict) and all(k in o for k in fields) for o in over):
            raise GateError(f"{damaged}: budget.over is {shown(over)}, not a list of limits")
        text = "; ".join(f"{o['source']}: {o['metric']} {o['statistic']} {_figure(o['measured'])} > {_figure(o['budget'])}"
                         for o in over)
        return f"its report fails budget {budget.get('file')}: {text}"
    return None


_SHA256 = re.compile(r"[0-9a-f]{64}")


def _figure(v: object) -> str:
    return f"{v:.4g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else shown(v)
