"""Timed payload waypoints: CSV files with the columns t,x,y,z (time [s], payload position [m],
world frame z up), validated with errors that name the row and the problem."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent.parent / "trajectories"


class WaypointError(ValueError):
    """A malformed waypoint file, or a mission that cannot be flown; the message names the file
    (or the trajectory) and the row or waypoint."""


def read_text(path: Path, error=WaypointError, what: str = "a CSV text file") -> str:
    """The file's text; a file that cannot be read or is not UTF-8 text (a binary file) raises
    `error` with one line naming the file and why."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from None
    try:
        return raw.decode("utf-8-sig")        # a byte-order mark (spreadsheet exports) dropped
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a text file (byte 0x{raw[exc.start]:02x} at offset {exc.start} is not UTF-8); "
                    f"expected {what}") from None


def load_csv(path: str | Path) -> np.ndarray:
    """(M x 4) array of rows t, x, y, z.  Lines starting with '#' are comments; the first other
    line must be the header 't,x,y,z'."""
    path = Path(path)
    lines = read_text(path, what="a CSV with the header 't,x,y,z'").splitlines()
    body = [(i + 1, ln.strip()) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not body:
        raise WaypointError(f"{path}: empty (no header, no waypoint); expected the header 't,x,y,z' and one row "
                            "per waypoint")
    if [c.strip() for c in body[0][1].split(",")] != ["t", "x", "y", "z"]:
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


_DT = re.compile(r"^(?P<name>.+)_dt(?P<dt>[0-9.]+)$")


def committed() -> dict[str, tuple[float, ...]]:
    """The committed trajectories (codegen/trajectories/*.csv): name -> the waypoint spacings [s]
    it comes in (NAME_dtS.csv), or () for a trajectory with its own times (NAME.csv)."""
    out: dict[str, list[float]] = {}
    for p in DATA.glob("*.csv"):
        m = _DT.match(p.stem)
        if m:
            out.setdefault(m["name"], []).append(float(m["dt"]))
        else:
            out.setdefault(p.stem, [])
    return {k: tuple(sorted(v)) for k, v in sorted(out.items())}


def builtin(name: str, dt: float | None = None) -> np.ndarray:
    """A committed trajectory: 'square' (dt 1.5, 2, 2.5), 'complex' (dt 2, 3), each at a waypoint
    spacing dt [s]; 'holdout' with its own times (dt None)."""
    have = committed()
    if name not in have:
        raise WaypointError(f"no committed trajectory {name!r} (have: {', '.join(have)})")
    if not have[name]:
        if dt is not None:
            raise WaypointError(f"trajectory {name!r} has its own waypoint times ({DATA.name}/{name}.csv): no spacing "
                                f"dt to choose, got {dt:g}")
        return load_csv(DATA / f"{name}.csv")
    spacings = ", ".join(f"{v:g}" for v in have[name])
    if dt is None:
        raise WaypointError(f"trajectory {name!r}: give its waypoint spacing dt (have dt {spacings})")
    if dt not in have[name]:
        raise WaypointError(f"no committed trajectory {name!r} at dt = {dt:g} s (have dt {spacings})")
    return load_csv(DATA / f"{name}_dt{dt:g}.csv")
