"""backend: mujoco, the simulated Elmo on MuJoCo's physics: built by the factory, it follows
the sim backend's drive through the same open-loop burst (the two engines agree to ~1e-7 on
the platform, physics_crosscheck), refuses a platform MuJoCo cannot model at open (the
driver's configure), and runs the whole jump as `evrr_jump --backend mujoco`."""

from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path

import pytest
from evrr_control.platform_params import default_platform
from evrr_drivers.backends import BACKENDS, make_drive
from evrr_drivers.driver.config import ALL_PARAM_SPECS, drive_config
from evrr_drivers.units import DriveConfigError
from evrr_msgs_py.drive import DriveRequestKind, DriveState

from tests.support.ros_processes import DOMAINS, REPO_ROOT, VENV_BIN, ros_env

PERIOD_S = 1e-3
BURST_A = 92.0


def _drive(backend: str, platform=None):
    values = {s.name: s.default for s in ALL_PARAM_SPECS}
    return make_drive(backend, drive_config(backend, values, platform or default_platform(),
                                            PERIOD_S))


def _burst(backend: str, cycles: int) -> list[tuple[float, float, float]]:
    """Enable, then the peak current: (motor angle, motor speed, Iq actual) per cycle."""
    drive = _drive(backend)
    drive.open()
    try:
        drive.request(DriveRequestKind.ENABLE)
        for _ in range(20):
            if drive.exchange(0.0).state is DriveState.OPERATION_ENABLED:
                break
        else:
            raise AssertionError(f"{backend}: drive not enabled")
        out = []
        for _ in range(cycles):
            fb = drive.exchange(BURST_A)
            out.append((fb.motor_angle, fb.motor_speed, fb.iq_actual))
        assert drive.sim_truth() is not None
        return out
    finally:
        drive.close()


def test_mujoco_is_a_backend_of_the_factory_and_the_driver():
    assert "mujoco" in BACKENDS
    assert _drive("mujoco").backend_name == "mujoco"


def test_the_mujoco_drive_follows_the_sim_drive_through_a_burst():
    """150 ms of the burst (knee extending, current at the envelope): the same encoder
    counts and currents on both engines, to within a few counts."""
    sim, mj = _burst("sim", 150), _burst("mujoco", 150)
    assert mj[-1][0] - mj[0][0] > 10.0, "the motor turned (rad)"
    for k, (a, b) in enumerate(zip(sim, mj, strict=True)):
        assert b[0] == pytest.approx(a[0], abs=2e-3), k  # motor angle, rad (~100 counts)
        assert b[2] == pytest.approx(a[2], abs=0.5), k   # Iq actual, A


def test_a_platform_mujoco_cannot_model_is_refused_at_open():
    from evrr_control.model.leg import Leg

    base = default_platform()
    params = dataclasses.replace(base.leg.params, l1=base.leg.params.l1 * 1.1)
    unequal = dataclasses.replace(base, leg=Leg(params))  # l1 != l2: not exact in the MJCF
    drive = _drive("mujoco", unequal)
    with pytest.raises(DriveConfigError, match="mujoco"):
        drive.open()


def test_evrr_jump_on_the_mujoco_backend_completes_every_phase(tmp_path: Path):
    proc = subprocess.run(
        [str(VENV_BIN / "evrr_jump"), "--backend", "mujoco", "--clock", "lockstep",
         "--no-plot", "--out-dir", str(tmp_path / "run")],
        cwd=REPO_ROOT, env=ros_env(DOMAINS.allocate()), capture_output=True, text=True,
        timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert "mujoco backend" in out, out[-3000:]
    for phase in ("positioning", "ready", "burst", "flight", "landing", "done"):
        assert f"-> {phase}" in out, (phase, out[-3000:])
