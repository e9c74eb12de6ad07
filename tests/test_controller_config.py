"""Jump controller parameters: the table, config/jump_controller.yaml against it, and bad
parameters rejected with their names (in-process, and by the node before anything is
published: exit 2)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import yaml
from evrr_control.controller import (
    CONTROLLER_PARAM_SPECS,
    PROCESS_PARAM_SPECS,
    JumpConfig,
    load_config,
    validate_config,
)
from evrr_control.controller.config import EXECUTOR_PARAM
from evrr_control.controller.factory import ALL_PARAM_SPECS, build_state_machine
from evrr_control.platform_params import MODEL_PARAM_SPECS, default_platform
from evrr_msgs_py.params import ParameterConfigError, check_mapping

from evrr_msgs_py import topics
from tests.support.ros_processes import VENV_BIN, TopicProbe

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
CONTROLLER_FILE = CONFIG / "jump_controller.yaml"
PLATFORM = default_platform()


def file_values() -> dict:
    return yaml.safe_load(CONTROLLER_FILE.read_text())["jump_controller"]["ros__parameters"]


# ============================================================================ the table and file
def test_table_and_dataclass_agree():
    names = [s.name for s in CONTROLLER_PARAM_SPECS]
    assert len(names) == len(set(names))
    fields = {f.name: f.default for f in dataclasses.fields(JumpConfig)}
    assert set(fields) == set(names)
    assert all(fields[s.name] == s.default for s in CONTROLLER_PARAM_SPECS)
    assert all(s.description for s in CONTROLLER_PARAM_SPECS)
    # The node declares its own tables and the shared model table, without clashes.
    assert len({s.name for s in ALL_PARAM_SPECS}) == len(CONTROLLER_PARAM_SPECS) + len(
        PROCESS_PARAM_SPECS) + len(MODEL_PARAM_SPECS)


def test_params_file_validates_against_the_table_and_holds_every_parameter():
    values = file_values()
    # 'executor' is declared only by the controller's own process: jump_pipeline reads this
    # file too and would refuse it as unknown (its process runs the driver's executor).
    assert EXECUTOR_PARAM not in values
    node_specs = [s for s in (*CONTROLLER_PARAM_SPECS, *PROCESS_PARAM_SPECS)
                  if s.name != EXECUTOR_PARAM]
    check_mapping(node_specs, values, str(CONTROLLER_FILE))
    assert set(values) == {s.name for s in node_specs}
    # The file documents the defaults: a reader of either sees the same numbers.
    for spec in node_specs:
        assert values[spec.name] == pytest.approx(spec.default), spec.name
    cfg = load_config(values, PLATFORM)
    assert cfg.iq_peak == 92.0 and cfg.q2_0 == pytest.approx(math.radians(-130), abs=2e-3)


def test_file_and_shared_model_file_build_a_machine():
    shared = yaml.safe_load((CONFIG / "platform_1dof.yaml").read_text())["/**"]["ros__parameters"]
    sm = build_state_machine(shared | file_values())
    assert sm.phase.value == "idle"


def test_defaults_pass_the_platform_checks():
    load_config({}, PLATFORM)


# ============================================================================ bad parameters
def rejected(values: dict, platform=PLATFORM) -> str:
    with pytest.raises(ParameterConfigError) as info:
        load_config(file_values() | values, platform)
    return str(info.value)


def test_takeoff_angle_before_the_initial_angle():
    text = rejected({"q2_takeoff_detect": -2.5})
    assert "'q2_takeoff_detect'" in text and "'q2_0'" in text and "greater than" in text
    text = rejected({"q2_takeoff_detect": -2.27})  # equal is not after either
    assert "'q2_takeoff_detect'" in text


@pytest.mark.parametrize("gain", ["positioning_kp", "positioning_kd", "flight_kp", "flight_kd",
                                  "landing_kp", "landing_kd", "gravity_compensation"])
def test_negative_gains(gain):
    text = rejected({gain: -1.0})
    assert f"'{gain}'" in text
    # A JumpConfig built in code gets the same check.
    cfg = dataclasses.replace(JumpConfig(), **{gain: -1.0})
    with pytest.raises(ParameterConfigError, match=gain):
        validate_config(cfg)


def test_iq_peak_above_the_drive_limit():
    text = rejected({"iq_peak": 100.0})
    assert "'iq_peak'" in text and "'iq_limit_a'" in text
    text = rejected({"iq_limit_a": 60.0})  # the limit lowered below the defaults
    assert "'iq_peak'" in text and "'positioning_iq_max'" in text


def test_a_cross_field_refusal_gives_its_reason_on_the_first_line():
    """One problem: the reason on the message's only line (a log reader or a launcher that
    shows first lines still sees why); several: a count, then one line each."""
    text = rejected({"iq_peak": 150.0})
    assert "\n" not in text, text
    assert text.startswith("jump_controller: invalid jump controller parameter: 'iq_peak' "
                           "(150 A) must not exceed the drive's current limit 'iq_limit_a' "
                           "(92 A)"), text
    text = rejected({"iq_peak": 150.0, "q2_flight": -0.01})
    first, *rest = text.splitlines()
    assert first.endswith("invalid jump controller parameters (3 problems):"), text
    assert len(rest) == 3 and all(line.startswith("  - ") for line in rest), text
    assert any("'iq_peak' (150 A)" in line for line in rest), text


def test_angles_outside_the_joint_range_and_hard_stops():
    text = rejected({"q2_flight": -0.01})
    assert "'q2_flight'" in text and "'q2_limit_max'" in text
    text = rejected({"q2_0": -2.85, "q2_limit_min": -3.0})
    assert "'q2_0'" in text and "model.plant.q2_min" in text
    assert "'q2_limit_min'" in rejected({"q2_limit_min": -1.0})
    assert "'q2_limit_min'" in rejected({"q2_limit_min": -math.pi})
    assert "-pi" in rejected({"q2_limit_min": -math.pi})


def test_currents_checked_against_the_load():
    text = rejected({"positioning_iq_max": 20.0})  # 32.6 A hold the load at -2.27 rad
    assert "'positioning_iq_max'" in text and "cannot hold" in text
    text = rejected({"iq_peak": 25.0})
    assert "'iq_peak'" in text and "no jump" in text


def test_types_ranges_and_every_problem_at_once():
    assert "'iq_peak'" in rejected({"iq_peak": "lots"})
    assert "'stale_state_ms'" in rejected({"stale_state_ms": 0.0})
    text = rejected({"flight_kd": -2.0, "iq_peak": 95.0, "q2_takeoff_detect": -2.5})
    assert all(name in text for name in ("'flight_kd'", "'iq_peak'", "'q2_takeoff_detect'"))


def test_ints_accepted_for_floats():
    assert load_config(file_values() | {"positioning_kp": 500}, PLATFORM).positioning_kp == 500.0


# ============================================================================ the node rejects
BAD_FILES = {
    "takeoff_before_q2_0": ({"q2_takeoff_detect": -2.5}, ["q2_takeoff_detect", "q2_0"]),
    "negative_gain": ({"landing_kd": -3.0}, ["landing_kd"]),
    "iq_peak_above_limit": ({"iq_peak": 120.0}, ["iq_peak", "iq_limit_a"]),
    "unknown_parameter": ({"q2_takeof_detect": -0.5}, ["unknown", "q2_takeof_detect"]),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_node_exits_2_naming_the_parameter_before_publishing(case, tmp_path, node_process,
                                                             ros_session):
    values, words = BAD_FILES[case]
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"jump_controller": {"ros__parameters": values}}))
    probe_node = ros_session.create_node("config_probe")
    probes = [TopicProbe(probe_node, spec) for spec in
              (topics.JUMP_PHASE, topics.DRIVE_REQUEST, topics.CURRENT_COMMAND)]
    proc = node_process([VENV_BIN / "jump_controller", "--ros-args",
                         "--params-file", CONFIG / "platform_1dof.yaml",
                         "--params-file", CONTROLLER_FILE, "--params-file", bad])
    assert proc.wait(timeout=60) == 2
    out = proc.output()
    assert all(w in out for w in words), out
    assert "jump controller ready" not in out
    # Validation runs before any publisher exists: nothing reached the probes.
    assert all(not p.received for p in probes)
