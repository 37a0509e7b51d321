"""Packaging: the wheel ships what the installed generator reads (every template, the shipped
configurations and trajectories, the benchmark's C helper, every module) and nothing of the test
suite or of earlier builds; its core dependencies are the generator's own; a command that needs a
missing extra stops at once with one line naming it.  .ci/wheel-check installs the wheel into
fresh virtual environments and runs generate and simulate from it."""
from __future__ import annotations

import email.parser
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from codegen import _extras, cli
from codegen.generator.render import template_names

#: not in the quick tier (python -m pytest -m 'not slow'): builds a wheel
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent

CORE = {"casadi", "numpy", "scipy", "jinja2", "cffi"}
EXTRAS = {"sim", "bench", "target", "mutate", "mavlink", "campaign", "test"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    """The wheel built by pip from a copy of the working tree without earlier build outputs
    (setuptools reuses ./build/, where files deleted since would still be found)."""
    if os.environ.get("SP_SANITIZE") == "1":
        pytest.skip("packaging has no C to sanitize; the plain pass builds the wheel")
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, symlinks=True,
                    ignore=shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", ".pytest_cache", "out"))
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--disable-pip-version-check",
                          "--no-deps", "-w", str(tmp / "dist"), str(src)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    (path,) = (tmp / "dist").glob("suspended_payload_codegen-*.whl")
    with zipfile.ZipFile(path) as zf:
        yield zf


def _repo_files(folder: str, pattern: str = "*") -> list[str]:
    return sorted(p.relative_to(ROOT / folder).as_posix() for p in (ROOT / folder).rglob(pattern)
                  if p.is_file() and "__pycache__" not in p.parts)


def test_wheel_ships_every_template_byte_for_byte(wheel):
    names = set(wheel.namelist())
    rendered = template_names()
    assert rendered, "the generator renders no template?"
    # every file of templates/ (the rendered .j2 and any verbatim .c/.h sources), not only the rendered ones
    shipped = _repo_files("templates")
    assert set(rendered) <= set(shipped)
    for name in shipped:
        assert f"codegen/templates/{name}" in names, f"templates/{name} is not in the wheel"
        assert wheel.read(f"codegen/templates/{name}") == (ROOT / "templates" / name).read_bytes()
    extra = sorted(n for n in names if n.startswith("codegen/templates/")
                   and n.removeprefix("codegen/templates/") not in shipped)
    assert not extra, f"the wheel has templates that templates/ does not: {extra}"


def test_wheel_ships_data_and_every_module(wheel):
    names = set(wheel.namelist())
    want = ([f"codegen/configs/{n}" for n in _repo_files("codegen/configs", "*.toml")]
            + [f"codegen/trajectories/{n}" for n in _repo_files("codegen/trajectories", "*.csv")]
            + [f"codegen/devtools/csrc/{n}" for n in _repo_files("codegen/devtools/csrc", "*.c")]
            + [f"codegen/{n}" for n in _repo_files("codegen", "*.py")])
    assert any(n.endswith("default.toml") for n in want) and any(n.endswith(".csv") for n in want)
    missing = sorted(set(want) - names)
    assert not missing, f"not in the wheel: {missing}"


def test_wheel_has_no_tests_or_build_artefacts(wheel):
    bad = [n for n in wheel.namelist()
           if n.split("/")[0] in ("host_tests", "generated", "firmware_module", "docs", "templates", "build")
           or "__pycache__" in n.split("/")
           or n.endswith((".so", ".o", ".pyc", ".a", ".tmp"))]
    assert not bad, bad
    tops = {n.split("/")[0] for n in wheel.namelist()}
    assert tops == {"codegen", next(t for t in tops if t.endswith(".dist-info"))}, tops


def test_wheel_core_dependencies_are_the_generators_own(wheel):
    (meta,) = [n for n in wheel.namelist() if n.endswith(".dist-info/METADATA")]
    msg = email.parser.Parser().parsestr(wheel.read(meta).decode())
    reqs = msg.get_all("Requires-Dist") or []

    def name(req: str) -> str:
        return re.match(r"[A-Za-z0-9._-]+", req).group(0).lower()

    core = {name(r) for r in reqs if ";" not in r}
    assert core == CORE
    assert set(msg.get_all("Provides-Extra") or []) == EXTRAS
    by_extra = {e: {name(r) for r in reqs if f'extra == "{e}"' in r} for e in EXTRAS}
    dist = {"matplotlib": "matplotlib", "tqdm": "tqdm", "mujoco": "mujoco", "daqp": "daqp",
            "unicorn": "unicorn", "elftools": "pyelftools", "universalmutator": "universalmutator",
            "pymavlink": "pymavlink", "piqp": "piqp", "pyulog": "pyulog",
            "distributed": "dask"}
    for extra, modules in _extras.EXTRAS.items():   # what the messages name is what the extra installs
        assert {dist[m] for m in modules} == by_extra[extra], extra
    assert by_extra["test"] == {"pytest", "mavsdk", "suspended-payload-codegen"}
    (test_self,) = [r for r in reqs if 'extra == "test"' in r and name(r) == "suspended-payload-codegen"]
    assert all(e in test_self for e in ("sim", "bench", "target", "mavlink", "campaign"))


@pytest.mark.parametrize("argv, absent, extra", [
    (["simulate", "--trajectory", "square", "--plot", "{tmp}/sq.png", "--json", "{tmp}/sq.json"], "matplotlib", "sim"),
    (["simulate", "--json", "{tmp}/sq.json"], "tqdm", "sim"),
    (["simulate", "--trajectory", "square", "--plant", "mujoco", "--json", "{tmp}/sq.json"], "mujoco", "sim"),
    (["evaluate", "--out", "{tmp}"], "matplotlib", "sim"),
    (["bench", "mpc", "--json", "{tmp}/sq.json"], "daqp", "bench"),
    (["bench", "target", "--json", "{tmp}/sq.json"], "unicorn", "target"),
])
def test_cli_missing_extra_is_one_line_naming_it(argv, absent, extra, tmp_path, monkeypatch, capsys):
    """With the module hidden (sys.modules[name] = None: find_spec and import both fail), the
    command returns 2 at once, prints one line naming the extra, and writes nothing."""
    monkeypatch.setitem(sys.modules, absent, None)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {argv[0]}{' ' + argv[1] if argv[0] == 'bench' else ''} needs {absent} "
                   f"from the '{extra}' extra: pip install 'suspended-payload-codegen[{extra}]'"]
    assert not any(tmp_path.iterdir())


def test_cli_generate_needs_no_extra(tmp_path):
    """generate, in a fresh interpreter with every module of every extra hidden (sys.modules[name]
    = None makes its import fail), writes the same files as with everything installed."""
    hidden = sorted({m for mods in _extras.EXTRAS.values() for m in mods} | {"pytest"})
    code = ("import sys\n"
            f"for m in {hidden!r}: sys.modules[m] = None\n"
            "from codegen.cli import main\n"
            f"sys.exit(main(['generate', '--out', {str(tmp_path)!r}, '--precision', 'double']))\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    ref = ROOT / "generated" / "double"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in ref.iterdir())
    assert (tmp_path / "manifest.json").read_bytes() == (ref / "manifest.json").read_bytes()
