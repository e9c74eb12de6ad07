"""The design optimizer: Algorithm 1 of the paper (grid search for the largest take-off energy)
followed by a local refinement, for the EVRR-K (r, S0, delta_theta) and the FRR-K (k), at every
initial angle of a study.

1. Grid: every grid design of both types at every initial angle, simulated together by
   model.takeoff_batch.simulate_jump_batch (explosive control, the paper's simplified model).  For a
   fixed leg, H = W_takeoff / (M g) - y_CoM,s, so maximizing H is maximizing W_takeoff.
   With simulation.screening_dtype = float32 (the default) the grid is screened in single
   precision (about twice as fast, heights within ~2e-5 m) and the best candidates are then
   simulated again in float64; every reported number is float64.
2. Refinement (optional): from the best grid design, a bounded Nelder-Mead on (r, S0,
   delta_theta) measured in grid steps (EVRR-K), a bounded scalar search on k over the two
   neighbouring grid cells (FRR-K).  The refined design is kept only if it is higher than the
   grid's best; the report gives both.

Designs that cannot jump are counted with their reasons, never given a height.
"""

from __future__ import annotations

import math
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np
from scipy import optimize as sciopt

from ..model import BallScrewParams, FixedRatioParams
from ..model.takeoff import status_reason
from ..model.takeoff_batch import DesignBatch, simulate_jump_batch
from .study import DesignStudy, GridRange, check_work

EVRR = "EVRR-K"
FRR = "FRR-K"
SCREEN_MARGIN = 1e-4  # m: float32 screening heights are within ~2e-5 m of float64
SCREEN_MIN = 8  # designs re-simulated in float64 after a float32 screening, at least
# The grid is simulated in slices of about this many design-steps (~1 s here), so progress and
# its ETA come at least that often; slices of 4096-65536 designs cost no more than one batch.
SLICE_WORK = 2**25
SLICE_DESIGNS = (4096, 65536)


@dataclass
class DesignOutcome:
    """The best design of one type at one initial angle (SI units)."""

    kind: str
    q2_0: float
    can_jump: bool
    params: BallScrewParams | FixedRatioParams | None
    height: float  # m; 0 when nothing can jump
    w_takeoff: float  # J
    t_takeoff: float  # s
    q2_takeoff: float  # rad
    reason: str  # how it took off, or why nothing of this type can jump
    stage: str  # "grid" or "refined"
    at_bounds: tuple[str, ...] = ()  # e.g. ("S0=min",): the optimum sits on the search range
    evaluations: int = 0  # simulations spent (grid designs at this angle, or refinement)


@dataclass
class AngleResult:
    q2_0: float
    evrr_grid: DesignOutcome
    frr_grid: DesignOutcome
    evrr: DesignOutcome  # refined (or the grid's best if refinement is off / no better)
    frr: DesignOutcome
    cannot_jump: dict[str, dict[str, int]] = field(default_factory=dict)  # kind -> reason -> n

    @property
    def improvement_percent(self) -> float | None:
        return improvement(self.evrr, self.frr)

    @property
    def grid_improvement_percent(self) -> float | None:
        return improvement(self.evrr_grid, self.frr_grid)


@dataclass
class StudyResult:
    study: DesignStudy
    angles: list[AngleResult]
    grid_designs: dict[str, int]  # simulated per type (all angles)
    refined: bool
    timings: dict[str, float]  # s: grid, refine, total


def improvement(evrr: DesignOutcome, frr: DesignOutcome) -> float | None:
    """EVRR-K height over FRR-K height, in % (None when one of them cannot jump)."""
    if not (evrr.can_jump and frr.can_jump) or frr.height <= 0.0:
        return None
    return 100.0 * (evrr.height / frr.height - 1.0)


# ------------------------------------------------------------------------------ evaluation
class Simulator:
    """simulate_jump_batch with the study's leg, motor and settings."""

    def __init__(self, study: DesignStudy) -> None:
        self.study = study
        self.calls = 0

    def run(self, designs: DesignBatch, q2_0: np.ndarray | float,
            dtype: type = np.float64) -> dict[str, np.ndarray]:
        s = self.study
        self.calls += len(designs)
        return simulate_jump_batch(designs, s.leg, s.motor, q2_0, dt=s.dt, t_max=s.t_max,
                                   q2_takeoff=s.q2_takeoff, g=s.g, dtype=dtype)

    def height(self, design: BallScrewParams | FixedRatioParams, q2_0: float) -> float:
        res = self.run(DesignBatch.from_params([design]), q2_0)
        return float(res["height"][0])


# ------------------------------------------------------------------------------ progress
class Progress:
    """A phase's progress with elapsed time and an ETA from the rate so far, on stderr (never
    stdout: the table and JSON path stay clean). One line per update; on a terminal the line
    is rewritten in place."""

    def __init__(self, label: str, total: int, unit: str, *, enabled: bool = True,
                 stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.label, self.total, self.unit = label, max(0, int(total)), unit
        self.enabled = enabled and self.total > 0
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        self.done = 0
        self.t0 = clock()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        if self.enabled:
            self._write(f"optimize: {label}: 0/{self.total} {unit}, ETA after the first update")

    def update(self, n: int) -> None:
        self.done = min(self.total, self.done + int(n))
        if not self.enabled:
            return
        elapsed = self.clock() - self.t0
        left = self.total - self.done
        eta = elapsed / self.done * left if self.done else math.inf
        self._write(f"optimize: {self.label}: {self.done}/{self.total} {self.unit} "
                    f"({100.0 * self.done / self.total:.0f} %), {format_duration(elapsed)} "
                    f"elapsed, ETA {format_duration(eta)}")

    def close(self) -> None:
        if self.enabled and self._tty:
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write(self, line: str) -> None:
        self.stream.write(f"\r{line}\x1b[K" if self._tty else line + "\n")
        self.stream.flush()


def format_duration(seconds: float) -> str:
    """1.2 s, 3 min 20 s, 2 h 05 min; '?' when not known."""
    if not math.isfinite(seconds):
        return "?"
    if seconds < 60.0:
        return f"{seconds:.1f} s"
    m, sec = divmod(round(seconds), 60)
    if m < 60:
        return f"{m} min {sec:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


def slice_designs(study: DesignStudy) -> int:
    """Designs per grid slice: about SLICE_WORK design-steps, within SLICE_DESIGNS."""
    lo, hi = SLICE_DESIGNS
    return int(min(hi, max(lo, SLICE_WORK // study.time_steps)))


def _slice(designs: DesignBatch, start: int, stop: int) -> DesignBatch:
    return DesignBatch(designs.kind, *(getattr(designs, a)[start:stop]
                                       for a in ("r", "S0", "Q", "delta_theta", "k")))


def evrr_grid(study: DesignStudy) -> DesignBatch:
    """All EVRR-K grid designs, r slowest, delta_theta fastest."""
    r, s0, dth = np.meshgrid(study.r.values(), study.S0.values(), study.delta_theta.values(),
                             indexing="ij")
    return DesignBatch.ball_screw(r.ravel(), s0.ravel(), study.screw_lead, dth.ravel())


def frr_grid(study: DesignStudy) -> DesignBatch:
    return DesignBatch.fixed_ratio(study.k.values())


def _tile(designs: DesignBatch, n: int) -> DesignBatch:
    return DesignBatch(designs.kind, *(np.tile(getattr(designs, a), n)
                                       for a in ("r", "S0", "Q", "delta_theta", "k")))


def _outcome(kind: str, q2_0: float, designs: DesignBatch, res: dict[str, np.ndarray],
             offset: int, n: int, study: DesignStudy, sim: Simulator,
             screened: bool) -> tuple[DesignOutcome, dict[str, int]]:
    """The best of res[offset: offset + n] and the cannot-jump reasons of that slice.

    After a float32 screening pass the candidates within SCREEN_MARGIN of the best screened
    height (at least SCREEN_MIN designs) are simulated again in float64, and the best of those
    is the grid's optimum; its reported numbers are the float64 ones."""
    sl = slice(offset, offset + n)
    heights = np.where(res["can_jump"][sl], res["height"][sl], -np.inf)
    failures = Counter(status_reason(int(s)) for s, ok in
                       zip(res["status"][sl], res["can_jump"][sl], strict=True) if not ok)
    if not np.isfinite(heights).any():
        reason = failures.most_common(1)[0][0] if failures else "no designs"
        return DesignOutcome(kind, q2_0, False, None, 0.0, 0.0, 0.0, q2_0, reason, "grid",
                             evaluations=n), dict(failures)
    if screened:
        order = np.argsort(heights)[::-1]
        n_cand = max(SCREEN_MIN, int(np.sum(heights >= heights[order[0]] - SCREEN_MARGIN)))
        cand = order[:n_cand][np.isfinite(heights[order[:n_cand]])]
        sub = DesignBatch(designs.kind, *(getattr(designs, a)[cand]
                                          for a in ("r", "S0", "Q", "delta_theta", "k")))
        exact = sim.run(sub, q2_0)
        best = int(np.argmax(np.where(exact["can_jump"], exact["height"], -np.inf)))
        i, res, j = int(cand[best]), exact, best
    else:
        i = int(np.argmax(heights))
        j = offset + i
    params = designs.params(i)
    out = DesignOutcome(kind, q2_0, True, params, float(res["height"][j]),
                        float(res["w_takeoff"][j]), float(res["t_takeoff"][j]),
                        float(res["q2_takeoff"][j]), status_reason(int(res["status"][j])),
                        "grid", at_bounds(params, study), evaluations=n)
    return out, dict(failures)


def at_bounds(params: BallScrewParams | FixedRatioParams, study: DesignStudy) -> tuple[str, ...]:
    """Which parameters of a design sit on their search range's ends."""
    checks: list[tuple[str, float, GridRange]]
    if isinstance(params, FixedRatioParams):
        checks = [("k", params.k, study.k)]
    else:
        checks = [("r", params.r, study.r), ("S0", params.S0, study.S0),
                  ("delta_theta", params.delta_theta, study.delta_theta)]
    found = []
    for name, value, rng in checks:
        if rng.max == rng.min:
            continue  # a fixed parameter is not an optimum on a bound
        tol = 1e-6 * (rng.max - rng.min)
        if value <= rng.min + tol:
            found.append(f"{name}=min")
        elif value >= rng.max - tol:
            found.append(f"{name}=max")
    return tuple(found)


# ------------------------------------------------------------------------------ refinement
def refine_evrr(sim: Simulator, study: DesignStudy, start: DesignOutcome) -> DesignOutcome:
    """Bounded Nelder-Mead on (r, S0, delta_theta), in grid-step units, from the grid's best."""
    assert isinstance(start.params, BallScrewParams)
    ranges = (study.r, study.S0, study.delta_theta)
    x0 = np.array([start.params.r, start.params.S0, start.params.delta_theta])
    free = [i for i, rg in enumerate(ranges) if rg.max > rg.min]
    if not free:
        return start
    lo = np.array([ranges[i].min for i in free])
    step = np.array([ranges[i].step for i in free])
    span = np.array([(ranges[i].max - ranges[i].min) / ranges[i].step for i in free])
    u0 = (x0[free] - lo) / step
    cache: dict[tuple[float, ...], float] = {}

    def params_at(u: np.ndarray) -> BallScrewParams:
        x = x0.copy()
        x[free] = lo + np.clip(u, 0.0, span) * step
        return BallScrewParams(r=float(x[0]), S0=float(x[1]), Q=study.screw_lead,
                               delta_theta=float(x[2]))

    def objective(u: np.ndarray) -> float:
        key = tuple(np.round(u, 12))
        if key not in cache:
            cache[key] = -sim.height(params_at(u), start.q2_0)
        return cache[key]

    # Initial simplex: one grid step along each free axis, inward at a bound.
    simplex = [u0]
    for j in range(len(free)):
        e = u0.copy()
        e[j] += 1.0 if u0[j] + 1.0 <= span[j] else -1.0
        simplex.append(e)
    res = sciopt.minimize(objective, u0, method="Nelder-Mead",
                          bounds=list(zip(np.zeros(len(free)), span, strict=True)),
                          options={"initial_simplex": np.array(simplex),
                                   "maxfev": study.max_evaluations, "xatol": 1e-3,
                                   "fatol": 1e-7})
    return _refined(sim, study, start, params_at(np.asarray(res.x)), -float(res.fun),
                    len(cache))


def refine_frr(sim: Simulator, study: DesignStudy, start: DesignOutcome) -> DesignOutcome:
    """Bounded scalar search for k over the grid cells either side of the grid's best."""
    assert isinstance(start.params, FixedRatioParams)
    rg = study.k
    if rg.max == rg.min:
        return start
    lo = max(rg.min, start.params.k - rg.step)
    hi = min(rg.max, start.params.k + rg.step)
    evaluations = 0

    def objective(k: float) -> float:
        nonlocal evaluations
        evaluations += 1
        return -sim.height(FixedRatioParams(k=float(k)), start.q2_0)

    res = sciopt.minimize_scalar(objective, bounds=(lo, hi), method="bounded",
                                 options={"xatol": 1e-4, "maxiter": study.max_evaluations})
    return _refined(sim, study, start, FixedRatioParams(k=float(res.x)), -float(res.fun),
                    evaluations)


def _refined(sim: Simulator, study: DesignStudy, start: DesignOutcome,
             params: BallScrewParams | FixedRatioParams, height: float,
             evaluations: int) -> DesignOutcome:
    if not height > start.height:
        return DesignOutcome(**{**start.__dict__, "evaluations": evaluations})
    res = sim.run(DesignBatch.from_params([params]), start.q2_0)
    return DesignOutcome(start.kind, start.q2_0, bool(res["can_jump"][0]), params,
                         float(res["height"][0]), float(res["w_takeoff"][0]),
                         float(res["t_takeoff"][0]), float(res["q2_takeoff"][0]),
                         status_reason(int(res["status"][0])), "refined",
                         at_bounds(params, study), evaluations)


# ------------------------------------------------------------------------------ the study
def run_study(study: DesignStudy, *, refine: bool | None = None, progress: bool = False
              ) -> StudyResult:
    """Grid (+ refinement) for both types at every initial angle of the study.

    StudyError, before any simulation, if the work exceeds the study's limits (check_work).
    progress: per-slice progress lines with an ETA on stderr (Progress)."""
    do_refine = study.refine if refine is None else refine
    check_work(study, do_refine)
    t_start = time.perf_counter()
    sim = Simulator(study)
    angles = np.asarray(study.initial_angles)
    n_a = angles.size
    grids = {EVRR: evrr_grid(study), FRR: frr_grid(study)}
    screened = study.screening_dtype == "float32"
    dtype = np.float32 if screened else np.float64
    per_slice = slice_designs(study)
    results: dict[str, dict[str, np.ndarray]] = {}
    for kind, designs in grids.items():
        n = len(designs) * n_a
        all_designs = _tile(designs, n_a)
        q2_0 = np.repeat(angles, len(designs))
        parts = []
        with Progress(f"{kind} grid (up to {study.time_steps} time steps each)", n, "designs",
                      enabled=progress) as bar:
            for a in range(0, n, per_slice):
                b = min(n, a + per_slice)
                parts.append(sim.run(_slice(all_designs, a, b), q2_0[a:b], dtype=dtype))
                bar.update(b - a)
        results[kind] = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    t_grid = time.perf_counter()

    per_angle: list[AngleResult] = []
    with Progress("refinement", 2 * n_a if do_refine else 0, "refinements",
                  enabled=progress) as bar:
        for a, q2_0 in enumerate(angles):
            out: dict[str, DesignOutcome] = {}
            cannot: dict[str, dict[str, int]] = {}
            for kind, designs in grids.items():
                out[kind], cannot[kind] = _outcome(kind, float(q2_0), designs, results[kind],
                                                   a * len(designs), len(designs), study, sim,
                                                   screened)
            evrr, frr = out[EVRR], out[FRR]
            if do_refine and evrr.can_jump:
                evrr = refine_evrr(sim, study, evrr)
            bar.update(1)
            if do_refine and frr.can_jump:
                frr = refine_frr(sim, study, frr)
            bar.update(1)
            per_angle.append(AngleResult(float(q2_0), out[EVRR], out[FRR], evrr, frr, cannot))
    t_end = time.perf_counter()
    return StudyResult(study, per_angle,
                       {EVRR: len(grids[EVRR]) * n_a, FRR: len(grids[FRR]) * n_a}, do_refine,
                       {"grid": t_grid - t_start, "refine": t_end - t_grid,
                        "total": t_end - t_start})


def flexion_deg(q2: float) -> float:
    """Knee flexion in degrees (q2 = -2.618 rad -> 150 deg)."""
    return -math.degrees(q2)
