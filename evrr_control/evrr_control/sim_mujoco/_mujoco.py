"""The one place that imports mujoco: lazily, so evrr_control imports without it."""

from __future__ import annotations

from types import ModuleType

from .errors import MujocoUnavailableError


def import_mujoco() -> ModuleType:
    """The mujoco module, or MujocoUnavailableError saying `pip install mujoco`."""
    try:
        import mujoco
    except ImportError as exc:
        raise MujocoUnavailableError(exc) from None
    return mujoco
