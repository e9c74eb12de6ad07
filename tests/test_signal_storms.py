"""Bursts of SIGINT/SIGTERM (2, 3 and 10 back to back, at a seeded moment of a run: the
driver's n-th motor state, the monitor's n-th /diagnostics, a jump phase) to every executable
that runs nodes: each ends within a bound, leaves no process and no SCHED_FIFO thread behind,
and the drive it ran ends disabled (logged, and the last drive status in the bag). A signal
handler that can block (a threading.Event set from a handler deadlocks when a second signal
lands inside that Event's lock) hangs one of these runs."""

from __future__ import annotations

import os
import random
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from evrr_control.analysis.bag_reader import read_bag
from evrr_msgs_py.drive import DriveRequest, DriveRequestKind, DriveState, DriveStatus
from evrr_msgs_py.jump import JumpPhase

from evrr_msgs_py import topics
from tests.support.ros_processes import VENV_BIN, NodeProcess, TopicProbe, ros_env, wait_until

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
EXIT_BOUND_S = 40.0  # launcher: controller, driver, monitor in order, each bounded
DISABLED = (DriveState.SWITCH_ON_DISABLED, DriveState.NOT_READY_TO_SWITCH_ON,
            DriveState.READY_TO_SWITCH_ON, DriveState.FAULT)
CLOSED_LINE = "shutdown: zero current, drive "
BURSTS = (2, 3, 10)


@dataclass(frozen=True)
class Target:
    name: str
    ready_text: str  # in its output once it runs
    moment: str  # what the burst waits for: "states" (a seeded count of motor states),
    # "diagnostics" (a seeded count of /diagnostics), "phase" (a seeded jump phase)
    exit_codes: tuple[int, ...]
    drive_logs: tuple[str, ...]  # log files (in logs/) or "" (own output) of a driver


TARGETS = {
    "driver_node": Target("driver_node", "loop running", "states", (0,), ("",)),
    "jump_pipeline": Target("jump_pipeline", "loop running", "states", (0,), ("",)),
    "monitor": Target("monitor", "monitoring", "diagnostics", (0,), ()),
    "evrr_jump": Target("evrr_jump", "starting pipeline", "phase",
                        (128 + signal.SIGINT, 128 + signal.SIGTERM), ("jump_pipeline.log",)),
    "evrr_launch": Target("evrr_launch", "", "phase", (0,), ("jump_pipeline.log",)),
}
# The moments of a run a burst may hit: the driver's n-th motor state, the monitor's n-th
# /diagnostics, the jump's phase (seeded choices, so each case hits the same moment each run).
MAX_STATES = 1500
MAX_DIAGNOSTICS = 2
PHASES = (JumpPhase.IDLE, JumpPhase.POSITIONING, JumpPhase.READY, JumpPhase.BURST,
          JumpPhase.FLIGHT, JumpPhase.LANDING)


def _argv(target: str, run: Path) -> list[str]:
    shared = ["--params-file", str(CONFIG / "platform_1dof.yaml")]
    if target in ("driver_node", "jump_pipeline"):
        files = ["driver.yaml"] + (["jump_controller.yaml"] if target == "jump_pipeline" else [])
        args = shared + [a for f in files for a in ("--params-file", str(CONFIG / f))]
        return [str(VENV_BIN / target), "--ros-args", *args]
    if target == "monitor":
        return [str(VENV_BIN / "monitor"), "--ros-args", *shared, "--params-file",
                str(CONFIG / "monitor.yaml"), "-p", f"monitor:bag_dir:={run / 'bag'}"]
    # A phase is a moment of the jump only on the lockstep clock: in real time a loaded
    # machine may starve the pipeline into a safe stop (phase fault) before that phase comes.
    # At one simulated second per second, the run after the phase lasts as it does in real time.
    if target == "evrr_jump":  # on the test's domain, so its phases can be watched
        return [str(VENV_BIN / "evrr_jump"), "--out-dir", str(run), "--no-plot", "--domain-id",
                "env", "--clock", "lockstep", "--real-time-factor", "1"]
    return [str(VENV_BIN / "evrr_launch"), "--log-dir", str(run / "logs"), "--bag-dir",
            str(run / "bag"), "--clock", "lockstep", "--set", "jump_controller:auto_start=true",
            "--set", "driver_node:lockstep.real_time_factor=1.0"]


def _run_output(proc: NodeProcess, run: Path) -> str:
    """The process's own output, then each node log it wrote (the launcher's nodes)."""
    parts = [proc.output()]
    parts += [f"--- {log.name}\n{log.read_text(errors='replace')}"
              for log in sorted((run / "logs").glob("*.log"))]
    return "\n".join(parts)[-4000:]


def _moment(spec: Target, rng: random.Random, session) -> tuple[str, Callable[[], bool]]:
    """What to wait for before the burst, and its test."""
    node = session.create_node("storm_watch")
    if spec.moment == "states":
        n = rng.randint(1, MAX_STATES)
        probe = TopicProbe(node, topics.MOTOR_STATE, decode=False)
        return f"motor state #{n}", lambda: len(probe.received) >= n
    if spec.moment == "diagnostics":
        n = rng.randint(0, MAX_DIAGNOSTICS)
        probe = TopicProbe(node, topics.DIAGNOSTICS, decode=False)
        return f"/diagnostics #{n}", lambda: len(probe.received) >= n
    phase = rng.choice(PHASES)
    probe = TopicProbe(node, topics.JUMP_PHASE)
    return f"phase {phase.value}", lambda: any(t.phase is phase for t in probe.values())


MARK_VAR = "EVRR_STORM_RUN"


def _run_processes(mark: str) -> list[int]:
    """Every live process on this host whose environment carries this run's mark (inherited
    by every node it starts, whatever ROS domain they use)."""
    marker = f"{MARK_VAR}={mark}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            env = (entry / "environ").read_bytes().split(b"\0")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if marker in env and state != "Z":
            found.append(int(entry.name))
    return found


def _fifo_threads(pids: list[int]) -> list[str]:
    out = []
    for pid in pids:
        for task in Path(f"/proc/{pid}/task").glob("*"):
            try:
                if os.sched_getscheduler(int(task.name)) == os.SCHED_FIFO:
                    out.append(f"{pid}/{task.name}")
            except OSError:
                continue
    return out


def _enable_drive(session) -> None:
    """An 'enable' request, so the burst finds a powered drive (no command: zero current)."""
    node = session.create_node("storm_operator")
    pub = node.create_publisher(topics.DRIVE_REQUEST.msg_type, topics.DRIVE_REQUEST.name,
                                topics.DRIVE_REQUEST.qos)
    if wait_until(lambda: pub.get_subscription_count() >= 1, 10.0):
        pub.publish(DriveRequest(DriveRequestKind.ENABLE).to_msg())


def _cases() -> list:
    cases = []
    for i, target in enumerate(TARGETS):
        for burst in BURSTS:
            cases.append(pytest.param(target, burst, 1000 * i + burst,
                                      id=f"{target}-{burst}x"))
    return cases


@pytest.mark.parametrize(("target", "burst", "seed"), _cases())
def test_a_burst_of_signals_ends_the_run_cleanly(target: str, burst: int, seed: int,
                                                 ros_domain: int, ros_session,
                                                 tmp_path: Path) -> None:
    spec = TARGETS[target]
    rng = random.Random(seed)
    run = tmp_path / "run"
    mark = str(tmp_path)
    proc = NodeProcess(_argv(target, run), domain_id=None,
                       env=ros_env(ros_domain, **{MARK_VAR: mark}),
                       log_path=tmp_path / f"{target}.log").start()
    what, reached = _moment(spec, rng, ros_session)
    sigs = [rng.choice((signal.SIGINT, signal.SIGTERM)) for _ in range(burst)]
    signalled = False
    try:
        assert proc.wait_for_output(spec.ready_text, 60.0), _run_output(proc, run)
        if target in ("driver_node", "jump_pipeline"):
            _enable_drive(ros_session)
        assert wait_until(lambda: reached() or not proc.running, 120.0), \
            f"{target} never reached {what}:\n{_run_output(proc, run)}"
        assert proc.running, f"{target} ended before {what}:\n{_run_output(proc, run)}"
        signalled = True
        for sig in sigs:  # back to back: the second lands while the first is being handled
            if proc.running:
                proc.proc.send_signal(sig)
        t0 = time.monotonic()
        code = proc.wait(EXIT_BOUND_S)
        took = time.monotonic() - t0
    finally:
        if proc.running:
            proc.proc.kill()
            proc.proc.wait(10)
            if signalled:
                pytest.fail(f"{target} still running {EXIT_BOUND_S:g} s after the signals "
                            f"{[s.name for s in sigs]}:\n{_run_output(proc, run)}")
    out = proc.output()
    assert code in spec.exit_codes, f"exit {code} after {[s.name for s in sigs]}:\n{out[-3000:]}"
    assert "Traceback" not in out, out[-3000:]
    # No process of this run is left, so no SCHED_FIFO loop either.
    assert wait_until(lambda: not _run_processes(mark), 10.0), \
        (_run_processes(mark), _fifo_threads(_run_processes(mark)))
    for log in spec.drive_logs:
        text = out if not log else (run / "logs" / log).read_text(errors="replace") \
            if (run / "logs" / log).exists() else ""
        if "loop running" not in text:
            continue  # the signals came before the driver had started: nothing to disable
        closed = [ln.split(CLOSED_LINE, 1)[1].split()[0] for ln in text.splitlines()
                  if CLOSED_LINE in ln]
        assert closed and DriveState(closed[-1]) in DISABLED, text[-3000:]
    bag = run / "bag"
    if spec.drive_logs and (bag / "metadata.yaml").exists():
        statuses = [DriveStatus.from_msg(m)
                    for _, m in read_bag(bag).get(topics.DRIVE_STATUS.name)]
        if any(s.state is DriveState.OPERATION_ENABLED for s in statuses):
            assert statuses[-1].state in DISABLED, [s.state for s in statuses]
    print(f"\n[storm] {target} at {what}: {[s.name for s in sigs]}, exit {code} in {took:.2f} s")
