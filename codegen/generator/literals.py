"""C literals that convert back to exactly the value they print, per precision."""
from __future__ import annotations

import numpy as np

PRECISIONS = ("double", "float")


def literal(v: float, precision: str) -> str:
    """A C literal that converts back to exactly the same value of the target type.

    double: Python's shortest round-trip repr.  float: the shortest decimal that round-trips in
    float32, with an `f` suffix.  Always has a '.' or an exponent so it is a floating literal.
    """
    v = float(v)
    if not np.isfinite(v):
        raise ValueError(f"non-finite constant {v!r} cannot be emitted")
    if v == 0.0:
        v = 0.0  # no negative zero in tables
    if precision == "double":
        s = repr(v)
    elif precision == "float":
        s = np.format_float_scientific(np.float32(v), unique=True, trim="-")
        mant, _, exp = s.partition("e")
        exp = int(exp)
        s = mant if exp == 0 else f"{mant}e{exp}"
    else:
        raise ValueError(f"unknown precision {precision!r}")
    if "." not in s and "e" not in s and "inf" not in s:
        s += ".0"
    if s.endswith("."):
        s += "0"
    return s + ("f" if precision == "float" else "")
