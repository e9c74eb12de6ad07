"""One executor rule (issue 11, item 5): each node declares an `executor` parameter and
run_nodes reads what the nodes declared, so rcl's own precedence decides (rcl 9.2 as
observed: the later params file wins, its '/**' section too; `-p` over files; the later of
two `-p`; `-r __node:=` renames the section); composed nodes that disagree are refused,
exit 2, naming both. Nothing models rcl's precedence: these cases hold because rclpy
resolved them."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.support.ros_processes import REPO_ROOT, VENV_BIN, NodeProcess

CONFIG = REPO_ROOT / "config"
CHOSEN = "]: executor: "  # run_nodes' log line: '[INFO] [...] [exec_a]: executor: events'


def params(path: Path, sections: dict[str, dict]) -> str:
    path.write_text(yaml.safe_dump({k: {"ros__parameters": v} for k, v in sections.items()}))
    return str(path)


def finished(proc: NodeProcess) -> tuple[int, str]:
    """Wait for the node's start (or refusal), stop it, return (exit code, output)."""
    try:
        code = proc.wait(60) if not _wait_ready(proc) else proc.stop()
    except subprocess.TimeoutExpired:
        pytest.fail(f"neither ready nor refused\n{proc.output()[-3000:]}")
    return code, proc.output()


def _wait_ready(proc: NodeProcess) -> bool:
    """True once the executor is chosen (its log line), False if the process ended."""
    deadline = time.monotonic() + 60.0  # only bounds a hung start; the test waits on output
    while time.monotonic() < deadline:
        if CHOSEN in proc.output():
            return True
        if not proc.running:
            return False
        time.sleep(0.02)
    raise subprocess.TimeoutExpired("executor_node", 60.0)


def run(node_process, *ros_args: str, two: bool = False) -> tuple[int, str]:
    argv = [sys.executable, "-m", "tests.support.executor_node", *(["--two"] if two else []),
            "--ros-args", *ros_args]
    return finished(node_process(argv, name="executor_node"))


@pytest.mark.parametrize(("case", "expected"), [
    ("default", "single"),
    ("file", "events"),
    ("bare -p", "multi"),
    ("node -p over file", "multi"),
    ("later -p wins, bare last", "multi"),
    ("later -p wins, node's last", "events"),
    ("node section after /**", "events"),
    ("/** after node section", "multi"),
    ("later file wins", "multi"),
    ("renamed node's section", "events"),
    ("another node's section", "single"),
])
def test_the_executor_is_the_declared_parameter(case, expected, tmp_path, node_process) -> None:
    events = params(tmp_path / "events.yaml", {"exec_a": {"executor": "events"}})
    multi = params(tmp_path / "multi.yaml", {"exec_a": {"executor": "multi"}})
    wild = params(tmp_path / "wild.yaml", {"/**": {"executor": "multi"}})
    renamed = params(tmp_path / "renamed.yaml", {"other": {"executor": "events"}})
    args = {
        "default": [],
        "file": ["--params-file", events],
        "bare -p": ["-p", "executor:=multi"],
        "node -p over file": ["--params-file", events, "-p", "exec_a:executor:=multi"],
        "later -p wins, bare last": ["-p", "exec_a:executor:=events", "-p", "executor:=multi"],
        "later -p wins, node's last": ["-p", "executor:=multi", "-p", "exec_a:executor:=events"],
        "node section after /**": ["--params-file", wild, "--params-file", events],
        "/** after node section": ["--params-file", events, "--params-file", wild],
        "later file wins": ["--params-file", events, "--params-file", multi],
        "renamed node's section": ["-r", "__node:=other", "--params-file", renamed],
        "another node's section": ["--params-file", renamed],
    }[case]
    code, out = run(node_process, *args)
    assert code == 0, out[-3000:]
    assert f"{CHOSEN}{expected}" in out, out[-3000:]


def test_composed_nodes_that_agree_run_their_executor(tmp_path, node_process) -> None:
    both = params(tmp_path / "both.yaml", {"/**": {"executor": "events"}})
    code, out = run(node_process, "--params-file", both, two=True)
    assert code == 0, out[-3000:]
    assert f"{CHOSEN}events" in out, out[-3000:]


def test_composed_nodes_that_disagree_exit_2_naming_both(tmp_path, node_process) -> None:
    code, out = run(node_process, "-p", "exec_a:executor:=events", two=True)
    assert code == 2, out[-3000:]
    assert ("error: the nodes of this process ask for different executors (/exec_a: "
            "executor=events, /exec_b: executor=single)") in out, out[-3000:]
    assert "Traceback" not in out and CHOSEN not in out, out


def test_an_executor_outside_the_choices_exits_2(node_process) -> None:
    code, out = run(node_process, "-p", "exec_a:executor:=fast")
    assert code == 2, out[-3000:]
    assert "executor" in out and "fast" in out and "Traceback" not in out, out[-3000:]


def test_jump_controller_and_pipeline_take_it_as_a_parameter(node_process) -> None:
    """The controller's executor is its parameter (no --executor option); composed into
    jump_pipeline it declares none (the driver's runs the process): a -p for it is refused."""
    ctl = node_process([str(VENV_BIN / "jump_controller"), "--ros-args",
                        "--params-file", str(CONFIG / "platform_1dof.yaml"),
                        "--params-file", str(CONFIG / "jump_controller.yaml"),
                        "-p", "jump_controller:executor:=single"], name="jump_controller")
    code, out = finished(ctl)
    assert code == 0 and f"{CHOSEN}single" in out, out[-3000:]
    pipe = node_process([str(VENV_BIN / "jump_pipeline"), "--ros-args",
                         "--params-file", str(CONFIG / "platform_1dof.yaml"),
                         "--params-file", str(CONFIG / "driver.yaml"),
                         "--params-file", str(CONFIG / "jump_controller.yaml"),
                         "-p", "jump_controller:executor:=events"], name="jump_pipeline")
    code, out = finished(pipe)
    assert code == 2, out[-3000:]
    assert "unknown parameter" in out and "executor" in out, out[-3000:]
    assert "OPERATION_ENABLED" not in out, out[-3000:]


@pytest.mark.parametrize("executor", ["single", "events"])
def test_run_nodes_freezes_the_start_up_heap_before_spinning(executor, node_process) -> None:
    """Everything built before the spin (rclpy, message types, the nodes) is out of the cyclic
    collector's view, so a full collection cannot stall the callbacks for tens of ms."""
    proc = node_process([sys.executable, "-m", "tests.support.executor_node", "--ros-args",
                         "-p", f"exec_a:executor:={executor}"], name="executor_node")
    proc.wait_for_output("FROZEN ", 60.0)  # the bound only ends a hung start
    code = proc.stop()
    out = proc.output()
    assert code == 0 and "FROZEN " in out, out[-3000:]
    frozen = int(out.split("FROZEN ", 1)[1].split()[0])
    # An interpreter with rclpy imported holds tens of thousands of tracked objects.
    assert frozen > 10_000, out[-3000:]
