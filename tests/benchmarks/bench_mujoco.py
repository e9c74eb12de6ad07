"""MuJoCo benchmark: the MuJoCo platform (evrr_control.sim_mujoco.MujocoPlant) against the
project's plant (PlatformPlant), on the same work, in one run.

python -m tests.benchmarks.bench_mujoco [--out results/bench_mujoco.json] [--bursts 3]
    [--repeat 3] [--substeps 5,10]

The work: physics_crosscheck's open-loop burst from q2_0 = -2.27 rad (Iq = 92 A within the
motor's envelope until take-off, then ballistic to the apex: ~500 control periods of 1 ms,
stance and flight), --bursts times per run, interleaved between the engines so that both see
the same machine load; best of --repeat runs.  Reported per engine: control periods (1 ms
steps) per CPU second and per wall second, the real-time factor (simulated seconds per
second; >= 1: faster than real time, what the 1 kHz simulated drive needs), and for MuJoCo
its substeps (mj_step calls) per second, at each --substeps setting (the default 5 first).
A bare mj_step rate of the same model without this plant's callback (RK4, no forces) shows
what the Python side of a substep costs.  No ROS.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from evrr_control.model.plant import PlatformPlant  # noqa: E402
from evrr_control.platform_params import default_platform  # noqa: E402
from evrr_control.sim_mujoco.burst import run_burst  # noqa: E402
from evrr_control.sim_mujoco.plant import DEFAULT_SUBSTEPS, MujocoPlant  # noqa: E402

from tests.benchmarks.cli_types import int_list, positive_int  # noqa: E402

Q2_0 = -2.27


def _bursts(plant, motor, n: int) -> tuple[int, float, float]:
    """(control periods, wall s, CPU s) of n bursts."""
    w0, c0 = time.perf_counter(), time.process_time()
    periods = sum(len(run_burst(plant, motor, Q2_0)["t"]) - 1 for _ in range(n))
    return periods, time.perf_counter() - w0, time.process_time() - c0


def _rates(periods: int, wall: float, cpu: float, dt: float) -> dict:
    return {"periods": periods, "wall_s": wall, "cpu_s": cpu,
            "periods_per_cpu_s": periods / cpu, "periods_per_wall_s": periods / wall,
            "real_time_factor_cpu": periods * dt / cpu,
            "real_time_factor_wall": periods * dt / wall}


def bare_mj_step_rate(plant: MujocoPlant, n: int = 20000) -> dict:
    """mj_step of the same compiled model, no callback (no drive, rotor or friction forces)."""
    import mujoco

    m, d = plant.model, plant.data
    plant.reset(Q2_0)
    mujoco.set_mjcb_control(None)
    c0 = time.process_time()
    for _ in range(n):
        mujoco.mj_step(m, d)
    cpu = time.process_time() - c0
    return {"steps": n, "cpu_s": cpu, "steps_per_cpu_s": n / cpu,
            "integrator": plant.integrator, "timestep_s": float(m.opt.timestep)}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("results/bench_mujoco.json"))
    p.add_argument("--bursts", type=positive_int(1000), default=3,
                   help="bursts per run and engine")
    p.add_argument("--repeat", type=positive_int(100), default=3,
                   help="best of N (interleaved) runs")
    p.add_argument("--substeps", type=int_list(1, 1000), default=(DEFAULT_SUBSTEPS, 10),
                   help="MuJoCo substeps per 1 ms period to measure, comma-separated "
                        f"(default {DEFAULT_SUBSTEPS},10)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    substeps = list(args.substeps)
    import mujoco

    pf = default_platform()
    engines = {"plant": PlatformPlant(pf.leg, pf.transmission, pf.motor, pf.plant_params)}
    for n in substeps:
        engines[f"mujoco_{n}"] = MujocoPlant.from_platform(pf, substeps=n)
    runs: dict[str, list[tuple[int, float, float]]] = {k: [] for k in engines}
    for _ in range(args.repeat):  # interleaved: every engine sees the same load
        for name, plant in engines.items():
            runs[name].append(_bursts(plant, pf.motor, args.bursts))
    doc_engines = {}
    for name, rs in runs.items():
        periods = rs[0][0]
        best = _rates(periods, min(r[1] for r in rs), min(r[2] for r in rs), 1e-3)
        best["runs_wall_cpu_s"] = [[r[1], r[2]] for r in rs]
        plant = engines[name]
        if isinstance(plant, MujocoPlant):
            best["substeps_per_period"] = plant.substeps
            best["mj_steps_per_cpu_s"] = best["periods_per_cpu_s"] * plant.substeps
            best["integrator"] = plant.integrator
        else:
            best["substeps_per_period"] = pf.plant_params.substeps
            best["integrator"] = ("RK4 (own, numba-compiled kernel)" if plant.compiled
                                  else "RK4 (own, pure Python floats)")
        doc_engines[name] = best
    default = f"mujoco_{substeps[0]}"
    plant_rate = doc_engines["plant"]["periods_per_cpu_s"]
    doc = {
        "benchmark": "bench_mujoco",
        "work": f"physics_crosscheck burst from q2_0 = {Q2_0} rad to the apex, "
                f"{args.bursts} per run, best of {args.repeat} interleaved runs",
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "numpy": np.__version__,
                    "mujoco": mujoco.__version__, "load_average_1m": os.getloadavg()[0]},
        "engines": doc_engines,
        "bare_mj_step": bare_mj_step_rate(engines[default]),
        "comparison": {"default_mujoco": default,
                       "plant_over_mujoco_cpu": plant_rate
                       / doc_engines[default]["periods_per_cpu_s"]},
        "notes": ("Rates per CPU second of this process (wall rates too; the machine is "
                  "shared). A MuJoCo period is substeps x (armature update + RK4 mj_step, "
                  "whose four stages each call this plant's Python force callback) + one "
                  "mj_forward for the report; the project's plant is plain-float RK4 with "
                  "10 substeps."),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    for name, e in doc_engines.items():
        print(f"{name:<10} {e['periods_per_cpu_s']:8.0f} periods/CPU-s, real-time factor "
              f"{e['real_time_factor_cpu']:.2f} (CPU) / {e['real_time_factor_wall']:.2f} (wall)"
              + (f", {e['mj_steps_per_cpu_s']:.0f} mj_step/CPU-s" if "mj_steps_per_cpu_s" in e
                 else ""))
    print(f"bare mj_step (no callback): {doc['bare_mj_step']['steps_per_cpu_s']:.0f}/CPU-s; "
          f"plant / {default}: {doc['comparison']['plant_over_mujoco_cpu']:.1f}x")
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
