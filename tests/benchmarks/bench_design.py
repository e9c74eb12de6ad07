"""Design benchmark: batch (numpy) vs plain-Python simulateJump, and the full design study.

python -m tests.benchmarks.bench_design [--out results/bench_design.json]
    [--study config/design_study_fullscale.yaml] [--reference-designs 150]
    [--repeat 3] [--seed 0]

1. Throughput, both in this run on the same designs: simulate_jump_batch over the study's
   whole EVRR-K grid at every initial angle (33201 designs for the full-scale study) against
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
from evrr_control.model.takeoff import (  # noqa: E402
    simulate_jump_batch,
    simulate_jump_scalar_reference,
)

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

    def batch_run():
        return simulate_jump_batch(designs, study.leg, study.motor, q2_0, **kw)

    def reference_run():
        return [simulate_jump_scalar_reference(p, study.leg, study.motor, float(q2_0[i]), **kw)
                for p, i in zip(sample_params, sample, strict=True)]

    # interleaved, so that both see the same machine load
    b_runs, r_runs = [], []
    batch = refs = None
    for _ in range(repeat):
        batch, *_, b = _timed(batch_run)
        refs, *_, r = _timed(reference_run)
        b_runs += b
        r_runs += r
    b_wall, b_cpu = min(x[0] for x in b_runs), min(x[1] for x in b_runs)
    r_wall, r_cpu = min(x[0] for x in r_runs), min(x[1] for x in r_runs)
    diff = max(abs(r.height - batch["height"][i]) for r, i in zip(refs, sample, strict=True))
    same_status = all(r.status == batch["status"][i] for r, i in zip(refs, sample, strict=True))
    n, m = len(designs), len(sample)
    batch_rate, ref_rate = n / b_cpu, m / r_cpu
    return {
        "designs": n, "dt_s": study.dt, "repeats": repeat,
        "batch": {"designs": n, "wall_s": b_wall, "cpu_s": b_cpu,
                  "designs_per_cpu_s": batch_rate, "designs_per_wall_s": n / b_wall,
                  "runs_wall_cpu_s": b_runs},
        "reference": {"designs": m, "wall_s": r_wall, "cpu_s": r_cpu,
                      "designs_per_cpu_s": ref_rate, "designs_per_wall_s": m / r_wall,
                      "runs_wall_cpu_s": r_runs,
                      "sample": "uniform random sample of the same designs (seeded)"},
        "ratio_cpu": batch_rate / ref_rate,
        "ratio_wall": (n / b_wall) / (m / r_wall),
        "target_ratio": TARGET_RATIO,
        "meets_ratio_target": bool(batch_rate / ref_rate >= TARGET_RATIO),
        "check": {"max_abs_height_difference_m": diff, "same_status": same_status},
    }


def bench_study(study) -> dict:
    result, wall, cpu, _ = _timed(lambda: run_study(study, progress=False))
    return {
        "wall_s": wall, "cpu_s": cpu, "phases_s": result.timings,
        "target_s": TARGET_STUDY_S, "meets_target": bool(wall < TARGET_STUDY_S),
        "resolution": {"r_mm": study.r.step / MM, "S0_mm": study.S0.step / MM,
                       "delta_theta_deg": study.delta_theta.step / DEG, "k": study.k.step},
        "grid_designs": result.grid_designs,
        "method": ("every grid design of both types at every initial angle simulated by "
                   "simulate_jump_batch at the study's resolution (no coarse pass), then a "
                   "bounded Nelder-Mead (EVRR-K) / bounded scalar search (FRR-K) from the "
                   "best grid design"),
        "refinement_evaluations": {f"{a.q2_0:.4f}": {"EVRR-K": a.evrr.evaluations,
                                                     "FRR-K": a.frr.evaluations}
                                   for a in result.angles},
        "results": [{"q2_0_rad": a.q2_0,
                     "evrr_height_m": a.evrr.height, "frr_height_m": a.frr.height,
                     "improvement_percent": a.improvement_percent} for a in result.angles],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("results/bench_design.json"))
    p.add_argument("--study", type=Path, default=REPO / "config" / "design_study_fullscale.yaml")
    p.add_argument("--reference-designs", type=int, default=150)
    p.add_argument("--repeat", type=int, default=3, help="best of N (interleaved) runs")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    study = load_study(args.study)
    throughput = bench_throughput(study, args.reference_designs, args.seed, args.repeat)
    full = bench_study(study)
    doc = {
        "benchmark": "bench_design", "study": str(args.study),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "numpy": np.__version__,
                    "load_average_1m": os.getloadavg()[0]},
        "throughput": throughput, "full_study": full,
        "notes": ("Rates per CPU second of this process (shared 2-core machine); the batch "
                  "hands the last <= 32 designs of each chunk to the same scalar loop as the "
                  "reference (numpy per-call overhead would dominate there)."),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    t = throughput
    print(f"batch {t['batch']['designs_per_cpu_s']:.0f} designs/CPU-s, reference "
          f"{t['reference']['designs_per_cpu_s']:.1f} designs/CPU-s: ratio "
          f"{t['ratio_cpu']:.1f}x (wall {t['ratio_wall']:.1f}x, target >= {TARGET_RATIO:g}x)")
    print(f"full study: {full['wall_s']:.1f} s wall (target < {TARGET_STUDY_S:g} s), "
          f"{full['grid_designs']} grid designs")
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
