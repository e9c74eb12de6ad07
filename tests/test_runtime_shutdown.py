"""evrr_msgs_py.runtime.shutdown_rclpy: a process whose rclpy shutdown blocks (seen with the
experimental EventsExecutor on a loaded host) still ends, with its own exit code. And the node
executables' -h/--help (evrr_msgs_py.node_help): usage and parameters, exit 0, no ROS."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from tests.support.ros_processes import REPO_ROOT, VENV_BIN, ros_env

PROGRAM = textwrap.dedent("""
    import threading, rclpy
    from evrr_msgs_py import runtime

    class BlockingExecutor:  # stands in for an executor whose shutdown never returns
        def shutdown(self, timeout_sec=None):
            threading.Event().wait()

    rclpy.init()
    node = rclpy.create_node("shutdown_probe")
    runtime.shutdown_rclpy({executor}, [node], 3)
    print("returned", flush=True)
""")


def _run(executor_expr: str, domain: int) -> tuple[int, str, float]:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", PROGRAM.format(executor=executor_expr)],
                          cwd=REPO_ROOT, env=ros_env(domain), capture_output=True, text=True,
                          timeout=60)
    return proc.returncode, proc.stdout + proc.stderr, time.monotonic() - t0


def test_a_blocked_shutdown_ends_the_process_with_its_code(ros_domain: int) -> None:
    code, out, _ = _run("BlockingExecutor()", ros_domain)
    assert code == 3, out
    assert "rclpy shutdown did not finish within 5 s" in out and "returned" not in out, out


def test_a_normal_shutdown_returns(ros_domain: int) -> None:
    code, out, elapsed = _run("rclpy.executors.SingleThreadedExecutor()", ros_domain)
    assert code == 0 and "returned" in out and "did not finish" not in out, out
    assert elapsed < 30.0, elapsed


# executable -> (its main, a parameter of its own its help must list)
NODE_EXECUTABLES = {
    "driver_node": ("evrr_drivers.driver.node", "iq_limit_a"),
    "jump_pipeline": ("evrr_drivers.composed", "q2_takeoff_detect"),
    "jump_controller": ("evrr_control.controller.node", "q2_takeoff_detect"),
    "monitor": ("evrr_control.monitor.node", "bag_dir"),
}


def _check_help(exe: str, text: str) -> None:
    own_param = NODE_EXECUTABLES[exe][1]
    assert text.startswith(f"usage: {exe} [-h]"), text[:500]
    assert f"\n  {own_param} (" in text, text  # its own table, one row each
    assert "config/platform_1dof.yaml" in text and "'model.*' parameters" in text, text
    assert "exit codes: 0 stopped cleanly" in text and "2 bad configuration" in text, text


@pytest.mark.parametrize("flag", ["--help", "-h", "--ros-args --help"])
@pytest.mark.parametrize("exe", sorted(NODE_EXECUTABLES))
def test_node_help_prints_usage_and_parameters_without_starting_ros(exe, flag, monkeypatch,
                                                                    capsys) -> None:
    import importlib

    import rclpy

    def no_ros(*_args, **_kwargs):
        raise AssertionError("--help initialised ROS")

    monkeypatch.setattr(rclpy, "init", no_ros)
    main = importlib.import_module(NODE_EXECUTABLES[exe][0]).main
    assert main([exe, *flag.split()]) == 0
    _check_help(exe, capsys.readouterr().out)


@pytest.mark.parametrize("exe", sorted(NODE_EXECUTABLES))
def test_installed_node_executables_answer_help_and_exit_0(exe, ros_domain: int) -> None:
    # Before: the node ignored --help and ran until stopped (the timeout then fails the test).
    proc = subprocess.run([str(VENV_BIN / exe), "--help"], cwd=REPO_ROOT,
                          env=ros_env(ros_domain, EVRR_EXIT_WITH_PARENT="1"),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    _check_help(exe, proc.stdout)
    assert proc.stderr == "", proc.stderr  # no node log lines: nothing started
