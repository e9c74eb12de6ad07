"""evrr_msgs_py.runtime.shutdown_rclpy: a process whose rclpy shutdown blocks (seen with the
experimental EventsExecutor on a loaded host) still ends, with its own exit code."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

from tests.support.ros_processes import REPO_ROOT, ros_env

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
