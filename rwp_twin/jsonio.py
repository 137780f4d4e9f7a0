"""JSON for people and other programs: the one place where NaN and infinities become null.

JSON has no NaN; Python's ``json`` writes ``NaN`` anyway, which other readers reject. Every
writer of JSON meant to leave the process (``--json`` files, printed reports, a loop's
status) goes through :func:`json_safe`, so that a missing figure is ``null`` everywhere.
"""

from __future__ import annotations

import json
import math
from typing import Any


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None, arrays as lists, recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist"):
        return json_safe(value.tolist())
    return value


def dumps_json(data: Any) -> str:
    """``data`` as indented JSON text with non-finite floats as null."""
    return json.dumps(json_safe(data), indent=2)
