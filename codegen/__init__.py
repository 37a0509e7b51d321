"""Code generator for a UAV with a cable-suspended payload: from a payload configuration, C for a
Kalman filter, an incremental MPC and an MPCC planner, and the means to check that C before flight.

The pipeline, one package a stage (each package's docstring says what it may import):
  generator/   configuration -> model -> discretization -> the components' tables -> rendered C
  host/        the generated C built with strict flags and loaded through cffi
  sim/         the reference simulation that flies the generated code (plants, sensors, loops)
  references/  independent references the tests and benchmarks compare the generated code with
  workflows/   what a user runs: generate, simulate, evaluate, campaign, identify
  devtools/    what a developer of this project runs: benchmarks, mutation, Cortex-M target, PX4 build
cli.py parses `python -m codegen ...` and dispatches to workflows/ and devtools/."""
__version__ = "0.1.0"

DIST = "suspended-payload-codegen"


def package_version() -> str:
    """The installed distribution's version (importlib.metadata); in a source tree that is not
    installed, pyproject.toml's; else __version__ (the version the generated files' stamp names)."""
    from importlib import metadata
    try:
        return metadata.version(DIST)
    except metadata.PackageNotFoundError:
        pass
    import tomllib
    from pathlib import Path
    try:
        return tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())["project"]["version"]
    except (OSError, ValueError, KeyError):
        return __version__
