"""Design-study files: load and validate them before any simulation runs.

A study file is plain YAML (not a ROS params file).  Values are SI unless the key's suffix says
otherwise (_mm: millimetres, _deg: degrees, _s: seconds, _rad: radians); everything is converted
to SI here.  Layout (config/design_study_fullscale.yaml is the full-scale study of
evrr_model.md §8):

    name: fullscale
    leg: {l1: 0.45, l2: 0.45, m1: 2.5, m2: 5.0, m3: 20.0}   # LegParams, SI
    motor: {}                                # MotorParams overrides, SI; {} = TQ-ILM8526 @ 72 V
    screw_lead_mm: 10.0
    initial_angles_rad: [-2.6180, -2.2689, -1.9199]
    evrr: {r_mm: RANGE, S0_mm: RANGE, delta_theta_deg: RANGE}
    frr: {k: RANGE}
    simulation: {dt_s: 5.0e-4, t_max_s: 1.0, takeoff_angle_rad: -0.05, gravity_m_s2: 9.81,
                 screening_dtype: float32}
    refine: {enabled: true, max_evaluations: 200}

RANGE = {min: a, max: b, step: s}: the grid a, a + s, ... up to b (b included when it falls on
the grid); a = b is a one-point grid.  Every error is a StudyError naming the file and the
field, with the allowed range.  simulation.dt_s is in [1e-5, 1e-2] s, and the work is bounded
before anything runs: grid designs x time steps (t_max_s / dt_s) <= MAX_GRID_WORK, and, when the
refinement runs, its evaluations x time steps <= MAX_REFINE_WORK (check_work).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..model import (
    LegParams,
    ModelParameterError,
    MotorModel,
    MotorParams,
)
from ..model.takeoff import DEFAULT_TAKEOFF_ANGLE, STANDARD_GRAVITY

MM = 1e-3
DEG = math.pi / 180.0
MAX_GRID_DESIGNS = 2_000_000  # per type, all initial angles together (memory)
# The work, counted as if no design took off before t_max (the bound a run can reach):
MAX_GRID_WORK = 4_000_000_000  # grid designs x time steps: ~2 min of batch time (2-core machine)
MAX_REFINE_WORK = 200_000_000  # refinement time steps (scalar loop, ~12 us each): ~40 min at most
DT_RANGE_S = (1e-5, 1e-2)  # simulation.dt_s: below 1e-5 s H no longer changes (RK4 at 5e-4 s
                           # is within 1 mm), above 1e-2 s the stance is a handful of steps

STUDY_KEYS = ("name", "leg", "motor", "screw_lead_mm", "initial_angles_rad", "evrr", "frr",
              "simulation", "refine")
EVRR_KEYS = ("r_mm", "S0_mm", "delta_theta_deg")
FRR_KEYS = ("k",)
RESOLUTION_KEYS = EVRR_KEYS + FRR_KEYS
SIMULATION_KEYS = ("dt_s", "t_max_s", "takeoff_angle_rad", "gravity_m_s2", "screening_dtype")
SCREENING_DTYPES = ("float32", "float64")
REFINE_KEYS = ("enabled", "max_evaluations")


class StudyError(ModelParameterError):
    """A study file (or override) is invalid; the message names the file and field."""

    def __init__(self, field: str, value: object, allowed: str, source: str = "") -> None:
        super().__init__(field, value, allowed)
        self.source = source
        if source:
            self.args = (f"{source}: {self.args[0]}",)


@dataclass(frozen=True)
class GridRange:
    """An inclusive grid min, min + step, ... <= max (SI units)."""

    min: float
    max: float
    step: float

    def values(self) -> np.ndarray:
        return self.min + self.step * np.arange(len(self))

    def __len__(self) -> int:
        return math.floor((self.max - self.min) / self.step + 1e-9) + 1


@dataclass(frozen=True)
class DesignStudy:
    """A validated design study (SI units)."""

    name: str
    leg: LegParams
    motor: MotorParams
    screw_lead: float  # m
    initial_angles: tuple[float, ...]  # rad
    r: GridRange  # m
    S0: GridRange  # m
    delta_theta: GridRange  # rad
    k: GridRange
    dt: float = 5e-4
    t_max: float = 1.0
    q2_takeoff: float = DEFAULT_TAKEOFF_ANGLE
    g: float = STANDARD_GRAVITY
    refine: bool = True
    max_evaluations: int = 200
    screening_dtype: str = "float32"  # grid screening precision; results are float64
    source: str = ""

    @property
    def evrr_grid_size(self) -> int:
        return len(self.r) * len(self.S0) * len(self.delta_theta)

    @property
    def frr_grid_size(self) -> int:
        return len(self.k)

    @property
    def time_steps(self) -> int:
        """Integration steps of one simulation that runs to t_max (as model.takeoff_batch)."""
        return math.ceil(self.t_max / self.dt - 1e-9)

    @property
    def grid_designs(self) -> int:
        """Grid designs simulated: both types at every initial angle."""
        return (self.evrr_grid_size + self.frr_grid_size) * len(self.initial_angles)

    @property
    def grid_work(self) -> int:
        """Grid designs x time steps: the grid's cost if no design took off before t_max."""
        return self.grid_designs * self.time_steps

    def refine_work(self, refine: bool | None = None) -> int:
        """Refinement time steps at most (every evaluation to t_max); 0 without refinement."""
        if not (self.refine if refine is None else refine):
            return 0
        return self.max_evaluations * 2 * len(self.initial_angles) * self.time_steps

    def with_resolution(self, steps: Mapping[str, float]) -> DesignStudy:
        """A copy with new grid steps, given in the file's units (r_mm, S0_mm, delta_theta_deg,
        k); validated like the file."""
        changes: dict[str, GridRange] = {}
        for key, step in steps.items():
            if key not in RESOLUTION_KEYS:
                raise StudyError(f"--resolution {key}", step,
                                 "one of: " + ", ".join(RESOLUTION_KEYS), self.source)
            attr, scale = _RANGE_FIELDS[key]
            old: GridRange = getattr(self, attr)
            new_step = _real(f"--resolution {key}", step, self.source)
            if not new_step > 0.0:
                raise StudyError(f"--resolution {key}", step, "> 0", self.source)
            changes[attr] = replace(old, step=new_step * scale)
        study = replace(self, **changes)
        _check_grid_size(study)
        return study


_RANGE_FIELDS = {"r_mm": ("r", MM), "S0_mm": ("S0", MM), "delta_theta_deg": ("delta_theta", DEG),
                 "k": ("k", 1.0)}


# ---------------------------------------------------------------------------------- loading
def load_study(path: str | Path) -> DesignStudy:
    """Read and validate a study file; StudyError for any problem (file, YAML, field)."""
    p = Path(path)
    source = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise StudyError("study file", source, f"a readable file ({err.strerror})",
                         source) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise StudyError("study file", source, f"valid YAML ({err})", source) from None
    return parse_study(data, source)


def parse_study(data: Any, source: str = "<study>") -> DesignStudy:
    """Validate a study mapping (as read from YAML) and convert it to SI."""
    top = _mapping("study", data, source)
    _known(top, STUDY_KEYS, "", source)
    for key in ("leg", "initial_angles_rad", "evrr", "frr"):
        if key not in top:
            raise StudyError(key, None, "a required section", source)
    name = top.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise StudyError("name", name, "a non-empty string", source)

    try:
        leg = LegParams.from_mapping(_mapping("leg", top["leg"], source), "leg")
        motor = MotorParams.from_mapping(_mapping("motor", top.get("motor") or {}, source),
                                         "motor")
    except ModelParameterError as err:
        raise StudyError(err.field, err.value, err.allowed, source) from None
    try:
        MotorModel(motor)  # validates the envelope (monotone, positive stall torque)
    except ModelParameterError as err:
        raise StudyError(f"motor.{err.field}", err.value, err.allowed, source) from None

    lead = _real("screw_lead_mm", top.get("screw_lead_mm", 10.0), source)
    if not lead > 0.0:
        raise StudyError("screw_lead_mm", lead, "> 0 mm", source)

    sim = _mapping("simulation", top.get("simulation") or {}, source)
    _known(sim, SIMULATION_KEYS, "simulation.", source)
    dt = _real("simulation.dt_s", sim.get("dt_s", 5e-4), source)
    t_max = _real("simulation.t_max_s", sim.get("t_max_s", 1.0), source)
    q2_to = _real("simulation.takeoff_angle_rad",
                  sim.get("takeoff_angle_rad", DEFAULT_TAKEOFF_ANGLE), source)
    g = _real("simulation.gravity_m_s2", sim.get("gravity_m_s2", STANDARD_GRAVITY), source)
    if not DT_RANGE_S[0] <= dt <= DT_RANGE_S[1]:
        raise StudyError("simulation.dt_s", dt, f"in [{DT_RANGE_S[0]:g}, {DT_RANGE_S[1]:g}] s",
                         source)
    if not dt < t_max <= 10.0:
        raise StudyError("simulation.t_max_s", t_max, f"in ({dt:g}, 10] s (> dt_s)", source)
    if not -math.pi < q2_to < 0.0:
        raise StudyError("simulation.takeoff_angle_rad", q2_to, "in (-pi, 0) rad", source)
    if not g > 0.0:
        raise StudyError("simulation.gravity_m_s2", g, "> 0", source)
    screening = sim.get("screening_dtype", "float32")
    if screening not in SCREENING_DTYPES:
        raise StudyError("simulation.screening_dtype", screening,
                         "one of: " + ", ".join(SCREENING_DTYPES), source)

    angles = top["initial_angles_rad"]
    if not isinstance(angles, list) or not angles:
        raise StudyError("initial_angles_rad", angles, "a non-empty list of angles in rad",
                         source)
    q2_0 = []
    for i, value in enumerate(angles):
        field = f"initial_angles_rad[{i}]"
        q = _real(field, value, source)
        if not -math.pi <= q <= 0.0:
            raise StudyError(field, q, "in [-pi, 0] rad (0 = straight leg)", source)
        if not q < q2_to:
            raise StudyError(field, q, f"below simulation.takeoff_angle_rad = {q2_to:g} rad "
                             "(the jump must start more flexed than it takes off)", source)
        q2_0.append(q)

    evrr = _mapping("evrr", top["evrr"], source)
    _known(evrr, EVRR_KEYS, "evrr.", source)
    frr = _mapping("frr", top["frr"], source)
    _known(frr, FRR_KEYS, "frr.", source)
    r = _range("evrr.r_mm", evrr, "r_mm", MM, source, lo_open=0.0)
    s0 = _range("evrr.S0_mm", evrr, "S0_mm", MM, source, lo_open=0.0)
    dth = _range("evrr.delta_theta_deg", evrr, "delta_theta_deg", DEG, source,
                 lo_closed=-90.0, hi_closed=90.0)
    k = _range("frr.k", frr, "k", 1.0, source, lo_open=0.0)

    ref = _mapping("refine", top.get("refine") or {}, source)
    _known(ref, REFINE_KEYS, "refine.", source)
    enabled = ref.get("enabled", True)
    if not isinstance(enabled, bool):
        raise StudyError("refine.enabled", enabled, "true or false", source)
    max_eval = ref.get("max_evaluations", 200)
    if isinstance(max_eval, bool) or not isinstance(max_eval, int) or not 1 <= max_eval <= 10000:
        raise StudyError("refine.max_evaluations", max_eval, "an integer in [1, 10000]", source)

    study = DesignStudy(name=name, leg=leg, motor=motor, screw_lead=lead * MM,
                        initial_angles=tuple(q2_0), r=r, S0=s0, delta_theta=dth, k=k, dt=dt,
                        t_max=t_max, q2_takeoff=q2_to, g=g, refine=enabled,
                        max_evaluations=max_eval, screening_dtype=screening, source=source)
    _check_grid_size(study)
    return study


# ---------------------------------------------------------------------------------- helpers
def _mapping(field: str, value: Any, source: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise StudyError(field, value, "a mapping of keys to values", source)
    return value


def _known(mapping: Mapping[str, Any], allowed: tuple[str, ...], prefix: str,
           source: str) -> None:
    for key in mapping:
        if key not in allowed:
            raise StudyError(f"{prefix}{key}", mapping[key],
                             "a known key (one of: " + ", ".join(allowed) + ")", source)


def _real(field: str, value: Any, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise StudyError(field, value, "a real number", source)
    v = float(value)
    if not math.isfinite(v):
        raise StudyError(field, value, "a finite real number", source)
    return v


def _range(field: str, section: Mapping[str, Any], key: str, scale: float, source: str, *,
           lo_open: float | None = None, lo_closed: float | None = None,
           hi_closed: float | None = None) -> GridRange:
    """Validate {min, max, step} (file units), return it in SI."""
    if key not in section:
        raise StudyError(field, None, "a required range {min: ..., max: ..., step: ...}",
                         source)
    spec = _mapping(field, section[key], source)
    _known(spec, ("min", "max", "step"), f"{field}.", source)
    for part in ("min", "max", "step"):
        if part not in spec:
            raise StudyError(f"{field}.{part}", None, "required (min <= max, step > 0)",
                             source)
    lo = _real(f"{field}.min", spec["min"], source)
    hi = _real(f"{field}.max", spec["max"], source)
    step = _real(f"{field}.step", spec["step"], source)
    if lo_open is not None and not lo > lo_open:
        raise StudyError(f"{field}.min", lo, f"> {lo_open:g}", source)
    if lo_closed is not None and lo < lo_closed:
        raise StudyError(f"{field}.min", lo, f">= {lo_closed:g}", source)
    if hi_closed is not None and hi > hi_closed:
        raise StudyError(f"{field}.max", hi, f"<= {hi_closed:g}", source)
    if hi < lo:
        raise StudyError(f"{field}.max", hi, f">= {field}.min = {lo:g} (the range is "
                         "inverted or empty)", source)
    if not step > 0.0:
        raise StudyError(f"{field}.step", step, "> 0", source)
    return GridRange(lo * scale, hi * scale, step * scale)


def _check_grid_size(study: DesignStudy) -> None:
    n_angles = len(study.initial_angles)
    evrr = study.evrr_grid_size * n_angles
    if evrr > MAX_GRID_DESIGNS:
        raise StudyError("evrr (grid size)", evrr, f"<= {MAX_GRID_DESIGNS} designs "
                         "(coarsen r_mm/S0_mm/delta_theta_deg steps)", study.source)
    frr = study.frr_grid_size * n_angles
    if frr > MAX_GRID_DESIGNS:
        raise StudyError("frr.k (grid size)", frr, f"<= {MAX_GRID_DESIGNS} designs",
                         study.source)
    # The number of time steps multiplies the cost: a fine dt_s on a grid that is fine at the
    # default step would never finish.
    if study.grid_work > MAX_GRID_WORK:
        designs, steps = study.grid_designs, study.time_steps
        dt_min = _ceil3(study.t_max / max(1, MAX_GRID_WORK // designs))
        raise StudyError(
            "simulation.dt_s", study.dt,
            f">= {dt_min:g} s for this grid: {designs} grid designs x {steps} time steps "
            f"(simulation.t_max_s / simulation.dt_s) = {study.grid_work:.3g} design-steps, "
            f"over the limit of {MAX_GRID_WORK:.3g}; raise simulation.dt_s, lower "
            "simulation.t_max_s or coarsen the evrr/frr grid steps", study.source)


def check_work(study: DesignStudy, refine: bool | None = None) -> None:
    """StudyError unless the grid and the refinement (if it runs) fit their work limits;
    the refinement is checked here, not when loading, since --no-refine can switch it off."""
    _check_grid_size(study)
    work = study.refine_work(refine)
    if work <= MAX_REFINE_WORK:
        return
    n_a, steps = len(study.initial_angles), study.time_steps
    max_eval = MAX_REFINE_WORK // (2 * n_a * steps)
    how = (f"{study.max_evaluations} evaluations x 2 types x {n_a} initial angles x {steps} "
           f"time steps = {work:.3g}, over the limit of {MAX_REFINE_WORK:.3g} refinement "
           "time steps; lower refine.max_evaluations, raise simulation.dt_s, or switch the "
           "refinement off (refine.enabled: false, or optimize --no-refine)")
    if max_eval >= 1:
        raise StudyError("refine.max_evaluations", study.max_evaluations,
                         f"an integer in [1, {max_eval}] with simulation.dt_s = {study.dt:g} "
                         f"s: {how}", study.source)
    dt_min = _ceil3(study.t_max / max(1, MAX_REFINE_WORK // (2 * n_a)))
    raise StudyError("simulation.dt_s", study.dt, f">= {dt_min:g} s for the refinement: {how}",
                     study.source)


def _ceil3(x: float) -> float:
    """x rounded up to 3 significant digits: a printed lower bound that is itself allowed."""
    scale = 10.0 ** (math.floor(math.log10(x)) - 2)
    return math.ceil(x / scale - 1e-9) * scale
