"""Code generator for a UAV with a cable-suspended payload: model, Kalman filter, MPC, planner."""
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
