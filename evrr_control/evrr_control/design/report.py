"""The optimizer's results as a text table and a JSON document (never a NaN: a type that cannot
jump at an angle is reported as such, with the reason)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from ..model import BallScrewParams, FixedRatioParams
from .optimize import EVRR, FRR, AngleResult, DesignOutcome, StudyResult, flexion_deg
from .study import DEG, MM, DesignStudy, GridRange


# ------------------------------------------------------------------------------------ table
def format_table(result: StudyResult) -> str:
    """Per initial angle: best EVRR-K (r, S0, delta_theta) and H, best FRR-K k and H, gain."""
    stage = "refined" if result.refined else "grid"
    head = (f"{'q2_0 rad (flexion)':<20} | {EVRR + ' r mm':>12} {'S0 mm':>7} {'dth deg':>7} "
            f"{'H m':>7} | {FRR + ' k':>9} {'H m':>7} | {'EVRR vs FRR':>11}")
    lines = [f"Design study '{result.study.name}' ({stage} optimum; grid: "
             f"{_resolution(result.study)})", head, "-" * len(head)]
    for a in result.angles:
        lines.append(_row(a.q2_0, a.evrr, a.frr, a.improvement_percent))
    notes = _bound_notes(result.angles)
    if result.refined:
        lines += ["", "Grid optimum (study resolution):", head, "-" * len(head)]
        lines += [_row(a.q2_0, a.evrr_grid, a.frr_grid, a.grid_improvement_percent)
                  for a in result.angles]
    if notes:
        lines += ["", *notes]
    t = result.timings
    lines += ["", f"{result.grid_designs[EVRR]} EVRR-K + {result.grid_designs[FRR]} FRR-K grid "
              f"designs simulated in {t['grid']:.1f} s; refinement {t['refine']:.1f} s; "
              f"total {t['total']:.1f} s"]
    return "\n".join(lines)


def _row(q2_0: float, evrr: DesignOutcome, frr: DesignOutcome, gain: float | None) -> str:
    left = f"{q2_0:<8.4f} ({flexion_deg(q2_0):5.1f} deg)"
    if evrr.can_jump and isinstance(evrr.params, BallScrewParams):
        p = evrr.params
        e = (f"{p.r / MM:12.2f} {p.S0 / MM:7.2f} {p.delta_theta / DEG:7.2f} "
             f"{evrr.height:7.4f}")
    else:
        e = f"{'cannot jump':>36}"
    if frr.can_jump and isinstance(frr.params, FixedRatioParams):
        f = f"{frr.params.k:9.2f} {frr.height:7.4f}"
    else:
        f = f"{'cannot jump':>17}"
    g = f"{gain:+10.1f} %" if gain is not None else f"{'n/a':>12}"
    return f"{left:<20} | {e} | {f} | {g}"


def _resolution(study: DesignStudy) -> str:
    return (f"r {study.r.step / MM:g} mm, S0 {study.S0.step / MM:g} mm, "
            f"delta_theta {study.delta_theta.step / DEG:g} deg, k {study.k.step:g}")


def _bound_notes(angles: list[AngleResult]) -> list[str]:
    notes = []
    for a in angles:
        for o in (a.evrr, a.frr):
            if o.at_bounds:
                notes.append(f"note: at q2_0 = {a.q2_0:.4f} the best {o.kind} sits on its "
                             f"search range ({', '.join(o.at_bounds)})")
            if not o.can_jump:
                notes.append(f"note: at q2_0 = {a.q2_0:.4f} no {o.kind} design can jump: "
                             f"{o.reason}")
    return notes


# ------------------------------------------------------------------------------------- JSON
def result_to_dict(result: StudyResult) -> dict[str, Any]:
    """A JSON-ready document of the study and its results (SI units, plus mm/deg copies)."""
    s = result.study
    return {
        "study": study_to_dict(s),
        "grid_designs": dict(result.grid_designs),
        "refined": result.refined,
        "timings_s": {k: round(v, 4) for k, v in result.timings.items()},
        "results": [{
            "q2_0_rad": a.q2_0,
            "flexion_deg": flexion_deg(a.q2_0),
            "evrr": outcome_to_dict(a.evrr),
            "frr": outcome_to_dict(a.frr),
            "improvement_percent": _finite(a.improvement_percent),
            "evrr_grid": outcome_to_dict(a.evrr_grid),
            "frr_grid": outcome_to_dict(a.frr_grid),
            "grid_improvement_percent": _finite(a.grid_improvement_percent),
            "cannot_jump_counts": a.cannot_jump,
        } for a in result.angles],
    }


def study_to_dict(s: DesignStudy) -> dict[str, Any]:
    def rng(r: GridRange, unit: str, scale: float) -> dict[str, Any]:
        return {"min": r.min, "max": r.max, "step": r.step, "points": len(r),
                f"min_{unit}": r.min / scale, f"max_{unit}": r.max / scale,
                f"step_{unit}": r.step / scale}

    return {
        "name": s.name, "source": s.source,
        "leg": {"l1": s.leg.l1, "l2": s.leg.l2, "m1": s.leg.m1, "m2": s.leg.m2, "m3": s.leg.m3,
                "a1": s.leg.com_offsets[0], "a2": s.leg.com_offsets[1]},
        "motor": dataclasses.asdict(s.motor),
        "screw_lead_m": s.screw_lead,
        "initial_angles_rad": list(s.initial_angles),
        "r_m": rng(s.r, "mm", MM), "S0_m": rng(s.S0, "mm", MM),
        "delta_theta_rad": rng(s.delta_theta, "deg", DEG), "k": rng(s.k, "1", 1.0),
        "simulation": {"dt_s": s.dt, "t_max_s": s.t_max, "takeoff_angle_rad": s.q2_takeoff,
                       "gravity_m_s2": s.g, "screening_dtype": s.screening_dtype},
        "refine": {"enabled": s.refine, "max_evaluations": s.max_evaluations},
    }


def outcome_to_dict(o: DesignOutcome) -> dict[str, Any]:
    params: dict[str, Any] | None = None
    if isinstance(o.params, BallScrewParams):
        p = o.params
        params = {"r_m": p.r, "S0_m": p.S0, "Q_m": p.Q, "delta_theta_rad": p.delta_theta,
                  "r_mm": p.r / MM, "S0_mm": p.S0 / MM, "delta_theta_deg": p.delta_theta / DEG}
    elif isinstance(o.params, FixedRatioParams):
        params = {"k": o.params.k}
    return {
        "kind": o.kind, "can_jump": o.can_jump, "params": params,
        "height_m": o.height if o.can_jump else None,
        "w_takeoff_J": o.w_takeoff if o.can_jump else None,
        "t_takeoff_s": o.t_takeoff if o.can_jump else None,
        "q2_takeoff_rad": o.q2_takeoff if o.can_jump else None,
        "reason": o.reason, "stage": o.stage, "at_bounds": list(o.at_bounds),
        "evaluations": o.evaluations,
    }


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def write_json(doc: dict[str, Any], path: str | Path) -> Path:
    """Write a JSON document; refuses NaN/inf (allow_nan=False)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return p
