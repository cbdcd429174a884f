"""Gymnasium environments of the twin (``pip install 'twin[gym]'``; docs/python-api.md).

Importing this package registers :data:`ENV_ID`::

    import gymnasium as gym
    import twin.envs  # noqa: F401 - registers the environment

    env = gym.make("twin/DualFisheyeServo-v0", difficulty="d1", width=64)
    # or, without the import: gym.make("twin.envs:twin/DualFisheyeServo-v0", ...)
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - depends on the installation
    raise ImportError("twin.envs needs Gymnasium: pip install 'twin[gym]'") from exc

from twin.envs.servo_env import ACTION_BOUNDS, DualFisheyeServoEnv

#: The environment's registered id.
ENV_ID = "twin/DualFisheyeServo-v0"


def register_envs() -> None:
    """Register :data:`ENV_ID` with Gymnasium (once)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="twin.envs.servo_env:DualFisheyeServoEnv")


register_envs()

__all__ = ["ACTION_BOUNDS", "ENV_ID", "DualFisheyeServoEnv", "register_envs"]
