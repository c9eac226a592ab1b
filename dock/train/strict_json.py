"""Values made fit for strict JSON (``json.dumps(..., allow_nan=False)``): the one rule for every JSON document
the dock writes — run folders' files (:mod:`dock.train.run_folder`), fine-tune records, the progress report.

numpy only (no torch), so the reports, which run without the training stack, use it too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def json_safe(value: Any) -> Any:
    """A value for strict JSON: NaN and infinities become null, numpy scalars Python numbers, mapping keys
    strings; containers are walked."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return json_safe(value.item())
    return value
