"""The generator: configuration -> model -> linearization and discretization -> the filter's
tables, the MPC's condensed QP and its blocks, the planner's stage-wise problem -> the frozen
Problem and its manifest -> rendered C.  Needs casadi, numpy, scipy and jinja2 only, and imports
nothing else of codegen: everything else builds on it."""
from .config import Config, ConfigError, load, load_default  # noqa: F401
from .problem import Problem, derive, manifest  # noqa: F401
from .render import generate, render_all, render_to_dir, write  # noqa: F401
