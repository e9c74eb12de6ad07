"""Fixtures shared by all EVRR-K tests (see tests/support/ros_processes.py).

- ros_domain: a ROS_DOMAIN_ID no other test of this run gets.
- ros_env: ros_domain put into os.environ with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (for
  in-process rclpy); returns the id. Restored after the test.
- ros_session: an in-process RosSession (own rclpy Context, executor thread) on ros_env.
- node_process: factory(argv, name=None, domain_id=None, env=None) -> started NodeProcess on
  ros_domain (or domain_id, or exactly env), output under tmp_path; every process still
  running at teardown is stopped (SIGINT).
Parallel pytest runs on one machine: give each its own EVRR_TEST_DOMAIN_BASE/COUNT.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # `tests.support` importable however pytest is started
    sys.path.insert(0, str(REPO_ROOT))

from tests.support.ros_processes import DOMAINS, NodeProcess, RosSession  # noqa: E402


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: takes more than ~10 s (still runs in CI)")


@pytest.fixture
def ros_domain() -> int:
    return DOMAINS.allocate()


@pytest.fixture
def ros_env(ros_domain: int, monkeypatch: pytest.MonkeyPatch) -> int:
    monkeypatch.setenv("ROS_DOMAIN_ID", str(ros_domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    return ros_domain


@pytest.fixture
def ros_session(ros_env: int):
    session = RosSession(ros_env)
    try:
        yield session
    finally:
        session.close()


@pytest.fixture
def node_process(request: pytest.FixtureRequest, tmp_path: Path):
    """factory(argv, name=None, domain_id=None, env=None) -> started NodeProcess. Without
    domain_id the test's ros_domain is used (allocated on first use); with env the process
    gets exactly that environment."""
    started: list[NodeProcess] = []

    def start(argv, name: str | None = None, domain_id: int | None = None, **kwargs) -> NodeProcess:
        label = name or Path(str(argv[0])).name
        if domain_id is None and kwargs.get("env") is None:
            domain_id = request.getfixturevalue("ros_domain")
        proc = NodeProcess(
            argv, domain_id=domain_id, log_path=tmp_path / f"{label}-{len(started)}.log", **kwargs,
        )
        started.append(proc.start())
        return proc

    yield start
    for proc in started:
        if proc.running:
            proc.stop()
