"""Timed payload waypoints: CSV files with the columns t,x,y,z (time [s], payload position [m],
world frame z up), validated with errors that name the row and the problem."""
from __future__ import annotations

from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent.parent / "trajectories"


class WaypointError(ValueError):
    """A malformed waypoint file; the message names the file and the row."""


def load_csv(path: str | Path) -> np.ndarray:
    """(M x 4) array of rows t, x, y, z.  Lines starting with '#' are comments; the first other
    line must be the header 't,x,y,z'."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise WaypointError(f"{path}: cannot read ({exc.strerror})") from None
    body = [(i + 1, ln.strip()) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not body or [c.strip() for c in body[0][1].split(",")] != ["t", "x", "y", "z"]:
        raise WaypointError(f"{path}: the first line must be the header 't,x,y,z'")
    rows = []
    for lineno, ln in body[1:]:
        cells = [c.strip() for c in ln.split(",")]
        if len(cells) != 4:
            raise WaypointError(f"{path}:{lineno}: expected 4 columns t,x,y,z, got {len(cells)}")
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            raise WaypointError(f"{path}:{lineno}: not a number in {ln!r}") from None
        if not all(np.isfinite(vals)):
            raise WaypointError(f"{path}:{lineno}: values must be finite, got {ln!r}")
        if rows and not vals[0] > rows[-1][0]:
            raise WaypointError(f"{path}:{lineno}: times must increase strictly ({vals[0]:g} after {rows[-1][0]:g})")
        rows.append(vals)
    if not rows:
        raise WaypointError(f"{path}: no waypoint")
    return np.array(rows)


def builtin(name: str, dt: float) -> np.ndarray:
    """The committed trajectories: 'square' (dt 1.5, 2, 2.5) and 'complex' (dt 2, 3)."""
    path = DATA / f"{name}_dt{dt:g}.csv"
    if not path.exists():
        have = sorted(p.stem for p in DATA.glob("*.csv"))
        raise WaypointError(f"no committed trajectory {name!r} at dt = {dt:g} s (have: {', '.join(have)})")
    return load_csv(path)
