"""The generator's output as a whole: identified by its stamp, and listing what it contains (that
it does not depend on the machine: test_machine_independence.py)."""
import json

import pytest

from codegen import __version__, generator
from codegen.generator import config, render

ROOT = config.CONFIG_DIR.parent.parent


def test_stamp_covers_version_precision_configuration_and_templates(default_cfg, monkeypatch, tmp_path):
    base = render.stamp(default_cfg, "double")
    assert render.stamp(default_cfg, "double") == base
    assert render.stamp(default_cfg, "float") != base
    m = default_cfg.model
    other = default_cfg.replace(model=type(m)(**{**m.__dict__, "payload_mass": m.payload_mass + 1e-9}))
    assert render.stamp(other, "double") != base
    monkeypatch.setattr(render, "__version__", __version__ + ".post1")
    assert render.stamp(default_cfg, "double") != base
    monkeypatch.undo()
    # one byte of one template (a copy of templates/ with a comment appended to the filter's C)
    tdir = tmp_path / "templates"
    tdir.mkdir()
    for name in render.template_names():
        (tdir / name).write_bytes((render.template_dir() / name).read_bytes())
    (tdir / "sp_kf.c").write_bytes((tdir / "sp_kf.c").read_bytes() + b"/* */\n")
    monkeypatch.setattr(render, "template_dir", lambda: tdir)
    assert render.stamp(default_cfg, "double") != base
    monkeypatch.undo()
    # one byte of the generator's own sources (what computes the numbers): a copy of render.py's
    # directory listing with one file changed, seen through Path.read_bytes
    from pathlib import Path
    real = Path.read_bytes
    target = (Path(render.__file__).resolve().parent / "numerics.py")
    monkeypatch.setattr(Path, "read_bytes", lambda self: real(self) + (b"#" if self == target else b""))
    assert render.stamp(default_cfg, "double") != base


@pytest.mark.parametrize("precision", ["double", "float"])
def test_every_generated_file_names_its_stamp(problem, precision):
    files = generator.render_all(problem, precision)
    st = render.stamp(problem.cfg, precision)
    man = json.loads(files["manifest.json"])
    assert man["stamp"] == st and man["precision"] == precision
    assert sorted(man["files"]) == sorted(n for n in files if n != "manifest.json")
    generated = sorted({out for comp in render.COMPONENTS for _, out in comp.TEMPLATES})
    assert len(generated) == 6
    for name in generated:
        head = files[name].split("*/", 1)[0]             # the file's first comment
        assert f"stamp {st[:16]}" in head, name
    # the plain sources are copied byte for byte
    for name in render.verbatim_names():
        assert files[name] == (render.template_dir() / name).read_text()
