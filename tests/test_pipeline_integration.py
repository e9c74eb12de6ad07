"""Topic-level integration tests of the whole jump pipeline, on the lockstep clock.

Real processes (the nodes of evrr_drivers.bringup.jump_pipeline(), started like evrr_launch
does), the sim backend (and the canopen backend on the emulated Elmo), assertions on what
crosses the topics (in-process probes) and on the recorded bag read with the independent
`rosbags` reader. Every run is on the driver's lockstep clock (clock: lockstep, use_sim_time
everywhere) with the test's observer as a lockstep participant that positions at 0.1 s, starts
at 1.0 s and ends the run at 2.6 s of simulation time (evrr_drivers.lockstep_schedule). So
every assertion here is about the pipeline's logic, never about how the machine scheduled its
threads: the same run gives the same bag, idle or loaded, composed or as separate processes.
Each run is made once per module and shared by the tests that look at it:

- "composed": monitor + jump_pipeline (driver with the controller stepped in its cycle);
- "composed_loaded": the same beside two CPU-bound processes;
- "processes": monitor, driver_node and jump_controller as three processes;
- "kill_controller": the processes form, the jump_controller SIGKILLed with the clock held
  20 ms into the burst (the driver must stop the current when the answer does not come);
- "kill_monitor", "kill_monitor_processes": either form, the monitor (recorder) SIGKILLed with
  the clock held 100 ms into the burst (the bag must stay readable up to its last chunk);
- "canopen": the composed form on backend canopen with canopen.emulate = true.
Plus the README's main command run as a user runs it (`bash ros2_ws/evrr jump`, real time):
there only what holds on any load is asserted.

Every process started here is stopped when its run ends (SIGINT, then SIGKILL), also when the
run fails; the module's last check kills and reports any that survived.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from evrr_drivers.lockstep_schedule import (
    STEP_TIMEOUT_S,
    LockstepSchedule,
    ScheduleError,
    reach,
    run_schedule,
    start_jump,
    wait_recorded,
)
from evrr_msgs_py.drive import CurrentCommand, DriveStatus

from evrr_msgs_py import JumpPhase, JumpReport, PhaseTransition, topics
from tests.support.pipeline import (
    DRIVER_LOOP_DIAG,
    DRIVER_WATCHDOG_DIAG,
    JUMP_SEQUENCE,
    PERIOD_NS,
    PipelineError,
    PipelineObserver,
    PlatformModel,
    RecordedBag,
    log_tails,
    motor_arrays,
    payload_differences,
    read_recorded_bag,
    ros_session_on,
    start_pipeline,
    stop_pipeline,
    topic_payloads,
)
from tests.support.ros_processes import DOMAINS, REPO_ROOT, VENV_BIN, NodeProcess, ros_env

pytestmark = pytest.mark.slow

# Positioning from the sagged start ends at ~0.84 s, the landing settles at ~1.9 s after the
# start: 2600 cycles hold the whole jump.
SCHEDULE = LockstepSchedule(position_at_s=0.1, start_at_s=1.0, end_at_s=2.6)
T_POSITION, T_START, T_END = SCHEDULE.stamps(PERIOD_NS)
KILL_CONTROLLER_AT = T_START + 20 * PERIOD_NS
KILL_MONITOR_AT = T_START + 100 * PERIOD_NS
CANOPEN_OVERRIDES = {"driver_node": {"canopen.emulate": "true"}}
# The kill runs wait this long (wall clock) for the killed participant before the driver
# declares it lost; the others answer within milliseconds.
KILL_OVERRIDES = {"driver_node": {"lockstep.timeout_ms": "2000.0"}}
# Topics whose every message must be the same bytes in two lockstep runs of the same jump
# (/diagnostics and /evrr/lockstep carry wall-clock figures and are left out).
DETERMINISTIC_TOPICS = (topics.MOTOR_STATE.name, topics.CURRENT_COMMAND.name,
                        topics.KNEE_STATE.name, topics.JOINT_POWER.name,
                        topics.COM_VELOCITY.name, topics.JUMP_PHASE.name,
                        topics.JUMP_REPORT.name, topics.DRIVE_STATUS.name,
                        topics.SIM_TRUTH.name)
# Current-loop lag after the zero command: the sim's first-order lag (0.3 ms) leaves < 1 A of
# 92 A after 2 cycles. "A few cycles" of margin.
CURRENT_LAG_CYCLES = 5
ZERO_CURRENT_A = 1.0
BUSY_LOOP = "while True: pass"


# ------------------------------------------------------------------------------ the runs
@dataclass
class JumpRun:
    """What one pipeline run left behind: topic samples, the bag, diagnostics, exit codes."""

    name: str
    form: str
    backend: str
    out_dir: Path
    transitions: list[PhaseTransition]
    motor: dict[str, np.ndarray]  # probe samples: stamp, angle, speed, iq
    commands: list[CurrentCommand]
    drive_status: list[DriveStatus]
    report: JumpReport | None
    driver_loop: dict[str, str] | None
    driver_watchdog: dict[str, str] | None
    exit_codes: dict[str, int]
    wall_s: float
    events: dict[str, Any] = field(default_factory=dict)

    @property
    def bag_dir(self) -> Path:
        return self.out_dir / "bag"

    def transition(self, phase: JumpPhase) -> PhaseTransition:
        found = [t for t in self.transitions if t.phase is phase]
        assert found, f"{self.name}: no transition to {phase.value} in {self.phase_text()}"
        return found[0]

    def phase_text(self) -> str:
        return " -> ".join(f"{t.phase.value}" for t in self.transitions)


def _collect(name: str, form: str, backend: str, out_dir: Path, obs: PipelineObserver,
             codes: dict[str, int], t0: float, events: dict) -> JumpRun:
    reports = obs.probe(topics.JUMP_REPORT).values()
    return JumpRun(
        name=name, form=form, backend=backend, out_dir=out_dir,
        transitions=obs.transitions(),
        motor=motor_arrays(v for _, v in obs.decoded(topics.MOTOR_STATE)),
        commands=[v for _, v in obs.decoded(topics.CURRENT_COMMAND)],
        drive_status=obs.probe(topics.DRIVE_STATUS).values(),
        report=reports[-1] if reports else None,
        driver_loop=obs.diag(DRIVER_LOOP_DIAG), driver_watchdog=obs.diag(DRIVER_WATCHDOG_DIAG),
        exit_codes=codes, wall_s=time.monotonic() - t0, events=events,
    )


def _alive(procs) -> Callable[[], bool]:
    return lambda: all(p.running for p in procs.values())


def _jump_scenario(obs: PipelineObserver, procs, events: dict) -> None:
    phase = run_schedule(obs, SCHEDULE, PERIOD_NS, _alive(procs))
    if phase is not JumpPhase.DONE:
        raise PipelineError(f"the jump ended in {phase.value}: {_phases(obs)}")
    if not obs.probe(topics.JUMP_REPORT).wait_count(1, 10.0):
        raise PipelineError(f"no jump report from the monitor; {obs.state()}")


def _kill_at(obs: PipelineObserver, procs, name: str, at_ns: int, events: dict) -> None:
    """Hold the clock at at_ns (that state answered), SIGKILL `name`, let the clock run on
    to the end (the driver notices the lost participant after its wall-clock limit)."""
    start_jump(obs, SCHEDULE, PERIOD_NS, _alive(procs))
    reach(obs, at_ns, STEP_TIMEOUT_S, f"the clock to {name}'s kill", _alive(procs))
    os.kill(procs[name].pid, signal.SIGKILL)
    procs[name].wait(5.0)
    events["killed_at_ns"] = at_ns
    obs.permit(T_END)
    if not obs.wait_for(lambda: obs.newest_state_ns() >= T_END, STEP_TIMEOUT_S):
        raise PipelineError(f"after {name}'s kill the clock stopped at "
                            f"{obs.newest_state_ns() / 1e9:.3f} s; {obs.state()}")


def _kill_controller_scenario(obs: PipelineObserver, procs, events: dict) -> None:
    _kill_at(obs, procs, "jump_controller", KILL_CONTROLLER_AT, events)
    wait_recorded(obs, T_END)


def _kill_monitor_scenario(obs: PipelineObserver, procs, events: dict) -> None:
    start_jump(obs, SCHEDULE, PERIOD_NS, _alive(procs))
    reach(obs, KILL_MONITOR_AT, STEP_TIMEOUT_S, "the clock to the monitor's kill", _alive(procs))
    # The monitor has recorded (handed to its bag writer) up to the held time.
    wait_recorded(obs, KILL_MONITOR_AT)
    os.kill(procs["monitor"].pid, signal.SIGKILL)
    procs["monitor"].wait(5.0)
    events["killed_at_ns"] = KILL_MONITOR_AT
    obs.permit(T_END)
    if not obs.wait_for(lambda: obs.newest_state_ns() >= T_END, STEP_TIMEOUT_S):
        raise PipelineError(f"after the monitor's kill the clock stopped at "
                            f"{obs.newest_state_ns() / 1e9:.3f} s; {obs.state()}")


def _phases(obs: PipelineObserver) -> str:
    return "; ".join(f"{t.previous.value}->{t.phase.value} ({t.reason})"
                     for t in obs.transitions())


@dataclass(frozen=True)
class Scenario:
    form: str
    backend: str
    overrides: dict
    run: Callable
    busy_processes: int = 0


SCENARIOS: dict[str, Scenario] = {
    "composed": Scenario("composed", "sim", {}, _jump_scenario),
    "composed_loaded": Scenario("composed", "sim", {}, _jump_scenario, busy_processes=2),
    "processes": Scenario("processes", "sim", {}, _jump_scenario),
    "kill_controller": Scenario("processes", "sim", KILL_OVERRIDES, _kill_controller_scenario),
    "kill_monitor": Scenario("composed", "sim", KILL_OVERRIDES, _kill_monitor_scenario),
    "kill_monitor_processes": Scenario("processes", "sim", KILL_OVERRIDES,
                                       _kill_monitor_scenario),
    "canopen": Scenario("composed", "canopen", CANOPEN_OVERRIDES, _jump_scenario),
}


class RunCache:
    """Each scenario run once per module (a failed run fails every test using it)."""

    def __init__(self, base: Path) -> None:
        self.base = base
        self.results: dict[str, JumpRun | BaseException] = {}
        self.started: list[NodeProcess] = []
        self._reported: set[str] = set()

    def get(self, name: str) -> JumpRun:
        if name not in self.results:
            try:
                self.results[name] = self._run(name)
            except Exception as exc:  # kept: every test of this run reports the cause
                self.results[name] = exc
        result = self.results[name]
        if isinstance(result, BaseException):
            text = str(result)
            if name in self._reported:  # the full text went with the first test of this run
                text = text.splitlines()[0][:300] + " ... (logs: see the first failure)"
            self._reported.add(name)
            pytest.fail(f"pipeline run '{name}' failed: {text}", pytrace=False)
        return result

    def _run(self, name: str) -> JumpRun:
        sc = SCENARIOS[name]
        out_dir = self.base / name
        domain = DOMAINS.allocate()
        t0 = time.monotonic()
        events: dict[str, Any] = {}
        busy = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP])
                for _ in range(sc.busy_processes)]
        procs = start_pipeline(out_dir, domain, sc.form, sc.backend, sc.overrides)
        self.started += procs.values()
        try:
            with ros_session_on(domain) as session:
                obs = PipelineObserver(session)
                try:
                    sc.run(obs, procs, events)
                except ScheduleError as exc:
                    raise PipelineError(f"{exc}; {obs.state()}\n{log_tails(procs)}") from exc
                except PipelineError as exc:
                    raise PipelineError(f"{exc}\n{log_tails(procs)}") from exc
                # Stop first (the monitor closes the bag), then read what the probes hold.
                codes = stop_pipeline(procs)
                return _collect(name, sc.form, sc.backend, out_dir, obs, codes, t0, events)
        finally:
            stop_pipeline(procs)
            for b in busy:
                b.kill()
                b.wait()


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory):
    cache = RunCache(tmp_path_factory.mktemp("pipeline"))
    yield cache
    # Belt and braces: nothing we started may outlive the module.
    strays = [proc for proc in cache.started if proc.running]
    for proc in strays:
        proc.stop(signal.SIGKILL, timeout=5.0)
    assert not strays, f"processes still running after their runs: {[p.argv[0] for p in strays]}"


@pytest.fixture(scope="module", params=["composed", "processes"])
def jump_run(request: pytest.FixtureRequest, runs: RunCache) -> JumpRun:
    return runs.get(request.param)


@pytest.fixture(scope="module")
def model() -> PlatformModel:
    return PlatformModel()


@pytest.fixture(scope="module")
def recorded(jump_run: JumpRun) -> RecordedBag:
    return read_recorded_bag(jump_run.bag_dir)


# ------------------------------------------------------------------------------ 1. a whole jump
def test_phase_sequence(jump_run: JumpRun, recorded: RecordedBag) -> None:
    phases = [t.phase for t in jump_run.transitions]
    reasons = "; ".join(f"{t.previous.value}->{t.phase.value}: {t.reason}"
                        for t in jump_run.transitions)
    assert phases == JUMP_SEQUENCE, f"{jump_run.name}: {reasons}"
    for before, after in zip(jump_run.transitions, jump_run.transitions[1:], strict=False):
        assert after.previous is before.phase, reasons
        assert after.stamp_ns >= before.stamp_ns, reasons
    # The commands took effect at their scheduled times, exactly.
    assert jump_run.transition(JumpPhase.POSITIONING).stamp_ns == T_POSITION, reasons
    assert jump_run.transition(JumpPhase.BURST).stamp_ns == T_START, reasons
    # The monitor recorded the same transitions.
    assert [t.phase for t in recorded.transitions] == phases
    assert jump_run.exit_codes and all(c == 0 for c in jump_run.exit_codes.values()), \
        f"exit codes after SIGINT: {jump_run.exit_codes}"


def test_burst_current_is_iq_peak(jump_run: JumpRun, recorded: RecordedBag,
                                  model: PlatformModel) -> None:
    lo = jump_run.transition(JumpPhase.BURST).stamp_ns
    hi = jump_run.transition(JumpPhase.FLIGHT).stamp_ns
    states = jump_run.motor["stamp"]
    in_burst = set(states[(states > lo) & (states < hi)].tolist())
    cmds = {c.answers_stamp_ns: c.iq_command for c in jump_run.commands
            if lo < c.answers_stamp_ns < hi}
    assert len(in_burst) > 50, f"only {len(in_burst)} motor states in the burst window"
    # Every state of the burst was answered, and every answer is Iq_peak.
    assert set(cmds) == in_burst, (
        f"{len(in_burst - set(cmds))} burst states without a command, "
        f"{len(set(cmds) - in_burst)} commands answering unknown stamps")
    wrong = {s: iq for s, iq in cmds.items() if iq != model.iq_peak}
    assert not wrong, f"{len(wrong)} burst commands != {model.iq_peak} A: {list(wrong.items())[:5]}"
    # The recorded commands say the same.
    rec = recorded.command
    rec_iq = rec["iq"][(rec["stamp"] > lo) & (rec["stamp"] < hi)]
    assert len(rec_iq) == len(cmds) and np.all(rec_iq == model.iq_peak)
    # And the drive delivered it: Iq actual reaches the peak during the burst.
    iq_act = jump_run.motor["iq"][(states > lo) & (states < hi)]
    assert iq_act.max() > 0.95 * model.iq_peak, f"Iq actual peaked at {iq_act.max():.1f} A"


def test_takeoff_detected_on_the_crossing_state(jump_run: JumpRun, model: PlatformModel) -> None:
    burst = jump_run.transition(JumpPhase.BURST)
    flight = jump_run.transition(JumpPhase.FLIGHT)
    stamps = jump_run.motor["stamp"]
    q2 = model.q2(jump_run.motor["angle"])
    detect = model.q2_takeoff_detect
    after = np.nonzero((stamps > burst.stamp_ns) & (q2 >= detect))[0]
    assert len(after), f"no motor state after the burst start reached q2 >= {detect}"
    first = int(after[0])
    assert q2[first - 1] < detect
    # Each state is answered before the next one exists: the crossing state is the detection.
    assert flight.stamp_ns == stamps[first], (
        f"take-off detected at {flight.stamp_ns}, first state with q2 >= {detect} at "
        f"{stamps[first]} ({(flight.stamp_ns - stamps[first]) / 1e6:.2f} ms)")
    # The controller's q2 at detection is the model's inverse map of that sample.
    assert math.isclose(flight.q2, q2[first], abs_tol=1e-9), (flight.q2, q2[first])


def test_bag_holds_every_cycle_of_the_run(jump_run: JumpRun, recorded: RecordedBag) -> None:
    """One motor state per period from the first cycle to the scheduled end, all recorded."""
    expected = np.arange(PERIOD_NS, T_END + PERIOD_NS, PERIOD_NS, dtype=np.int64)
    bag = recorded.motor["stamp"]
    assert recorded.counts[topics.MOTOR_STATE.name] == len(bag)
    missing = np.setdiff1d(expected, bag)
    extra = np.setdiff1d(bag, expected)
    assert len(missing) == 0 and len(extra) == 0, (
        f"{jump_run.name}: bag holds {len(bag)} motor states; {len(missing)} cycles missing "
        f"(first {missing[:3]}), {len(extra)} unexpected stamps (first {extra[:3]})")
    # What crossed the topic is exactly what was recorded; every state has its knee state
    # and its command.
    assert np.array_equal(jump_run.motor["stamp"], bag)
    assert np.array_equal(recorded.knee["stamp"], bag)
    assert np.array_equal(recorded.command["stamp"], bag)


def test_monitor_tau_j_matches_recorded_motor_state(recorded: RecordedBag,
                                                    model: PlatformModel) -> None:
    m, k = recorded.motor, recorded.knee
    common, im, ik = np.intersect1d(m["stamp"], k["stamp"], return_indices=True)
    assert len(common) == len(m["stamp"]) == len(k["stamp"]), (
        f"motor states {len(m['stamp'])}, knee states {len(k['stamp'])}, matched {len(common)}")
    expected = model.tau_j(m["angle"][im], m["iq"][im])
    err = np.abs(k["tau"][ik] - expected)
    assert np.all(err <= 1e-9 * np.maximum(1.0, np.abs(expected))), \
        f"max |tau_J - K_T Iq k(q2)| = {err.max():.3g} N m at {common[int(err.argmax())]}"
    assert np.allclose(k["q2"][ik], model.q2(m["angle"][im]), rtol=0, atol=1e-9)
    assert np.abs(expected).max() > 200.0, "no burst-level torque among the recorded samples"


def test_bag_and_report_say_the_clock(jump_run: JumpRun) -> None:
    import yaml

    meta = yaml.safe_load((jump_run.bag_dir / "metadata.yaml").read_text())
    custom = meta["rosbag2_bagfile_information"]["custom_data"]
    assert custom["evrr.clock"] == "lockstep", custom
    assert jump_run.report is not None and jump_run.report.clock == "lockstep"
    assert jump_run.report.complete, jump_run.report.missing
    assert (jump_run.driver_loop or {}).get("clock") == "lockstep", jump_run.driver_loop


# ------------------------------------------------------------------------------ 2. determinism
def _payload_check(a: JumpRun, b: JumpRun) -> list[str]:
    return payload_differences(topic_payloads(a.bag_dir, DETERMINISTIC_TOPICS),
                               topic_payloads(b.bag_dir, DETERMINISTIC_TOPICS))


@pytest.mark.parametrize(("first", "second"), [("composed", "composed_loaded"),
                                               ("composed", "processes")],
                         ids=["idle_vs_loaded", "composed_vs_processes"])
def test_lockstep_runs_give_the_same_bag(runs: RunCache, first: str, second: str) -> None:
    """Idle and beside two busy processes; composed and as separate processes."""
    a, b = runs.get(first), runs.get(second)
    problems = _payload_check(a, b)
    print(f"\n[determinism] {first} {a.wall_s:.1f} s, {second} {b.wall_s:.1f} s of wall clock; "
          f"differences: {problems or 'none'}")
    assert not problems, problems


def test_canopen_backend_matches_sim_byte_for_byte(runs: RunCache) -> None:
    """The emulated Elmo over CANopen gives the sim backend's payloads exactly; the drive
    status differs only in the backend it names."""
    sim, can_run = runs.get("composed"), runs.get("canopen")
    assert [t.phase for t in can_run.transitions] == JUMP_SEQUENCE, can_run.phase_text()
    same = tuple(t for t in DETERMINISTIC_TOPICS if t != topics.DRIVE_STATUS.name)
    problems = payload_differences(topic_payloads(sim.bag_dir, same),
                                   topic_payloads(can_run.bag_dir, same))
    assert not problems, problems
    assert [s.backend for s in can_run.drive_status] == ["canopen"] * len(can_run.drive_status)
    assert [(s.state, s.statusword, s.error_code, s.fault, s.safe_stop, s.stamp_ns)
            for s in can_run.drive_status] == \
        [(s.state, s.statusword, s.error_code, s.fault, s.safe_stop, s.stamp_ns)
         for s in sim.drive_status]


# ------------------------------------------------------------------------------ 3. controller killed
def test_controller_killed_mid_burst_driver_stops_current(runs: RunCache,
                                                          model: PlatformModel) -> None:
    run = runs.get("kill_controller")
    assert [t.phase for t in run.transitions][-1] is JumpPhase.BURST, run.phase_text()
    assert run.exit_codes.get("jump_controller") == -signal.SIGKILL
    last = max(run.commands, key=lambda c: c.answers_stamp_ns)
    assert last.answers_stamp_ns == KILL_CONTROLLER_AT, "the controller answered past its kill"
    assert last.iq_command == model.iq_peak, "the controller was not in the burst when killed"
    stamps, iq = run.motor["stamp"], run.motor["iq"]
    assert abs(iq[stamps == KILL_CONTROLLER_AT][0]) > 0.5 * model.iq_peak
    # The state after the kill goes unanswered; the driver waits lockstep.timeout_ms of wall
    # clock, then zero current from the next cycle, quick stop the one after.
    stops = [s for s in run.drive_status if s.safe_stop]
    assert stops, f"no drive_status with safe_stop: {run.drive_status}"
    assert "lockstep: no command from 'jump_controller'" in stops[0].fault, stops[0].fault
    assert stops[0].stamp_ns == KILL_CONTROLLER_AT + 2 * PERIOD_NS, stops[0]
    off_from = stops[0].stamp_ns + CURRENT_LAG_CYCLES * PERIOD_NS
    late = stamps >= off_from
    assert late.sum() > 100, "too few motor states after the stop to see the current stay off"
    assert np.all(np.abs(iq[late]) < ZERO_CURRENT_A), \
        f"current after the safe stop: max {np.abs(iq[late]).max():.2f} A"
    assert stamps[-1] == T_END, "the clock did not go on without the lost controller"


# ------------------------------------------------------------------------------ 4. monitor killed
@pytest.mark.parametrize("name", ["kill_monitor", "kill_monitor_processes"])
def test_monitor_sigkill_leaves_readable_bag(runs: RunCache, name: str) -> None:
    from evrr_control.analysis.bag_reader import read_bag, read_raw

    run = runs.get(name)
    assert run.exit_codes.get("monitor") == -signal.SIGKILL, run.exit_codes
    raw = read_raw(run.bag_dir, [topics.MOTOR_STATE.name])
    assert not raw.complete and raw.problems, "the killed recording looks cleanly closed"
    crashed = read_bag(run.bag_dir, [topics.MOTOR_STATE.name])
    kept = sorted(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
                  for _, msg in crashed.get(topics.MOTOR_STATE.name))
    # Readable up to its last chunk: every cycle from the first, no hole. The monitor had
    # recorded up to the held time with at most PERMIT_MAX_QUEUED messages queued (its permit
    # says so), so the lost tail is at most that queue and one chunk.
    assert kept == list(range(PERIOD_NS, kept[-1] + PERIOD_NS, PERIOD_NS)), \
        f"{len(kept)} motor states readable, not every cycle from the first"
    tail_ms = (KILL_MONITOR_AT - kept[-1]) / 1e6
    print(f"\n[monitor SIGKILL] {len(kept)} motor states readable, the last {tail_ms:.0f} ms of "
          f"simulation before the kill lost; reader: {crashed.raw.source}; "
          f"problems: {crashed.problems}")
    assert tail_ms < 500.0, f"the last readable motor state is {tail_ms:.0f} ms before the kill"
    # The driver went on without its recorder, after a safe stop naming it.
    stops = [s for s in run.drive_status if s.safe_stop]
    assert stops and "participant 'monitor' holds the clock" in stops[0].fault, run.drive_status
    # analyze --repair makes it whole; then the independent reader opens it.
    proc = subprocess.run([str(VENV_BIN / "analyze"), str(run.bag_dir), "--repair", "--no-plot"],
                          capture_output=True, text=True, timeout=120, cwd=REPO_ROOT)
    assert proc.returncode in (0, 3), proc.stdout + proc.stderr  # 3: partial (no landing)
    assert "repaired" in proc.stdout
    repaired = read_recorded_bag(run.bag_dir)
    assert repaired.counts[topics.MOTOR_STATE.name] == len(kept)
    assert repaired.motor["stamp"].tolist() == kept


# ------------------------------------------------------------------------------ 5. README command
def test_readme_main_command(tmp_path: Path) -> None:
    """The main job on the real-time clock, as a user runs it: what holds on any load."""
    out_dir = tmp_path / "run"
    env = ros_env(DOMAINS.allocate())
    proc = subprocess.Popen(["bash", str(REPO_ROOT / "ros2_ws" / "evrr"), "jump", "--out-dir",
                             str(out_dir)], cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=180)
    finally:
        leftover = _kill_group(proc.pid)  # evrr_jump's nodes share its process group
    assert not leftover, "evrr_jump exited but left processes of its group running"
    png = out_dir / "jump_analysis.png"
    assert proc.returncode == 0, out[-3000:]
    assert "Jump report" in out and "jump height" in out and "real-time clock" in out, out[-3000:]
    assert f"[evrr_jump] bag: {out_dir / 'bag'}" in out, out[-3000:]
    assert f"[evrr_jump] plot: {png}" in out, out[-3000:]
    for phase in ("burst", "flight", "landing", "done"):
        assert f"-> {phase}" in out, out[-3000:]
    assert (out_dir / "bag" / "metadata.yaml").is_file()
    # The bag holds the run from its first command: recording had started before 'position'.
    bag = read_recorded_bag(out_dir / "bag")
    assert [t.phase for t in bag.transitions][:len(JUMP_SEQUENCE)] == JUMP_SEQUENCE
    positioning = next(t for t in bag.transitions if t.phase is JumpPhase.POSITIONING)
    assert bag.motor["stamp"][0] <= positioning.stamp_ns, (
        f"the bag's first motor state is {(bag.motor['stamp'][0] - positioning.stamp_ns) / 1e6:.0f}"
        " ms after the position command")
    # Every recorded motor state has its knee state (the recorder loses nothing on any load).
    assert np.array_equal(bag.motor["stamp"], bag.knee["stamp"])
    data = png.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 10_000


def _evrr_jump(out_dir: Path, *argv: str, busy: int = 0) -> str:
    """evrr_jump as a user runs it; busy: CPU-bound processes beside it. Its output."""
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(busy)]
    try:
        proc = subprocess.run([str(VENV_BIN / "evrr_jump"), "--out-dir", str(out_dir),
                               "--no-plot", *argv], cwd=REPO_ROOT,
                              env=ros_env(DOMAINS.allocate()), capture_output=True, text=True,
                              timeout=300)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    return out


def _report_lines(out: str) -> list[str]:
    lines = out.splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.startswith("Jump report"))
    last = next(i for i, ln in enumerate(lines) if ln.startswith("[evrr_jump] bag:"))
    return lines[first:last]


def test_evrr_jump_lockstep_twice_idle_and_loaded_same_report_same_payloads(tmp_path):
    idle = _evrr_jump(tmp_path / "idle", "--clock", "lockstep")
    loaded = _evrr_jump(tmp_path / "loaded", "--clock", "lockstep", busy=2)
    report = _report_lines(idle)
    assert any("lockstep clock" in ln for ln in report), report
    assert report == _report_lines(loaded)
    problems = payload_differences(topic_payloads(tmp_path / "idle" / "bag", DETERMINISTIC_TOPICS),
                                   topic_payloads(tmp_path / "loaded" / "bag",
                                                  DETERMINISTIC_TOPICS))
    assert not problems, problems
    print("\n" + "\n".join(report))


def _kill_group(pgid: int) -> bool:
    """Stop whatever is left of a process group (SIGINT, then SIGKILL); True if any was."""
    for sig, grace in ((signal.SIGINT, 5.0), (signal.SIGKILL, 2.0)):
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            return sig is not signal.SIGINT
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline:
            try:
                os.killpg(pgid, 0)
            except ProcessLookupError:
                return True
            time.sleep(0.05)
    return True
