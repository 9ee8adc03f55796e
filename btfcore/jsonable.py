"""Plain JSON values from results (numpy arrays and scalars, paths, tuples); NaN and infinities become null
(JSON has no such numbers; null says "not available")."""

import math

__all__ = ["jsonable"]


def jsonable(value):
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist"):
        return jsonable(value.tolist())
    if hasattr(value, "__fspath__"):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
