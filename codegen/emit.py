"""Rendering: one Jinja2 environment, lossless number printing, per-precision literals."""
from __future__ import annotations

from pathlib import Path

import jinja2
import numpy as np

TEMPLATE_DIR = Path(__file__).resolve().parent.parent / "templates"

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


def make_env(precision: str) -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )
    lit = lambda v: literal(v, precision)  # noqa: E731

    def clist(values) -> str:
        return ", ".join(lit(v) for v in np.asarray(values, dtype=float).ravel())

    def ctable(mat, per_line: int | None = None) -> str:
        """A row-major table, one matrix row per line (or per_line values per line)."""
        a = np.atleast_2d(np.asarray(mat, dtype=float))
        if per_line is None:
            rows = [a[i] for i in range(a.shape[0])]
        else:
            flat = a.ravel()
            rows = [flat[i:i + per_line] for i in range(0, flat.size, per_line)]
        return ",\n".join("    " + ", ".join(lit(v) for v in r) for r in rows)

    def cints(values, per_line: int = 16) -> str:
        v = [str(int(x)) for x in values]
        return ",\n".join("    " + ", ".join(v[i:i + per_line]) for i in range(0, len(v), per_line))

    env.filters["cints"] = cints
    env.filters["lit"] = lit
    env.filters["clist"] = clist
    env.filters["ctable"] = ctable
    return env


def render(env: jinja2.Environment, template: str, context: dict) -> str:
    return env.get_template(template).render(**context)


def common_context(precision: str) -> dict:
    return {
        "precision": precision,
        "real": "double" if precision == "double" else "float",
        "zero": literal(0.0, precision),
        "one": literal(1.0, precision),
        "half": literal(0.5, precision),
    }
