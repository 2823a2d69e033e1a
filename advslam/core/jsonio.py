"""Strict JSON for what advslam prints and writes: NaN and infinities become null (RFC 8259 has no NaN)."""

from __future__ import annotations

import json
import math
from typing import Any


def finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None, recursively (dicts, lists, tuples)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    return obj


def dumps(obj: Any, **kw) -> str:
    """``json.dumps`` that never writes NaN or Infinity (``allow_nan=False`` guards the conversion)."""
    return json.dumps(finite(obj), allow_nan=False, **kw)
