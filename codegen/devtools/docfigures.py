"""The documentation's diagrams, drawn with matplotlib from the sources they describe:

- ``frames_state.png`` (docs/components.md): the model frame, the swing and tilt angles and the
  order of the state, input and measurement vectors (from ``codegen/generator/names.py``; the
  geometry is that of ``codegen/generator/model.py``: s_l = s_uav + l [-sin theta_l,
  cos theta_l sin phi_l, -cos theta_l cos phi_l], thrust along Ry(theta) Rx(phi) e_z);
- ``pipeline.png`` (docs/README.md): from a payload configuration to the generated C and where it
  goes (host tests, the PX4 module, the companion computer);
- ``px4_module.png`` (docs/firmware.md): the PX4 module's work item and planner task and the uORB
  topics it subscribes to and publishes (read from ``PayloadMpc.hpp``; the rates from the shipped
  default configuration).

    python -m codegen.devtools.docfigures --out docs/figures

Deterministic: the same sources give the same PNG bytes (no timestamps in the files).  Needs
matplotlib (the ``sim`` extra).
"""
from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MODULE_HPP = ROOT / "firmware_module" / "src" / "modules" / "payload_mpc" / "PayloadMpc.hpp"
DPI = 100
#: PNG metadata: matplotlib's version line left out, so the bytes do not change with it
METADATA = {"Software": None}

#: what each state is (names and units come from codegen/generator/names.py)
STATE_MEANING = {
    "x": "UAV position", "y": "", "z": "",
    "theta_l": "cable swing angles", "phi_l": "",
    "vx": "UAV velocity", "vy": "", "vz": "",
    "dtheta_l": "swing rates", "dphi_l": "",
    "theta": "UAV pitch, roll (thrust direction)", "phi": "",
    "F": "collective thrust",
    "d_x": "force disturbance on the vehicle", "d_y": "", "d_z": "",
}


def _plt():
    from codegen._extras import check
    check("sim", "matplotlib", what="docfigures")
    import matplotlib
    matplotlib.use("Agg")
    matplotlib.rcParams.update({"svg.hashsalt": "docfigures", "font.size": 9})
    import matplotlib.pyplot as plt
    return plt


def _arrow(ax, a, b, color="k", lw=1.2, style="-|>", ms=10, **kw):
    from matplotlib.patches import FancyArrowPatch
    ax.add_patch(FancyArrowPatch(a, b, arrowstyle=style, mutation_scale=ms, color=color, lw=lw, **kw))


def _arc(ax, center, r, a0, a1, label, color="k", dx=0.0, dy=0.0):
    """An arc from angle a0 to a1 [rad, from +x counter-clockwise] with its label."""
    import numpy as np
    t = np.linspace(a0, a1, 40)
    ax.plot(center[0] + r * np.cos(t), center[1] + r * np.sin(t), color=color, lw=0.9)
    m = 0.5 * (a0 + a1)
    ax.text(center[0] + 1.35 * r * math.cos(m) + dx, center[1] + 1.35 * r * math.sin(m) + dy, label,
            color=color, ha="center", va="center", fontsize=10)


def _side_view(ax, horizontal: str, sign: float, swing: str, tilt: str, swing_dir: float, tilt_dir: float, title: str):
    """A view of UAV, cable and payload: `horizontal` the axis drawn to the right (sign -1: drawn
    pointing left), the payload displaced by swing_dir l sin(angle) along it, the thrust tilted
    along it by tilt_dir sin(tilt)."""
    from matplotlib.patches import Circle, Polygon
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_xlim(-2.1, 2.1)
    ax.set_ylim(-0.55, 3.55)
    uav = (0.0, 2.6)
    a_l, a_t, length = 0.5, 0.28, 1.9
    # the drawn horizontal coordinate is sign * (axis coordinate)
    px = uav[0] + sign * swing_dir * length * math.sin(a_l)
    py = uav[1] - length * math.cos(a_l)
    # UAV body: a bar perpendicular to its thrust direction
    tx, ty = sign * tilt_dir * math.sin(a_t), math.cos(a_t)
    bx, by = ty, -tx
    w, h = 0.55, 0.07
    body = [(uav[0] + s * w * bx + q * h * tx, uav[1] + s * w * by + q * h * ty) for s, q in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    ax.add_patch(Polygon(body, closed=True, color="0.25"))
    # thrust
    _arrow(ax, uav, (uav[0] + 0.85 * tx, uav[1] + 0.85 * ty), color="C3", lw=1.6)
    ax.text(uav[0] + 0.9 * tx + 0.1 * (1 if tx > 0 else -1) * 1.6, uav[1] + 0.9 * ty - 0.05, "F", color="C3", fontsize=11,
            ha="center")
    ax.plot([uav[0], uav[0]], [uav[1], uav[1] + 0.8], ":", color="C3", lw=0.8)
    up = math.pi / 2
    a_thrust = math.atan2(ty, tx)
    _arc(ax, uav, 0.6, min(up, a_thrust), max(up, a_thrust), "", color="C3")
    ax.text(uav[0] - (0.3 if tx > 0 else -0.3), uav[1] + 0.72, tilt, color="C3", ha="center", fontsize=10)
    # cable and payload
    ax.plot([uav[0], px], [uav[1], py], color="0.35", lw=1.3)
    ax.add_patch(Circle((px, py), 0.13, color="C0"))
    ax.text(px, py - 0.32, "payload", color="C0", ha="center", fontsize=9)
    ax.text(0.5 * (uav[0] + px) + (0.18 if px > 0 else -0.18), 0.5 * (uav[1] + py), "l",
            fontsize=11, ha="center", style="italic")
    ax.plot([uav[0], uav[0]], [uav[1], uav[1] - 1.2], "--", color="0.5", lw=0.8)
    down = -math.pi / 2
    a_cable = math.atan2(py - uav[1], px - uav[0])
    _arc(ax, uav, 0.75, min(down, a_cable), max(down, a_cable), swing, color="C0", dx=-0.28 if px < uav[0] else 0.28,
         dy=-0.12)
    # axes of the model frame
    o = (-1.8, -0.3) if sign > 0 else (1.8, -0.3)
    _arrow(ax, o, (o[0] + sign * 0.7, o[1]))
    _arrow(ax, o, (o[0], o[1] + 0.7))
    ax.text(o[0] + sign * 0.8, o[1] - 0.02, horizontal, ha="center", va="center", fontsize=10)
    ax.text(o[0], o[1] + 0.82, "z", ha="center", va="center", fontsize=10)


def frames_state(out: Path, plt) -> Path:
    from codegen.generator import names
    fig = plt.figure(figsize=(12.5, 4.9))
    gs = fig.add_gridspec(1, 3, width_ratios=[1, 1, 1.35], wspace=0.08)
    _side_view(fig.add_subplot(gs[0]), "x", 1, "theta_l", "theta", -1, 1,
               "side view (x forward, z up)\ntheta_l > 0: payload behind\ntheta > 0: thrust forward")
    _side_view(fig.add_subplot(gs[1]), "y", -1, "phi_l", "phi", 1, -1,
               "seen from behind (y left, z up)\nphi_l > 0: payload left\nphi > 0: thrust right")
    ax = fig.add_subplot(gs[2])
    ax.axis("off")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    snames, sunits = names.filter_state("split")
    lines = [("state x: index, name, unit", "bold")]
    for i, (n, u) in enumerate(zip(snames, sunits)):
        if i == names.NX:
            lines.append((f"  the model's {names.NX} above; with estimator.disturbance = \"split\" (default):", "normal"))
        lines.append((f"{i:>3}  {n:<9} [{u:<5}]  {STATE_MEANING.get(n, '')}", "mono"))
    lines.append(("", "normal"))
    lines.append(("input u:        " + "  ".join(f"{n} [{u}]" for n, u in zip(names.INPUT_NAMES, names.INPUT_UNITS)), "mono"))
    lines.append(("measurement y:  " + "  ".join(names.MEASUREMENT_NAMES) + "  (RTK position, attitude)", "mono"))
    lines.append(("", "normal"))
    lines.append(("model frame M: x forward at the held heading, y left,", "normal"))
    lines.append(("z up (body FLU); PX4's NED / FRD are mapped by the", "normal"))
    lines.append(("adapter: p_M = T p_NED (firmware_module/adapter).", "normal"))
    y, step = 0.98, 0.98 / (len(lines) + 0.5)
    for text, kind in lines:
        ax.text(0.0, y, text, va="top", fontsize=8.6, family="monospace" if kind == "mono" else "sans-serif",
                weight="bold" if kind == "bold" else "normal")
        y -= step
    fig.suptitle("Frames, angles and the state order (codegen/generator/model.py, names.py)", fontsize=11)
    fig.subplots_adjust(left=0.01, right=0.99, top=0.9, bottom=0.02)
    path = out / "frames_state.png"
    fig.savefig(path, dpi=DPI, metadata=METADATA)
    plt.close(fig)
    return path


def _box(ax, x, y, w, h, title, body="", color="C0", fs=8.5):
    from matplotlib.patches import FancyBboxPatch
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.01,rounding_size=0.015",
                                fc=plt_color(color, 0.12), ec=color, lw=1.3))
    ax.text(x + w / 2, y + h - 0.02, title, ha="center", va="top", fontsize=fs + 1, weight="bold")
    if body:
        ax.text(x + w / 2, y + h - 0.075, body, ha="center", va="top", fontsize=fs, linespacing=1.35)


def plt_color(c, alpha):
    from matplotlib.colors import to_rgba
    r, g, b, _ = to_rgba(c)
    return (1 - alpha + alpha * r, 1 - alpha + alpha * g, 1 - alpha + alpha * b)


def pipeline(out: Path, plt) -> Path:
    fig = plt.figure(figsize=(12.5, 5.2))
    ax = fig.add_axes([0, 0, 1, 1])
    ax.axis("off")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    _box(ax, 0.01, 0.52, 0.17, 0.40, "configuration",
         "a TOML file:\nmodel, fcu, estimator,\nmpc, planner\n\ncodegen/configs/*.toml\nor --payload-mass,\n--cable-length", "C2")
    _box(ax, 0.23, 0.40, 0.22, 0.52, "generator",
         "python -m codegen generate\n\nmodel.py: the Lagrangian (CasADi),\nlinearized at hover\n"
         "discrete.py: exact ZOH,\nthe disturbance-augmented model\nkf.py, mpc.py, planner.py:\neach component's tables\n"
         "render.py: Jinja2 templates,\nthe stamp", "C0")
    _box(ax, 0.50, 0.40, 0.19, 0.52, "generated C99",
         "sp_kf.{h,c}, sp_kf_tables.h\nsp_mpc.{h,c}, sp_mpc_tables.h\nsp_plan.{h,c}, sp_plan_tables.h\nsp_linalg.h\n"
         "manifest.json\n\nno heap, no VLAs,\nno recursion;\ncaller-owned memory", "C1")
    _box(ax, 0.75, 0.69, 0.235, 0.27, "host tests, simulation",
         "cffi handles (codegen/host)\nhost_tests/: against references\nsimulate, evaluate, campaign", "C4")
    _box(ax, 0.75, 0.375, 0.235, 0.27, "PX4 module",
         "firmware_module/src/modules/payload_mpc\nin a PX4 tree: make px4_sitl\nEXTERNAL_MODULES_LOCATION=...\n"
         "external mode \"Payload MPC\"", "C3")
    _box(ax, 0.75, 0.06, 0.235, 0.27, "companion computer",
         "CMake package libsp_payload.a\nsp_companion: PX4 over MAVLink\n(offboard attitude setpoints)", "C5")
    _arrow(ax, (0.18, 0.72), (0.23, 0.72), lw=1.6, ms=14)
    _arrow(ax, (0.45, 0.66), (0.50, 0.66), lw=1.6, ms=14)
    for y0, y in ((0.825, 0.825), (0.51, 0.51), (0.42, 0.20)):
        _arrow(ax, (0.69, y0), (0.75, y), lw=1.4, ms=12)
    # the identification loop
    _box(ax, 0.23, 0.05, 0.40, 0.24, "identify from a flight log",
         "python -m codegen identify --log flight.ulg --config my_payload.toml\n--out my_vehicle.toml: the fitted "
         "flight-controller response\n(gain, time constant, dead time per channel) as [fcu]", "C2")
    _arrow(ax, (0.75, 0.44), (0.63, 0.20), lw=1.2, ms=12, linestyle="--")
    _arrow(ax, (0.75, 0.12), (0.63, 0.14), lw=1.2, ms=12, linestyle="--")
    ax.text(0.665, 0.215, "flight\nlogs", ha="center", fontsize=8.5)
    _arrow(ax, (0.23, 0.17), (0.095, 0.52), lw=1.2, ms=12, linestyle="--", connectionstyle="arc3,rad=-0.2")
    ax.text(0.07, 0.30, "regenerate\nwith the fit", ha="center", fontsize=8.5)
    path = out / "pipeline.png"
    fig.savefig(path, dpi=DPI, metadata=METADATA)
    plt.close(fig)
    return path


def module_topics(hpp: Path = MODULE_HPP) -> tuple[list[tuple[str, str]], list[str]]:
    """([(topic, how it is read)], [published topics]) of PayloadMpc.hpp, in its order."""
    subs, pubs = [], []
    for line in hpp.read_text().splitlines():
        m = re.search(r"uORB::(Subscription\w*)\s+_\w+\{(?:this,\s*)?ORB_ID\((\w+)\)(?:,\s*([^}]+))?\}", line)
        if m:
            kind, topic, arg = m.groups()
            how = ("callback: runs the work item" if kind == "SubscriptionCallbackWorkItem"
                   else f"polled every {arg.strip().replace('_s', ' s')}" if kind == "SubscriptionInterval"
                   else "planner task" if "planner task" in line
                   else "before engagement" if "not engaged" in line else "")
            subs.append((topic, how))
        m = re.search(r"uORB::Publication\w*<\w+>\s+_\w+\{ORB_ID\((\w+)\)", line)
        if m:
            pubs.append(m.group(1))
    return subs, pubs


def _shipped_rates() -> tuple[float, float, int]:
    import tomllib
    cfg = tomllib.loads((ROOT / "codegen" / "configs" / "default.toml").read_text())
    stack = int(re.search(r"PLANNER_STACK\s*=\s*(\d+)", MODULE_HPP.read_text()).group(1))
    return cfg["mpc"]["rate"], cfg["planner"]["rate"], stack


def px4_module(out: Path, plt) -> Path:
    subs, pubs = module_topics()
    mpc_rate, plan_rate, stack = _shipped_rates()
    fig = plt.figure(figsize=(12.5, 6.0))
    ax = fig.add_axes([0, 0, 1, 1])
    ax.axis("off")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.text(0.5, 0.975, "payload_mpc: threads and uORB topics (PayloadMpc.hpp / .cpp)", ha="center", va="top",
            fontsize=11, weight="bold")
    _box(ax, 0.34, 0.42, 0.32, 0.48, "work item on nav_and_controllers",
         f"run by each vehicle_local_position ({mpc_rate:g} Hz)\n\nsp_kf_step: the filter\n"
         "sp_mpc_solve: the MPC, on the plan's\ntime-aligned reference\nadapter: frames, thrust, watchdog\n"
         "(HOLD_PLAN, HOVER), the mode protocol", "C0")
    _box(ax, 0.34, 0.05, 0.32, 0.24, "planner task payload_planner",
         f"px4_task_spawn_cmd, {stack:,} B stack,\nbelow the flight stack's priority\n"
         f"sp_plan_solve every {1 / plan_rate:g} s ({plan_rate:g} Hz) from engagement", "C1")
    ax.text(0.5, 0.355, "one mutex, held for copies only:\nplanner input, plan double buffer, frame",
            ha="center", va="center", fontsize=8.5, bbox=dict(fc="white", ec="0.5", lw=0.8))
    _arrow(ax, (0.46, 0.29), (0.46, 0.42), style="<|-|>", lw=1.2)
    _arrow(ax, (0.54, 0.29), (0.54, 0.42), style="<|-|>", lw=1.2)
    # subscriptions on the left
    main_subs = [s for s in subs if s[1] != "planner task"]
    plan_subs = [s for s in subs if s[1] == "planner task"]
    ax.text(0.15, 0.92, "subscribed", ha="center", fontsize=10, weight="bold")
    y0, dy = 0.86, 0.047
    for i, (topic, how) in enumerate(main_subs):
        y = y0 - i * dy
        ax.text(0.29, y + (0.01 if how else 0), topic, ha="right", va="center", fontsize=8.5,
                weight="bold" if how.startswith("callback") else "normal", family="monospace")
        if how:
            ax.text(0.29, y - 0.016, how, ha="right", va="center", fontsize=7.5, color="0.3")
        _arrow(ax, (0.295, y), (0.34, min(max(y, 0.45), 0.88)), lw=0.8, ms=8, color="0.4")
    for j, (topic, _) in enumerate(plan_subs):
        y = 0.17 - j * dy
        ax.text(0.29, y, topic, ha="right", va="center", fontsize=8.5, family="monospace")
        _arrow(ax, (0.295, y), (0.34, y), lw=0.8, ms=8, color="0.4")
    # publications on the right
    ax.text(0.84, 0.92, "published", ha="center", fontsize=10, weight="bold")
    what = {"vehicle_attitude_setpoint": "while engaged: the attitude and thrust set point",
            "payload_mpc_status": "engaged, fallback, statuses, references (for the log)"}
    for i, topic in enumerate(pubs):
        y = y0 - i * 0.07
        ax.text(0.71, y + (0.012 if topic in what else 0), topic, ha="left", va="center", fontsize=8.5,
                family="monospace", weight="bold" if topic in what else "normal")
        if topic in what:
            ax.text(0.71, y - 0.02, what[topic], ha="left", va="center", fontsize=7.8, color="0.3")
        _arrow(ax, (0.66, min(max(y, 0.45), 0.88)), (0.705, y), lw=0.8, ms=8, color="0.4")
    ax.text(0.71, y0 - len(pubs) * 0.07 - 0.01, "register / unregister, arming_check_reply and\nsetpoint_config: "
            "the external-mode protocol\nwith Commander", ha="left", va="top", fontsize=8, color="0.3")
    path = out / "px4_module.png"
    fig.savefig(path, dpi=DPI, metadata=METADATA)
    plt.close(fig)
    return path


FIGURES = {"frames_state": frames_state, "pipeline": pipeline, "px4_module": px4_module}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m codegen.devtools.docfigures", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "figures", help="folder of the PNGs (docs/figures)")
    p.add_argument("--only", choices=sorted(FIGURES), action="append", help="draw only these")
    a = p.parse_args(argv)
    plt = _plt()
    a.out.mkdir(parents=True, exist_ok=True)
    for name in a.only or FIGURES:
        print(f"wrote {FIGURES[name](a.out, plt)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
