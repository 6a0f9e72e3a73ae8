"""Values made fit for JSON, which has no NaN or infinity: the one conversion the command line's `--json`
output and the service's run registry share."""

from __future__ import annotations

import math


def json_safe(value):
    """Non-finite floats (unbounded limits, missing values) as None, in dicts, lists and tuples too."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value
