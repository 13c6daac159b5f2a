"""clothwm: SoftGym's ClothFold as a Gymnasium env, simulated in Rust — no GPU, headless,
deterministic — with a vector env that steps all its envs on Rust threads.

    import gymnasium as gym
    import clothwm  # registers clothwm/ClothFold-v0

    env = gym.make("clothwm/ClothFold-v0", obs_mode="keypoints")
    envs = gym.make_vec("clothwm/ClothFold-v0", num_envs=4)   # or clothwm.make_vec(4)
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import Any

import gymnasium as gym

from ._core import PRESETS, EnvState
from .env import ClothFoldEnv, ScriptedPolicy
from .vector import ClothFoldVectorEnv

try:
    __version__ = version("clothwm")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0+unknown"

ENV_ID = "clothwm/ClothFold-v0"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="clothwm.env:ClothFoldEnv",
        vector_entry_point="clothwm.vector:ClothFoldVectorEnv",
    )


def make_vec(num_envs: int, **kwargs: Any) -> ClothFoldVectorEnv:
    """`num_envs` ClothFold envs stepped in Rust threads (ClothFoldVectorEnv's arguments)."""
    return ClothFoldVectorEnv(num_envs, **kwargs)


__all__ = [
    "ENV_ID",
    "PRESETS",
    "ClothFoldEnv",
    "ClothFoldVectorEnv",
    "EnvState",
    "ScriptedPolicy",
    "make_vec",
    "__version__",
]
