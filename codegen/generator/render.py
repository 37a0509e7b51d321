"""Rendering: one Jinja2 environment, lossless number printing, per-precision literals; the
output stamp; rendering every file of a problem in memory, then writing them.

Everything is computed and rendered in memory first; files are written only when all of it
succeeded, so an invalid configuration writes nothing."""
from __future__ import annotations

import hashlib
import json
import tempfile
from pathlib import Path

import jinja2
import numpy as np

from .. import __version__
from . import kf, mpc, planner
from .config import Config
from .literals import PRECISIONS, literal
from .problem import Problem, derive, manifest


def template_dir() -> Path:
    """The C templates: inside the package when installed from a wheel (pyproject.toml maps the
    repository's top-level templates/ to codegen/templates), else the repository's templates/."""
    here = Path(__file__).resolve().parent.parent
    installed = here / "templates"
    return installed if installed.is_dir() else here.parent / "templates"

def make_env(precision: str) -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(template_dir())),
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


COMPONENTS = (kf, mpc, planner)


def verbatim_names() -> list[str]:
    """Plain sources the components copy verbatim into the output (a component lists them in
    VERBATIM; a file several list, e.g. sp_linalg.h, is copied once)."""
    return sorted({src for comp in COMPONENTS for src in comp.VERBATIM})


def template_names() -> list[str]:
    """Every file of templates/ an output depends on: the Jinja templates and the verbatim sources."""
    return sorted({tpl for comp in COMPONENTS for tpl, _ in comp.TEMPLATES} | set(verbatim_names()))


def stamp(cfg: Config, precision: str) -> str:
    """What identifies an output: SHA-256 over the generator version, the precision, the
    configuration's values, the bytes of every template and verbatim source and of the generator's
    own Python sources (codegen/generator/*.py: what computes the numbers), so that the stamp
    names the bytes it stands for (the first 16 hex digits in each generated file's header, in full
    in the manifest).  The numbers are the same bits on every machine (numerics.py)."""
    h = hashlib.sha256()
    h.update(f"codegen {__version__} {precision}\n".encode())
    h.update(cfg.digest().encode())
    for name in template_names():
        h.update(name.encode() + b"\0" + (template_dir() / name).read_bytes())
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):    # (line ends as committed)
        h.update(path.name.encode() + b"\0" + path.read_bytes().replace(b"\r\n", b"\n"))
    return h.hexdigest()


def contexts(p: Problem, precision: str) -> dict:
    """Component module -> its template context."""
    m = p.cfg.mpc
    return {kf: kf.context(p.kf, precision),
            mpc: mpc.context(p.mpc_qp, p.mpc_blocks, m.max_iterations, m.working_set_capacity, precision, m.max_work),
            planner: planner.context(p.planner, precision)}


def render_all(p: Problem, precision: str) -> dict[str, str]:
    """File name -> text, for every generated file."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {PRECISIONS}, got {precision!r}")
    env = make_env(precision)
    base = common_context(precision)
    st = stamp(p.cfg, precision)
    base.update(version=__version__, config_hash=p.cfg.digest(), stamp=st)
    files = {}
    for comp, ctx in contexts(p, precision).items():
        for tpl, out in comp.TEMPLATES:
            files[out] = render(env, tpl, dict(base, **ctx))
    for src in verbatim_names():
        files[src] = (template_dir() / src).read_text()
    man = manifest(p, precision, sorted(files))
    man["stamp"] = st
    files["manifest.json"] = json.dumps(man, indent=1, sort_keys=False) + "\n"
    return files


def write(files: dict[str, str], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name in sorted(files):
        path = out / name
        path.write_text(files[name])
        written.append(path)
    return written


def generate(cfg: Config, out: Path, precision: str = "double") -> list[Path]:
    """Derive, render and write one precision's files into out."""
    files = render_all(derive(cfg), precision)
    return write(files, Path(out))


def render_to_dir(problem: Problem, precision: str, out_dir: Path | None = None) -> Path:
    """Render the problem's files into out_dir (a fresh temporary directory by default); returns it."""
    out = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix=f"sp_gen_{precision}_"))
    write(render_all(problem, precision), out)
    return out
