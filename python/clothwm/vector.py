"""`ClothFoldVectorEnv`: n ClothFold envs stepped together on Rust threads."""

from __future__ import annotations

import numbers
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _core
from ._config import core_settings, iter_seeds
from .env import ACTION_DIM, as_action, observation_spaces

INFO_KEYS = (
    "performance",
    "normalized_performance",
    "held",
    "step",
    "variation",
    "non_finite_positions",
)


class ClothFoldVectorEnv(VectorEnv):
    """`num_envs` ClothFold envs of one configuration, stepped in parallel by Rust threads
    with the GIL released, their observations written into one preallocated batch.

    Env i gives what a lone `ClothFoldEnv` gives: `reset(seed=[s0, s1, ...])` seeds env i
    as the lone env's `reset(seed=si)` (an int s seeds env i with s + i), and each env's
    episode ends and restarts as Gymnasium's next-step autoreset says: the step after the
    one that returned truncated resets that env (its action is ignored, reward 0).

    Takes ClothFoldEnv's keyword arguments, and:
        num_threads: threads to step on (default: one per core).
        sim_threads: most threads one env's physics may use per frame (default 0: no
            cap). On 2 cores 1 and 0 step n = 2, 4, 8 envs equally fast, within noise.
        copy: return a copy of the batch arrays (default True); False returns the arrays
            themselves, which the next step overwrites.

    `info` holds, per env, performance, normalized_performance, held ((n, 2), -1 for
    nothing), step, variation, non_finite_positions (the positions that came out of a
    substep NaN or infinite this episode and were put back: 0 unless the simulation blew
    up) and keypoints ((n, K), whatever the observation mode), each with Gymnasium's
    "_key" mask.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        num_threads: Optional[int] = None,
        sim_threads: Optional[int] = None,
        copy: bool = True,
        **env_kwargs: Any,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        try:
            settings = core_settings(**env_kwargs)
        except TypeError as e:
            raise TypeError(f"ClothFoldVectorEnv takes ClothFoldEnv's keyword arguments: {e}") from None
        self._core = _core.VecEnv(
            num_envs, num_threads=num_threads, sim_threads=sim_threads, **settings
        )
        desc = self._core.describe()
        self.num_envs = num_envs
        self.copy = copy
        self._mode = desc["obs_mode"]
        self.single_action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.single_observation_space, _, _ = observation_spaces(desc)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._keypoints = np.zeros((num_envs, desc["keypoint_len"]), np.float32)
        self._rgb = (
            np.zeros((num_envs, *desc["image_shape"]), np.uint8) if self._mode != "keypoints" else None
        )
        self.metadata = dict(self.metadata, render_fps=100.0 / desc["action_repeat"])

    @property
    def num_threads(self) -> int:
        """Threads the envs are stepped on."""
        return self._core.num_threads

    def _observation(self) -> Any:
        take = np.copy if self.copy else (lambda a: a)
        if self._mode == "keypoints":
            return take(self._keypoints)
        if self._mode == "rgb":
            return take(self._rgb)
        return {"keypoints": take(self._keypoints), "rgb": take(self._rgb)}

    def _infos(self, outcomes: Mapping[str, np.ndarray]) -> dict:
        mask = np.ones(self.num_envs, dtype=bool)
        infos: dict = {}
        for key in INFO_KEYS:
            infos[key] = outcomes[key]
            infos["_" + key] = mask
        infos["keypoints"] = self._keypoints.copy()
        infos["_keypoints"] = mask
        return infos

    def reset(
        self,
        *,
        seed: Union[None, int, Sequence[Optional[int]]] = None,
        options: Optional[dict] = None,
    ) -> Tuple[Any, dict]:
        seeds = iter_seeds(seed, self.num_envs)
        super().reset(seed=seeds[0] if isinstance(seed, numbers.Integral) else None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; none are supported")
        self._core.reset(seeds, self._keypoints, self._rgb)
        return self._observation(), self._infos(self._core.outcomes())

    def step(self, actions: Any) -> Tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict]:
        a = as_action(actions, (self.num_envs, ACTION_DIM))
        self._core.step(a, self._keypoints, self._rgb)
        o = self._core.outcomes()
        return self._observation(), o["reward"], o["terminated"], o["truncated"], self._infos(o)
