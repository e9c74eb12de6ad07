"""An independent physics engine for the 1-DOF platform: MuJoCo (optional `mujoco` package).

MujocoPlant has PlatformPlant's interface; physics_crosscheck runs the same burst on both.
Nothing here imports mujoco until an engine is built, so evrr_control works without it.
"""

from .errors import MjcfMismatchError, MujocoUnavailableError, UnsupportedPlatformError
from .mjcf import SHIPPED_MJCF

__all__ = ["SHIPPED_MJCF", "MjcfMismatchError", "MujocoUnavailableError",
           "UnsupportedPlatformError"]
