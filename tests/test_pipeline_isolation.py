"""One pipeline cannot command another: evrr_jump runs on a ROS domain leased for the run
(evrr_msgs_py.domain_lease), and a driver that sees a second /evrr/motor_state publisher on
its domain safe-stops and says why."""

from __future__ import annotations

import subprocess
from pathlib import Path

from evrr_msgs_py.domain_lease import LOCK_DIR_VAR, RUN_DOMAINS, lease_domain, try_lease

from evrr_msgs_py import topics
from tests.support.pipeline import payload_differences, topic_payloads
from tests.support.ros_processes import VENV_BIN, NodeProcess, ros_env, wait_until

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
STREAMS = (topics.MOTOR_STATE.name, topics.CURRENT_COMMAND.name, topics.SIM_TRUTH.name,
           topics.JUMP_PHASE.name, topics.DRIVE_STATUS.name, topics.JUMP_REPORT.name)


def test_a_leased_domain_is_not_leased_twice_and_is_freed_on_release(tmp_path,
                                                                     monkeypatch) -> None:
    monkeypatch.setenv(LOCK_DIR_VAR, str(tmp_path))  # apart from running evrr_jump jobs
    first = lease_domain(RUN_DOMAINS)
    second = lease_domain(RUN_DOMAINS)
    assert first.domain_id != second.domain_id
    assert try_lease(first.domain_id) is None
    first.release()
    again = try_lease(first.domain_id)
    assert again is not None
    again.release()
    second.release()


def test_two_evrr_jump_runs_at_once_both_complete_with_their_own_samples(tmp_path: Path,
                                                                        ros_domain: int) -> None:
    """Started together from one shell (one ROS_DOMAIN_ID): each leases its own domain; on
    the lockstep clock both bags then hold exactly the same payloads, which they could not if
    either had taken the other's commands or samples."""
    env = ros_env(ros_domain)
    runs = [tmp_path / "a", tmp_path / "b"]
    procs = [subprocess.Popen([str(VENV_BIN / "evrr_jump"), "--clock", "lockstep", "--out-dir",
                               str(run), "--no-plot"], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for run in runs]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    for proc, out in zip(procs, outs, strict=True):
        assert proc.returncode == 0, out[-3000:]
    domains = [next(ln for ln in out.splitlines() if "starting pipeline" in ln) for out in outs]
    assert domains[0] != domains[1], domains
    problems = payload_differences(topic_payloads(runs[0] / "bag", STREAMS),
                                   topic_payloads(runs[1] / "bag", STREAMS))
    assert not problems, problems


def test_a_second_driver_on_one_domain_makes_both_safe_stop(tmp_path: Path,
                                                            ros_domain: int) -> None:
    argv = [str(VENV_BIN / "driver_node"), "--ros-args", "--params-file",
            str(CONFIG / "platform_1dof.yaml"), "--params-file", str(CONFIG / "driver.yaml")]
    drivers = [NodeProcess(argv, domain_id=ros_domain, log_path=tmp_path / f"driver{i}.log")
               for i in range(2)]
    try:
        for d in drivers:
            d.start()
        said = "safe stop: another publisher of /evrr/motor_state"
        assert wait_until(lambda: all(said in d.output() for d in drivers), 60.0), \
            [d.output()[-2000:] for d in drivers]
    finally:
        codes = [d.stop() for d in drivers]
    assert codes == [0, 0], [d.output()[-2000:] for d in drivers]
