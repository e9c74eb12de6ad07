"""The errors of the MuJoCo engine: named, so a CLI can print them and exit 2."""

from __future__ import annotations

from pathlib import Path

from ..model.errors import ModelParameterError

INSTALL_HINT = "pip install mujoco"


class MujocoUnavailableError(ImportError):
    """The optional `mujoco` package is not installed (the rest of evrr_control works without)."""

    def __init__(self, cause: BaseException | None = None) -> None:
        detail = f" ({cause})" if cause is not None else ""
        super().__init__(f"the MuJoCo engine needs the mujoco package{detail}: {INSTALL_HINT}")


class MjcfMismatchError(ModelParameterError):
    """The compiled MJCF disagrees with a platform parameter: names the file, the parameter
    and both values."""

    def __init__(self, path: Path | str, parameter: str, mjcf_value: object,
                 model_value: object) -> None:
        super().__init__(parameter, mjcf_value, f"{model_value!r} (the platform's value)")
        self.path = str(path)
        self.parameter = parameter
        self.mjcf_value = mjcf_value
        self.model_value = model_value
        self.args = (f"{self.path}: {parameter} is {mjcf_value!r} in the MJCF but "
                     f"{model_value!r} in the platform parameters",)


class UnsupportedPlatformError(ModelParameterError):
    """A platform the MuJoCo model cannot represent exactly (e.g. l1 != l2)."""
