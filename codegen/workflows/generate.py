"""`generate`: a configuration's C files and manifest, every precision asked for; and the one way
the other workflows derive a configuration's problem (derive_checked), so that a configuration
the generator cannot derive is an error that names it, not a traceback."""
from __future__ import annotations

from pathlib import Path

from ..generator import config as cfgmod
from ..generator import derive, render_all, write

#: what the generator raises when a configuration's values are out of the range its numerics work
#: in (a singular or non-finite model, a structure it cannot split): numpy's and the generator's
#: own LinAlgError (ValueErrors), the model's SingularityError (a RuntimeError), overflow
GENERATOR_FAILURES = (ValueError, ArithmeticError, RuntimeError)

GENERATOR_DIR = Path(__file__).resolve().parent.parent / "generator"


def raised_by_generator(exc: BaseException) -> bool:
    """Whether the exception was raised in the generator (codegen/generator/) or below it: the
    derivation of a configuration's problem failed on its values.  Raised elsewhere, it is a fault,
    and keeps its traceback."""
    tb = exc.__traceback__
    while tb is not None:
        if Path(tb.tb_frame.f_code.co_filename).resolve().parent == GENERATOR_DIR:
            return True
        tb = tb.tb_next
    return False


def generator_failure(what: str, exc: BaseException) -> str:
    """The one-line message of a generator failure on `what` (a configuration's label)."""
    text = " ".join(str(exc).split())
    return (f"{what}: the generator cannot derive its problem ({type(exc).__name__}: {text}); a value out of the "
            "range it works in (the model's masses, lengths, drag; rates, sampling times, weights)?")


def derive_checked(cfg: cfgmod.Config, what: str):
    """cfg's problem; a failure of the generator on its values is a ConfigError naming `what`."""
    try:
        return derive(cfg)
    except GENERATOR_FAILURES as exc:
        if isinstance(exc, cfgmod.ConfigError) or not raised_by_generator(exc):
            raise
        raise cfgmod.ConfigError(generator_failure(what, exc)) from None


def outputs(out: Path, precision: str) -> dict[str, Path]:
    """Where each precision goes: OUT itself for one, OUT/double and OUT/float for 'both'."""
    precisions = ("double", "float") if precision == "both" else (precision,)
    return {prec: out / prec if precision == "both" else out for prec in precisions}


def main(cfg: cfgmod.Config, outs: dict[str, Path]) -> int:
    """Derive once, render every precision in memory, then write (an error in any of them writes
    nothing)."""
    problem = derive(cfg)
    files = {prec: render_all(problem, prec) for prec in outs}
    for prec, out in outs.items():
        paths = write(files[prec], out)
        print(f"generated {len(paths)} files ({prec}, config {cfg.name} {cfg.digest()[:12]}) in {out}")
    return 0
