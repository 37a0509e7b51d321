"""The evaluation flies its missions in both precisions and reports float beside double
(codegen/workflows/evaluate.py): a tiny job list through the same process pool and table builder."""
import json


from codegen.workflows import evaluate as ev

CASE = "square/2/estimated"
N_WP = 3        # the square's first three waypoints (t = 2, 4, 6 s): 8 s flown, a few seconds of wall time


def _tiny(cfg, precision):
    specs = [sp for sp in ev.jobs_list(cfg, precision=precision, keep=False) if sp["case"] == CASE]
    for sp in specs:
        sp["wp"] = sp["wp"][:N_WP]
    return specs


def test_float_runs_fill_the_float_column(default_cfg):
    specs = _tiny(default_cfg, "double") + _tiny(default_cfg, "float")
    assert [sp["key"] for sp in specs] == [CASE, f"float:{CASE}"]
    results, _, _ = ev.run_jobs(specs, jobs=2, progress=False)
    results = json.loads(json.dumps(results))            # as results.json holds them
    d, f = results[CASE], results[f"float:{CASE}"]
    # each run records the precision it flew, read off the loaded libraries
    assert (d["precision"], f["precision"]) == ("double", "float")
    assert set(d["component_precision"].values()) == {"double"}
    assert set(f["component_precision"].values()) == {"float"}
    assert d["rmse_ol"] == f["rmse_ol"]                  # the OL baseline is the double build in both
    # float and double runs differ (identical numbers would mean one build flew twice)
    assert f["delta_rmse_pct"] != d["delta_rmse_pct"]
    assert f["est_rmse"]["theta_l"] != d["est_rmse"]["theta_l"]
    assert ev.select(results, "rigid", "float") == {CASE: f}

    table = ev.precision_table(results, "rigid")
    row = next(ln for ln in table.splitlines() if ln.startswith(f"| {CASE} |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == f"{d['delta_rmse_pct']:+.3f} / {f['delta_rmse_pct']:+.3f}"
    assert cells[2] == f"{f['delta_rmse_pct'] - d['delta_rmse_pct']:+.1e}"
    assert cells[3] == f"{d['est_rmse']['theta_l']:.4f} / {f['est_rmse']['theta_l']:.4f}"
    assert cells[4] == f"{d['est_rmse']['phi_l']:.4f} / {f['est_rmse']['phi_l']:.4f}"
    de = max(abs(f["est_rmse"][k] - d["est_rmse"][k]) for k in ("theta_l", "phi_l"))
    assert cells[5] == f"{de:.1e}" and de > 0

    def not_optimal(r):
        return sum(v for k, v in r["solvers"]["planner"]["status_counts"].items() if k != "0")
    assert cells[6] == f"{not_optimal(d)} / {not_optimal(f)}"
    assert f"largest |Delta_RMSE difference| {abs(f['delta_rmse_pct'] - d['delta_rmse_pct']):.1e} pp ({CASE})" in table


def test_run_keys():
    assert ev.run_key("rigid", "double", CASE) == CASE
    assert ev.run_key("rigid", "float", CASE) == f"float:{CASE}"
    assert ev.run_key("mujoco", "double", CASE) == f"mujoco:{CASE}"
    assert ev.run_key("mujoco", "float", CASE) == f"mujoco:float:{CASE}"
    assert len({ev.run_key(p, q, CASE) for p in ("rigid", "mujoco") for q in ("double", "float")}) == 4
    assert all(sp["precision"] == "float" for sp in ev.jobs_list(ev.cfgmod.load_default(), precision="float"))
