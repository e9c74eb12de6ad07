"""Design benchmark: batch (numpy) vs plain-Python simulateJump, and the full design study.

python -m tests.benchmarks.bench_design [--out results/bench_design.json]
    [--study config/design_study_fullscale.yaml] [--reference-designs 150]
    [--repeat 3] [--seed 0]

1. Throughput, all in this run on the same designs: simulate_jump_batch (float64, its
   default, and float32, the optimizer's screening precision) over the study's whole EVRR-K
   grid at every initial angle (33201 designs for the full-scale study) against
   simulate_jump_scalar_reference (plain Python floats + math) on a random sample of those
   designs.  Rates are designs per CPU second of this process, best of --repeat interleaved
   runs (the machine is shared; wall rates are reported too).  The sample's batch and
   reference results must agree (checked).  Target: ratio >= 50.
2. The full study at the study file's own resolution (for the full-scale study 1 mm / 5 mm /
   1 deg / integer k): every grid design simulated (no coarse pass), then the local
   refinement; wall time, target < 60 s.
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

from evrr_control.design.optimize import _tile, evrr_grid, run_study  # noqa: E402
from evrr_control.design.study import DEG, MM, load_study  # noqa: E402
from evrr_control.model.takeoff import simulate_jump_scalar_reference  # noqa: E402
from evrr_control.model.takeoff_batch import simulate_jump_batch  # noqa: E402

from tests.benchmarks.cli_types import int_range, positive_int  # noqa: E402

TARGET_RATIO = 50.0
TARGET_STUDY_S = 60.0


def _timed(fn, repeat: int = 1):
    """(result, best wall s, best CPU s, all runs) over `repeat` runs (noisy shared machine)."""
    runs = []
    out = None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        runs.append((time.perf_counter() - w0, time.process_time() - c0))
    return out, min(r[0] for r in runs), min(r[1] for r in runs), runs


def bench_throughput(study, n_ref: int, seed: int, repeat: int) -> dict:
    grid = evrr_grid(study)
    angles = np.asarray(study.initial_angles)
    designs = _tile(grid, angles.size)
    q2_0 = np.repeat(angles, len(grid))
    kw = {"dt": study.dt, "t_max": study.t_max, "q2_takeoff": study.q2_takeoff, "g": study.g}
    rng = np.random.default_rng(seed)
    sample = rng.choice(len(designs), size=min(n_ref, len(designs)), replace=False)
    sample_params = [designs.params(int(i)) for i in sample]

    def batch_run(dtype):
        return lambda: simulate_jump_batch(designs, study.leg, study.motor, q2_0, dtype=dtype,
                                           **kw)

    def reference_run():
        return [simulate_jump_scalar_reference(p, study.leg, study.motor, float(q2_0[i]), **kw)
                for p, i in zip(sample_params, sample, strict=True)]

    # interleaved, so that all three see the same machine load
    runs: dict[str, list] = {"float64": [], "float32": [], "reference": []}
    results: dict[str, object] = {}
    for _ in range(repeat):
        for name, fn in (("float64", batch_run(np.float64)), ("float32", batch_run(np.float32)),
                         ("reference", reference_run)):
            results[name], *_, r = _timed(fn)
            runs[name] += r
    best = {k: (min(x[0] for x in v), min(x[1] for x in v)) for k, v in runs.items()}
    refs = results["reference"]
    n, m = len(designs), len(sample)
    ref_rate_cpu, ref_rate_wall = m / best["reference"][1], m / best["reference"][0]
    doc = {
        "designs": n, "dt_s": study.dt, "repeats": repeat,
        "reference": {"designs": m, "wall_s": best["reference"][0],
                      "cpu_s": best["reference"][1], "designs_per_cpu_s": ref_rate_cpu,
                      "designs_per_wall_s": ref_rate_wall, "runs_wall_cpu_s": runs["reference"],
                      "sample": "uniform random sample of the same designs (seeded)"},
        "target_ratio": TARGET_RATIO,
    }
    for name in ("float64", "float32"):
        batch = results[name]
        wall, cpu = best[name]
        diff = max(abs(r.height - batch["height"][i]) for r, i in zip(refs, sample, strict=True))
        doc[f"batch_{name}"] = {
            "designs": n, "wall_s": wall, "cpu_s": cpu, "designs_per_cpu_s": n / cpu,
            "designs_per_wall_s": n / wall, "runs_wall_cpu_s": runs[name],
            "ratio_cpu": (n / cpu) / ref_rate_cpu, "ratio_wall": (n / wall) / ref_rate_wall,
            "meets_ratio_target": bool((n / cpu) / ref_rate_cpu >= TARGET_RATIO),
            "check_vs_reference": {
                "max_abs_height_difference_m": diff,
                "same_status": all(r.status == batch["status"][i]
                                   for r, i in zip(refs, sample, strict=True))},
        }
    return doc


def bench_study(study) -> dict:
    result, wall, cpu, _ = _timed(lambda: run_study(study, progress=False))
    return {
        "wall_s": wall, "cpu_s": cpu, "phases_s": result.timings,
        "target_s": TARGET_STUDY_S, "meets_target": bool(wall < TARGET_STUDY_S),
        "resolution": {"r_mm": study.r.step / MM, "S0_mm": study.S0.step / MM,
                       "delta_theta_deg": study.delta_theta.step / DEG, "k": study.k.step},
        "grid_designs": result.grid_designs,
        "method": ("every grid design of both types at every initial angle simulated by "
                   "simulate_jump_batch at the study's resolution (no coarse pass; "
                   f"screening precision {study.screening_dtype}, the best candidates "
                   "re-simulated in float64), then a bounded Nelder-Mead (EVRR-K) / bounded "
                   "scalar search (FRR-K) from the best grid design, in float64"),
        "refinement_evaluations": {f"{a.q2_0:.4f}": {"EVRR-K": a.evrr.evaluations,
                                                     "FRR-K": a.frr.evaluations}
                                   for a in result.angles},
        "results": [{"q2_0_rad": a.q2_0,
                     "evrr_height_m": a.evrr.height, "frr_height_m": a.frr.height,
                     "improvement_percent": a.improvement_percent} for a in result.angles],
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("results/bench_design.json"))
    p.add_argument("--study", type=Path, default=REPO / "config" / "design_study_fullscale.yaml")
    p.add_argument("--reference-designs", type=positive_int(1_000_000), default=150,
                   help="designs the scalar reference simulates (a sample of the grid)")
    p.add_argument("--repeat", type=positive_int(100), default=3,
                   help="best of N (interleaved) runs")
    p.add_argument("--seed", type=int_range(0), default=0)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    study = load_study(args.study)
    throughput = bench_throughput(study, args.reference_designs, args.seed, args.repeat)
    full = bench_study(study)
    doc = {
        "benchmark": "bench_design", "study": str(args.study),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "numpy": np.__version__,
                    "load_average_1m": os.getloadavg()[0]},
        "throughput": throughput, "full_study": full,
        "notes": ("Rates per CPU second of this process, best of the interleaved repeats "
                  "(shared 2-core machine, other processes running). The batch hands its last "
                  "<= 32 designs in stance to the same scalar loop as the reference (numpy "
                  "per-call overhead would dominate there). float64 is simulate_jump_batch's "
                  "default; the optimizer screens its grid in float32 and re-simulates the "
                  "candidates in float64."),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    t = throughput
    for name in ("float64", "float32"):
        b = t[f"batch_{name}"]
        print(f"batch ({name}) {b['designs_per_cpu_s']:.0f} designs/CPU-s vs reference "
              f"{t['reference']['designs_per_cpu_s']:.1f}: ratio {b['ratio_cpu']:.1f}x "
              f"(wall {b['ratio_wall']:.1f}x; target >= {TARGET_RATIO:g}x), max |dH| vs "
              f"reference {b['check_vs_reference']['max_abs_height_difference_m']:.1e} m")
    print(f"full study: {full['wall_s']:.1f} s wall (target < {TARGET_STUDY_S:g} s), "
          f"{full['grid_designs']} grid designs")
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
