"""evrr_jump / evrr_launch on bad input: `--set` overrides parsed and named, a node that refuses
its configuration makes the whole command exit 2 with the node's own words (real processes)."""

from __future__ import annotations

import subprocess

import pytest
from evrr_drivers.bringup import jump_pipeline, parse_overrides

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
