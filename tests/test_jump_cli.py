"""evrr_jump / evrr_launch on bad input: `--set` overrides parsed and named, a node that refuses
its configuration makes the whole command exit 2 with the node's own words (real processes)."""

from __future__ import annotations

import subprocess

import pytest
from evrr_drivers.bringup import check_clock, jump_pipeline, parse_overrides

from tests.support.ros_processes import REPO_ROOT, VENV_BIN, ros_env


def test_overrides_parse_into_node_sections() -> None:
    extra = parse_overrides(["driver_node:watchdog_ms=20", "driver_node:canopen.emulate=true",
                             "jump_controller:q2_0=-2.0", "monitor:bag_dir=/tmp/x=y"])
    assert extra == {"driver_node": {"watchdog_ms": "20", "canopen.emulate": "true"},
                     "jump_controller": {"q2_0": "-2.0"}, "monitor": {"bag_dir": "/tmp/x=y"}}
    # They reach the processes as node-scoped -p (which beat the params files' sections).
    specs = jump_pipeline(extra=extra)
    args = next(s for s in specs if s.name == "jump_pipeline").ros_args()
    assert "driver_node:watchdog_ms:=20" in args and "jump_controller:q2_0:=-2.0" in args


@pytest.mark.parametrize("item", ["watchdog_ms=20", "driver:watchdog_ms=20",
                                  "driver_node:watchdog_ms", "driver_node:=3"])
def test_malformed_overrides_are_named(item: str) -> None:
    with pytest.raises(ValueError, match="expected NODE:PARAM=VALUE"):
        parse_overrides([item])


@pytest.mark.parametrize("exe", ["evrr_jump", "evrr_launch"])
def test_a_refused_configuration_exits_2_with_the_cause(exe: str, tmp_path,
                                                        ros_domain: int) -> None:
    extra = ["--out-dir", str(tmp_path / "run"), "--no-plot"] if exe == "evrr_jump" else \
        ["--log-dir", str(tmp_path / "logs"), "--bag-dir", str(tmp_path / "bag")]
    proc = subprocess.run([str(VENV_BIN / exe), "--set", "driver_node:watchdog_ms=0.5", *extra],
                          cwd=REPO_ROOT, env=ros_env(ros_domain, EVRR_EXIT_WITH_PARENT="1"),
                          capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out[-3000:]
    assert "jump_pipeline" in out and "exited" in out, out[-3000:]
    if exe == "evrr_jump":  # the node's own error text, not only "see its log"
        assert "parameter 'watchdog_ms' = 0.5 is outside [1, 100] ms" in out, out[-3000:]


def test_a_malformed_override_exits_2_before_anything_starts(tmp_path) -> None:
    proc = subprocess.run([str(VENV_BIN / "evrr_jump"), "--set", "bogus", "--out-dir",
                           str(tmp_path / "run")], cwd=REPO_ROOT, env=ros_env(0),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--set 'bogus'" in proc.stderr, proc.stderr
    assert not (tmp_path / "run").exists()


def test_lockstep_pipeline_sets_the_clock_its_participants_and_sim_time_everywhere() -> None:
    specs = {s.name: s for s in jump_pipeline(form="processes", clock="lockstep",
                                              operators=["evrr_jump_operator"])}
    driver = specs["driver_node"].ros_args()
    assert "driver_node:clock:=lockstep" in driver
    assert ("driver_node:lockstep.participants:=['monitor', 'jump_controller', "
            "'evrr_jump_operator']") in driver
    assert "driver_node:lockstep.command_source:=jump_controller" in driver
    for name in ("driver_node", "jump_controller", "monitor"):
        assert f"{name}:use_sim_time:=true" in specs[name].ros_args(), name
    composed = {s.name: s for s in jump_pipeline(form="composed", clock="lockstep")}
    args = composed["jump_pipeline"].ros_args()
    assert "driver_node:lockstep.participants:=['monitor']" in args
    assert "driver_node:lockstep.command_source:=''" in args
    assert "jump_controller:use_sim_time:=true" in args
    # Real time (the default): nothing of the sort.
    plain = " ".join(a for s in jump_pipeline() for a in s.ros_args())
    assert "use_sim_time" not in plain and "lockstep" not in plain


@pytest.mark.parametrize(("params", "needle"), [
    ({"driver_node": {}, "jump_controller": {}, "monitor": {"use_sim_time": "true"}},
     "monitor:use_sim_time=true without the driver's lockstep clock"),
    ({"driver_node": {"clock": "lockstep", "use_sim_time": "true"},
      "jump_controller": {"use_sim_time": "true"}, "monitor": {}},
     "monitor is not on simulation time"),
])
def test_one_clock_for_the_whole_pipeline(params, needle) -> None:
    with pytest.raises(ValueError, match=needle):
        check_clock(params)


@pytest.mark.parametrize(("argv", "needle"), [
    (["--clock", "lockstep", "--backend", "canopen"],
     "parameter 'clock' = 'lockstep' needs a simulated drive"),
    (["--real-time-factor", "2"], "--real-time-factor needs --clock lockstep"),
    (["--clock", "lockstep", "--real-time-factor", "-1"], "a number >= 0"),
    (["--clock", "lockstep", "--real-time-factor", "nan"], "a number >= 0"),
    (["--clock", "lockstep", "--start-at", "0.05"], "need 0 < position_at"),
    (["--set", "monitor:use_sim_time=true"], "without the driver's lockstep clock"),
])
def test_bad_clock_settings_exit_2_before_anything_moves(argv, needle, tmp_path,
                                                         ros_domain: int) -> None:
    proc = subprocess.run([str(VENV_BIN / "evrr_jump"), *argv, "--out-dir",
                           str(tmp_path / "run"), "--no-plot"], cwd=REPO_ROOT,
                          env=ros_env(ros_domain, EVRR_EXIT_WITH_PARENT="1"),
                          capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out[-3000:]
    assert needle in out, out[-3000:]
    assert "-> positioning" not in out  # nothing moved
