"""The design optimizer (evrr_control.design): study files, the grid + refinement, the results
as properties (never as numbers copied from a run), and the JSON document."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from evrr_control.design import (
    EVRR,
    FRR,
    StudyError,
    format_table,
    improvement,
    load_study,
    parse_study,
    result_to_dict,
    run_study,
)
from evrr_control.design.optimize import DesignOutcome
from evrr_control.model import BallScrewParams, FixedRatioParams
from evrr_control.model.takeoff import simulate_jump_scalar_reference

STUDY = Path(__file__).resolve().parents[1] / "config" / "design_study_fullscale.yaml"
RAW = yaml.safe_load(STUDY.read_text())


def study_with(**changes):
    """The full-scale study mapping with nested changes: study_with(evrr={"r_mm": {...}})."""
    data = copy.deepcopy(RAW)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key].update(value)
        else:
            data[key] = value
    return data


# ------------------------------------------------------------------------------ study files
def test_the_full_scale_study_file_is_the_papers_study_in_si():
    s = load_study(STUDY)
    assert (s.leg.l1, s.leg.l2, s.leg.m1, s.leg.m2, s.leg.m3) == (0.45, 0.45, 2.5, 5.0, 20.0)
    assert s.screw_lead == pytest.approx(0.010)
    assert s.initial_angles == pytest.approx((-2.6180, -2.2689, -1.9199))
    assert (s.r.min, s.r.max, s.r.step) == pytest.approx((0.025, 0.075, 0.001))
    assert (s.S0.min, s.S0.max, s.S0.step) == pytest.approx((0.100, 0.250, 0.005))
    assert s.delta_theta.max == pytest.approx(math.radians(3.0))
    assert s.delta_theta.step == pytest.approx(math.radians(1.0))
    assert s.k.step == 1.0
    assert s.evrr_grid_size == 51 * 31 * 7
    assert s.r.values()[-1] == pytest.approx(0.075)


BAD_STUDIES = [
    # inverted and empty ranges
    ({"evrr": {"r_mm": {"min": 75, "max": 25, "step": 1}}}, "evrr.r_mm.max", ">= evrr.r_mm.min"),
    ({"frr": {"k": {"min": 60, "max": 5, "step": 1}}}, "frr.k.max", "inverted or empty"),
    ({"evrr": {"S0_mm": {"min": 100, "max": 250, "step": 0}}}, "evrr.S0_mm.step", "> 0"),
    ({"evrr": {"S0_mm": {"min": 100, "max": 250}}}, "evrr.S0_mm.step", "required"),
    ({"initial_angles_rad": []}, "initial_angles_rad", "non-empty"),
    # non-positive lengths, masses, lead
    ({"evrr": {"r_mm": {"min": -5, "max": 25, "step": 1}}}, "evrr.r_mm.min", "> 0"),
    ({"leg": {"l1": 0.0}}, "leg.l1", "> 0"),
    ({"leg": {"m3": -20.0}}, "leg.m3", "> 0"),
    ({"screw_lead_mm": 0}, "screw_lead_mm", "> 0"),
    ({"frr": {"k": {"min": 0, "max": 60, "step": 1}}}, "frr.k.min", "> 0"),
    # initial angles outside [-pi, 0]
    ({"initial_angles_rad": [-2.6, 0.3]}, "initial_angles_rad[1]", "[-pi, 0]"),
    ({"initial_angles_rad": [-3.5]}, "initial_angles_rad[0]", "[-pi, 0]"),
    ({"initial_angles_rad": [-0.01]}, "initial_angles_rad[0]", "takeoff_angle_rad"),
    # a motor envelope that is not monotone
    ({"motor": {"envelope_speeds": [0.0, 200.0, 400.0], "envelope_torques": [9.0, 5.0, 7.0]}},
     "motor.envelope_torques[2]", "non-increasing"),
    ({"motor": {"omega_no_load": 100.0}}, "motor.omega_no_load", "> omega_high_loss"),
    # unknown keys, wrong types
    ({"evrr": {"r_mm": {"min": 25, "max": 75, "step": 1}, "lead": 3}}, "evrr.lead", "known key"),
    ({"colour": "blue"}, "colour", "known key"),
    ({"leg": {"l3": 0.4}}, "leg.l3", "one of"),
    ({"simulation": {"dt_s": "fast"}}, "simulation.dt_s", "a real number"),
    ({"refine": {"enabled": "yes"}}, "refine.enabled", "true or false"),
    ({"evrr": {"delta_theta_deg": {"min": -3, "max": 120, "step": 1}}},
     "evrr.delta_theta_deg.max", "<= 90"),
    ({"simulation": {"screening_dtype": "float16"}}, "simulation.screening_dtype", "float32"),
]


@pytest.mark.parametrize(("changes", "field", "allowed"), BAD_STUDIES)
def test_bad_studies_are_rejected_naming_field_and_allowed_range(changes, field, allowed):
    with pytest.raises(StudyError) as info:
        parse_study(study_with(**changes), "bad.yaml")
    message = str(info.value)
    assert field in message and allowed in message and "bad.yaml" in message


def test_missing_sections_and_files_are_study_errors(tmp_path):
    data = study_with()
    del data["frr"]
    with pytest.raises(StudyError, match="frr"):
        parse_study(data, "x.yaml")
    with pytest.raises(StudyError, match="readable"):
        load_study(tmp_path / "missing.yaml")
    bad = tmp_path / "broken.yaml"
    bad.write_text("evrr: [unclosed\n")
    with pytest.raises(StudyError, match="valid YAML"):
        load_study(bad)


def test_resolution_overrides_are_validated():
    s = load_study(STUDY)
    coarse = s.with_resolution({"r_mm": 5, "S0_mm": 25, "delta_theta_deg": 3, "k": 5})
    assert len(coarse.r) == 11 and len(coarse.S0) == 7 and len(coarse.delta_theta) == 3
    assert len(coarse.k) == 12
    with pytest.raises(StudyError, match="r_mm"):
        s.with_resolution({"r_mm": 0})
    with pytest.raises(StudyError, match="one of"):
        s.with_resolution({"Q_mm": 1})
    with pytest.raises(StudyError, match="grid size"):
        s.with_resolution({"r_mm": 0.01, "S0_mm": 0.1})


# ------------------------------------------------------------------------------ the study
@pytest.fixture(scope="module")
def full_study():
    """The full-scale study at its own resolution (1 mm / 5 mm / 1 deg / integer k) with the
    refinement: a few seconds of batch simulation, so no coarser stand-in is needed."""
    study = load_study(STUDY)
    return study, run_study(study)


def test_evrr_beats_frr_at_every_initial_angle(full_study):
    _, result = full_study
    assert len(result.angles) == 3
    for a in result.angles:
        assert a.evrr.can_jump and a.frr.can_jump
        assert a.evrr.height > a.frr.height
        assert a.evrr_grid.height > a.frr_grid.height
        assert a.improvement_percent is not None and a.improvement_percent > 0.0


def test_best_fixed_ratio_is_interior_to_its_range(full_study):
    study, result = full_study
    for a in result.angles:
        for outcome in (a.frr_grid, a.frr):
            assert isinstance(outcome.params, FixedRatioParams)
            assert study.k.min < outcome.params.k < study.k.max
            assert outcome.at_bounds == ()
        # interior in the strong sense: both ends of the range are worse
        ends = [simulate_jump_scalar_reference(FixedRatioParams(k=k), study.leg, study.motor,
                                               a.q2_0, dt=study.dt).height
                for k in (study.k.min, study.k.max)]
        assert max(ends) < a.frr_grid.height


def test_grid_optimum_has_no_better_grid_neighbour(full_study):
    """The reported grid design (index -> parameters bookkeeping included) is a local maximum
    of H on the grid, checked by independent reference simulations."""
    study, result = full_study
    for a in result.angles:
        best = a.evrr_grid
        p = best.params
        assert isinstance(p, BallScrewParams)
        assert best.height == pytest.approx(simulate_jump_scalar_reference(
            p, study.leg, study.motor, a.q2_0, dt=study.dt).height, abs=1e-9)
        for name, rng in (("r", study.r), ("S0", study.S0), ("delta_theta", study.delta_theta)):
            for sign in (-1, 1):
                value = getattr(p, name) + sign * rng.step
                if not rng.min - 1e-12 <= value <= rng.max + 1e-12:
                    continue
                args = {"r": p.r, "S0": p.S0, "Q": p.Q, "delta_theta": p.delta_theta,
                        name: value}
                h = simulate_jump_scalar_reference(BallScrewParams(**args), study.leg,
                                                   study.motor, a.q2_0, dt=study.dt).height
                assert h <= best.height + 1e-12, (name, sign)
        k_best = a.frr_grid.params.k
        for k in (k_best - 1, k_best + 1):
            h = simulate_jump_scalar_reference(FixedRatioParams(k=k), study.leg, study.motor,
                                               a.q2_0, dt=study.dt).height
            assert h <= a.frr_grid.height + 1e-12


def test_refinement_never_loses_and_stays_in_the_search_box(full_study):
    study, result = full_study
    assert result.refined
    for a in result.angles:
        assert a.evrr.height >= a.evrr_grid.height
        assert a.frr.height >= a.frr_grid.height
        p = a.evrr.params
        assert study.r.min - 1e-12 <= p.r <= study.r.max + 1e-12
        assert study.S0.min - 1e-12 <= p.S0 <= study.S0.max + 1e-12
        assert study.delta_theta.min - 1e-12 <= p.delta_theta <= study.delta_theta.max + 1e-12
        assert a.evrr.evaluations <= study.max_evaluations + 1


def test_results_document_and_table_have_no_nan(full_study):
    _, result = full_study
    doc = result_to_dict(result)
    text = json.dumps(doc, allow_nan=False)  # raises on NaN/inf
    back = json.loads(text)
    assert [r["q2_0_rad"] for r in back["results"]] == pytest.approx([-2.618, -2.2689, -1.9199])
    for r in back["results"]:
        assert r["evrr"]["height_m"] > r["frr"]["height_m"] > 0.0
        assert set(r["evrr"]["params"]) >= {"r_mm", "S0_mm", "delta_theta_deg"}
    table = format_table(result)
    assert "nan" not in table.lower() and EVRR in table and FRR in table


def test_a_type_that_cannot_jump_is_reported_as_such():
    data = study_with(frr={"k": {"min": 1, "max": 4, "step": 1}},
                      evrr={"r_mm": {"min": 25, "max": 75, "step": 25},
                            "S0_mm": {"min": 100, "max": 250, "step": 75},
                            "delta_theta_deg": {"min": 0, "max": 0, "step": 1}})
    result = run_study(parse_study(data, "weak.yaml"))
    for a in result.angles:
        assert not a.frr.can_jump and a.frr.params is None
        assert "static load" in a.frr.reason
        assert a.improvement_percent is None
        assert sum(a.cannot_jump[FRR].values()) == 4
    doc = result_to_dict(result)
    json.dumps(doc, allow_nan=False)
    assert all(r["frr"]["height_m"] is None for r in doc["results"])
    assert "cannot jump" in format_table(result)


def test_improvement_is_relative_height_gain():
    def outcome(h, ok=True):
        return DesignOutcome("x", -2.0, ok, None, h, 0.0, 0.0, 0.0, "", "grid")

    assert improvement(outcome(0.6), outcome(0.5)) == pytest.approx(20.0)
    assert improvement(outcome(0.6), outcome(0.0, ok=False)) is None
    assert np.isclose(improvement(outcome(0.4), outcome(0.5)), -20.0)


def test_single_precision_screening_finds_the_double_precision_grid_optimum():
    data = study_with(evrr={"r_mm": {"min": 25, "max": 75, "step": 5},
                            "S0_mm": {"min": 100, "max": 250, "step": 25},
                            "delta_theta_deg": {"min": -3, "max": 3, "step": 1}},
                      refine={"enabled": False})
    single = run_study(parse_study(data, "a.yaml"))
    data["simulation"]["screening_dtype"] = "float64"
    double = run_study(parse_study(data, "b.yaml"))
    for a, b in zip(single.angles, double.angles, strict=True):
        assert a.evrr_grid.params == b.evrr_grid.params
        assert a.frr_grid.params == b.frr_grid.params
        assert a.evrr_grid.height == pytest.approx(b.evrr_grid.height, abs=1e-12)
