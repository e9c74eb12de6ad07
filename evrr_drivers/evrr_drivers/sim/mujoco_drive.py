"""MujocoDrive: the 'mujoco' backend, the simulated Elmo (CiA 402, current loop, encoder, SYNC
latch: sim.simulated_elmo, unchanged) with MuJoCo as its plant (evrr_control.sim_mujoco) in
place of the project's hybrid plant: the same pipeline on independent physics.

MuJoCo's control callback is process-wide, so one MujocoPlant steps at a time per process (one
driver, one axis). Errors at open(), i.e. at the driver's configure: mujoco not installed, an
MJCF that does not compile, a platform the model cannot represent (l1 != l2), each a
DriveConfigError naming the cause (the node exits 2 with autostart active)."""

from __future__ import annotations

from typing import Any

from ..units import DriveConfigError
from .backend import SimDrive


class MujocoDrive(SimDrive):
    backend_name = "mujoco"

    def make_plant(self, leg: Any, transmission: Any, motor: Any, plant_params: Any,
                   dt: float, q2_0: float) -> Any:
        from evrr_control.model.errors import ModelParameterError

        try:
            from evrr_control.sim_mujoco.errors import MujocoUnavailableError
            from evrr_control.sim_mujoco.plant import MujocoPlant
        except ImportError as exc:
            raise DriveConfigError("backend", "mujoco",
                                   f"the mujoco package installed (pip install mujoco): {exc}"
                                   ) from exc
        try:
            return MujocoPlant(leg, transmission, motor, plant_params, dt=dt, q2_0=q2_0)
        except MujocoUnavailableError as exc:
            raise DriveConfigError("backend", "mujoco", str(exc)) from exc
        except ModelParameterError as exc:  # an MJCF/platform mismatch names its parameter
            raise DriveConfigError("backend", "mujoco",
                                   f"a platform MuJoCo can model ({exc})") from exc
