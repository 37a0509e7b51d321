"""Second independent filter: a C++17/Eigen implementation (host_tests/eigen), built with CMake,
runs beside the generated C filter over the same long random sequence.  It predicts with the
exact zero-order hold (Eigen's matrix exponential, Van Loan for Qd) from the continuous A, B this
test writes: those of the numpy reference's own CasADi linearization of the configuration
(codegen.references.kf.jacobians), not the generator's matrices or tables."""
import shutil
import subprocess
from pathlib import Path

import numpy as np
import os

import pytest

from codegen.references.kf import NumpyKF, random_sequence

#: not in the quick tier (python -m pytest -m 'not slow'): CMake build of the Eigen cross-check and 20,000 steps with Eigen's matrix exponential
pytestmark = [pytest.mark.slow, pytest.mark.skipif(
    os.environ.get("SP_SANITIZE") == "1",
    reason="the sanitized pass runs the instrumented filter in test_kf against numpy; the plain pass compares it with Eigen")]

EIGEN_DIR = Path(__file__).resolve().parent / "eigen"

# Tolerances (x relative to max(1, |x|_inf), P to its largest entry), as for the numpy comparison
# (test_kf.py): the C's tabulated exact hold against Eigen's expm at every dt.  Measured over
# 20000 steps with 2 % gaps: double 9.6e-16 (x) / 1.2e-13 (P), float 1.2e-7 / 1.9e-6; the bounds
# are ~8x (double P) and ~5x (float P) those.
TOL = {"double": (1e-12, 1e-12), "float": (1e-5, 1e-5)}


def write_vectors(path: Path, man: dict, steps: int, seed: int, gap_fraction: float = 0.02):
    """The vector file: the reference's own A, B (CasADi, from the configuration) and hover, the
    configured Q, R, P0, and a gate-free random sequence with 2 % loop gaps (dt_max, max_gap]."""
    ref = NumpyKF(man)
    est = ref.cfg.estimator
    idx = list(ref.meas_idx)
    groups = list(ref.groups)
    # the Eigen filter implements the linear filter without the gate: the sequence is scaled to
    # the configured R so that no group is gated (checked on the numpy reference, which has it)
    scale = float(np.sqrt(ref.R.max() / 10.0))
    dts, us, ys, masks = random_sequence(ref.cfg, steps, seed, scale=scale, gap_fraction=gap_fraction)
    for k in range(steps):
        ref.step(dts[k], us[k], ys[k], int(masks[k]))
    assert ref.n_gated == [0, 0], ref.n_gated
    assert gap_fraction == 0 or ref.n_split > 0
    g = lambda a: " ".join(f"{v:.17g}" for v in np.asarray(a, dtype=float).ravel())  # noqa: E731
    lines = [f"13 3 5 {steps}", g(ref.A), g(ref.B), g(ref.xh), g(ref.uh),
             g(ref.Q), g(ref.R), g(ref.P0), f"{est.q_nominal_dt:.17g}",
             " ".join(map(str, idx)), " ".join(map(str, groups))]
    for k in range(steps):
        lines.append(f"{dts[k]:.17g} {g(us[k])} {g(ys[k])} {int(masks[k])}")
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="session")
def eigen_checkers(gen_dirs, tmp_path_factory):
    if not shutil.which("cmake"):
        pytest.fail("cmake is required (apt-get install -y cmake libeigen3-dev)")
    exes = {}
    for prec, gen in gen_dirs.items():
        build = tmp_path_factory.mktemp(f"eigen_{prec}")
        for cmd in (["cmake", "-S", str(EIGEN_DIR), "-B", str(build), f"-DGEN_DIR={gen}"],
                    ["cmake", "--build", str(build)]):
            res = subprocess.run(cmd, capture_output=True, text=True)
            assert res.returncode == 0, res.stdout + res.stderr
        exes[prec] = build / "kf_eigen_check"
    return exes


@pytest.mark.parametrize("precision", ["double", "float"])
def test_c_filter_matches_eigen_filter(eigen_checkers, manifest, tmp_path, precision):
    vec = tmp_path / "vectors.txt"
    write_vectors(vec, manifest, 20000, seed=11)
    tx, tp = TOL[precision]
    res = subprocess.run([str(eigen_checkers[precision]), str(vec), repr(tx), repr(tp)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    fields = dict(kv.split("=") for kv in res.stdout.split())
    assert fields["steps"] == "20000" and fields["precision"] == precision
    assert float(fields["max_rel_x"]) <= tx and float(fields["max_rel_P"]) <= tp


def test_eigen_checker_detects_a_wrong_table(eigen_checkers, manifest, tmp_path):
    """The checker is not vacuous: a 0.1 % change of R[0][0] in its input shows as a failure."""
    man = dict(manifest)
    est = dict(man["config"]["estimator"])
    R = [list(r) for r in est["R"]]
    R[0][0] *= 1.001
    est["R"] = R
    man["config"] = dict(man["config"], estimator=est)
    vec = tmp_path / "vectors.txt"
    write_vectors(vec, man, 2000, seed=12)
    res = subprocess.run([str(eigen_checkers["double"]), str(vec), "1e-12", "1e-12"], capture_output=True, text=True)
    assert res.returncode == 1, res.stdout + res.stderr
