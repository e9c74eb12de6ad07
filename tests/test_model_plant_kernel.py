"""The compiled plant kernel against its own Python execution (evrr_control.model.plant_kernel).

PlatformPlant runs plant_kernel's functions compiled by numba for a ball screw on a crank and
a fixed ratio (issue 10: the 1 kHz budget), as Python otherwise.  Both executions are the same
statements in IEEE double arithmetic (no fastmath), so over a whole closed-loop jump - hold,
burst, take-off, flight, touchdown, the lower hard stop - every reported field must agree to
rounding, and every phase switch must fall in the same step.  (The Python execution itself is
held to the pre-issue-10 reference by test_model_plant_reference.py, which runs compiled.)
"""

from __future__ import annotations

from dataclasses import fields

import pytest
from evrr_control.model import (
    BallScrewParams,
    FixedRatioParams,
    Leg,
    PlantParams,
    make_transmission,
    platform_leg,
    platform_mechanism,
)
from evrr_control.model.plant import PlantState, PlatformPlant

from tests.test_model_plant import MOTOR
from tests.test_model_plant_reference import STEPS, jump_controller

pytest.importorskip("numba")

TOL = 1e-12  # relative above 1, every field, every step


def _pair(transmission) -> list[tuple[PlantState, PlantState]]:
    leg, params = Leg(platform_leg()), PlantParams()
    fast = PlatformPlant(leg, transmission, MOTOR, params, dt=1e-3, q2_0=-2.0)
    slow = PlatformPlant(leg, transmission, MOTOR, params, dt=1e-3, q2_0=-2.0, jit=False)
    assert fast.compiled and not slow.compiled
    c_fast, c_slow = jump_controller(), jump_controller()
    out = []
    for i in range(STEPS):
        t = i * 1e-3
        out.append((fast.step(c_fast(fast.state, t)), slow.step(c_slow(slow.state, t))))
    return out


@pytest.mark.parametrize("transmission", [
    make_transmission(platform_mechanism()),
    make_transmission(BallScrewParams(r=0.047, S0=0.259, Q=0.01, delta_theta=0.04)),
    make_transmission(FixedRatioParams(k=22.0)),
], ids=["crank", "crank-rotated", "fixed"])
def test_compiled_equals_python(transmission) -> None:
    pairs = _pair(transmission)
    phases = set()
    for i, (a, b) in enumerate(pairs):
        phases.add(b.phase)
        for f in fields(PlantState):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(y, float):
                assert abs(x - y) <= TOL * max(1.0, abs(y)), \
                    f"step {i}: {f.name} = {x!r} compiled, {y!r} in Python"
            else:
                assert x == y, f"step {i}: {f.name} = {x!r} compiled, {y!r} in Python"
    assert phases == {"stance", "flight"}  # the jump left the ground and came back
