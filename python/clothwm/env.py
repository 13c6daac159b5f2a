"""`ClothFoldEnv`: SoftGym's ClothFold as a Gymnasium env, simulated by clothwm in Rust."""

from __future__ import annotations

import numbers
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _core
from ._config import _size, core_settings

ACTION_DIM = _core.ACTION_DIM


def as_action(action: Any, shape: Tuple[int, ...] = (ACTION_DIM,)) -> np.ndarray:
    """`action` as a C-contiguous float32 array of `shape`, or a clear error."""
    a = np.asarray(action)
    if a.dtype.kind not in "fiu":
        raise TypeError(
            f"an action is {ACTION_DIM} numbers in [-1, 1] (dx, dy, dz, pick per picker); "
            f"got an array of dtype {a.dtype}"
        )
    if a.shape != shape:
        raise ValueError(
            f"an action must have shape {shape} (dx, dy, dz, pick per picker); got {a.shape}"
        )
    return np.ascontiguousarray(a, dtype=np.float32)


def observation_spaces(desc: Mapping[str, Any]) -> Tuple[spaces.Space, spaces.Box, spaces.Box]:
    """(the observation space of the mode, the keypoint box, the image box) of one env."""
    keypoints = spaces.Box(-np.inf, np.inf, (desc["keypoint_len"],), np.float32)
    rgb = spaces.Box(0, 255, tuple(desc["image_shape"]), np.uint8)
    mode = desc["obs_mode"]
    if mode == "keypoints":
        return keypoints, keypoints, rgb
    if mode == "rgb":
        return rgb, keypoints, rgb
    if mode == "particles":
        n = desc["num_particles"]
        particles = spaces.Dict(
            {
                "particles": spaces.Box(-np.inf, np.inf, (n, 3), np.float32),
                "pickers": spaces.Box(-np.inf, np.inf, (2, 3), np.float32),
                "held": spaces.Box(-1, n - 1, (2,), np.int32),
            }
        )
        return particles, keypoints, rgb
    return spaces.Dict({"keypoints": keypoints, "rgb": rgb}), keypoints, rgb


class ClothFoldEnv(gym.Env):
    """Fold a cloth in half with two pickers (SoftGym's ClothFold), simulated in Rust.

    Actions are 8 floats in [-1, 1]: (dx, dy, dz, pick) for each picker, each displacement
    scaled to 1 cm per physics frame, a picker grasping while its pick value is above 0.
    The reward is SoftGym's: the negative mean distance between the cloth's two halves plus
    a penalty for dragging the other half. Episodes never terminate; they are truncated at the
    horizon (100 steps by default).

    Keyword arguments (None keeps the configuration's value):
        obs_mode: "keypoints" (78 floats: 24 cloth points and the two pickers, metres),
            "rgb" (an (H, W, 3) uint8 camera image), "both" (a Dict of the two) or
            "particles" (a Dict: "particles", every particle's position, (N, 3) float32;
            "pickers", their centres, (2, 3); "held", the particle each holds, (2,) int32,
            -1 for none). Particles need one cloth size: no variations.
        image_size: the observation image, an int or (height, width). Default 64.
        cloth: particles along x and z, e.g. (96, 58) (SoftGym's). Default 49 × 30 (a
            0.6 × 0.368 m cloth at 0.0125 m spacing).
        horizon: env steps per episode. Default 100.
        action_repeat: physics frames per env step. Default 8.
        variations: number of random cloth sizes and rotations (0: one fixed cloth);
            `reset(seed=s)` picks variation s mod count. variation_seed draws the list.
        preset: "smoke", "quick", "paper", "paper-variations", "decide" or "decide-pixels": that
            preset's [env] section.
        config: a clothwm TOML config file (its [env] section), instead of a preset.
        overrides: more settings by dotted key under env, e.g. {"sim.solver.substeps": 10}.
        render_mode: "rgb_array" to have render() return frames.
        render_size: render()'s frame, an int or (height, width). Default 256.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 12.5}

    def __init__(
        self,
        *,
        render_mode: Optional[str] = None,
        render_size: Union[int, Sequence[int]] = 256,
        **settings: Any,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        # The env's settings (obs_mode to overrides, above) are `core_settings`' keywords.
        self._core = _core.Env(**core_settings(**settings))
        self.render_mode = render_mode
        self._render_hw = _size(render_size, "render_size")
        desc = self._core.describe()
        self._mode = desc["obs_mode"]
        if self._mode == "particles" and desc["variations"] > 0:
            raise ValueError(
                "obs_mode='particles' observes a fixed number of particles, and cloth "
                f"variations (variations={desc['variations']}) change the cloth's size at every "
                "reset; use variations=0, or obs_mode='keypoints'"
            )
        self.horizon = desc["horizon"]
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self.observation_space, _, _ = observation_spaces(desc)
        self.metadata = dict(self.metadata, render_fps=100.0 / desc["action_repeat"])

    def _obs(self, keypoints: np.ndarray, rgb: Optional[np.ndarray]) -> Any:
        if self._mode == "keypoints":
            return keypoints
        if self._mode == "rgb":
            return rgb
        if self._mode == "particles":
            particles, pickers, held = self._core.particles()
            return {"particles": particles, "pickers": pickers, "held": held}
        return {"keypoints": keypoints, "rgb": rgb}

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[dict] = None
    ) -> Tuple[Any, dict]:
        """Starts an episode. `seed` seeds this and the following episodes (with variations,
        episode seed s uses variation s mod count; clothwm's CLI and datasets number them the
        same way). `options={"state": s}` continues from a `get_state()` snapshot instead."""
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
                raise ValueError(f"seed must be a non-negative int, got {seed!r}")
            seed = int(seed)
        super().reset(seed=seed)
        options = dict(options or {})
        state = options.pop("state", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; the one option is 'state'")
        if state is not None:
            self.set_state(state)
            keypoints, rgb = self._core.observation()
            return self._obs(keypoints, rgb), self._core.info()
        keypoints, rgb, info = self._core.reset(seed)
        return self._obs(keypoints, rgb), info

    def step(self, action: Any) -> Tuple[Any, float, bool, bool, dict]:
        keypoints, rgb, reward, terminated, truncated, info = self._core.step(as_action(action))
        return self._obs(keypoints, rgb), float(reward), terminated, truncated, info

    def render(self) -> Optional[np.ndarray]:
        """The current state as an (H, W, 3) uint8 frame of `render_size` (render_mode
        "rgb_array"); None without a render mode, as Gymnasium's envs do."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        h, w = self._render_hw
        return self._core.render(w, h)

    def render_frame(self, width: int, height: int) -> np.ndarray:
        """The current state at any size, whatever the render mode."""
        return self._core.render(int(width), int(height))

    def get_state(self) -> "_core.EnvState":
        """A snapshot of the episode: `set_state` (or `reset(options={"state": s})`) goes
        back to it, and the steps after give exactly what they gave after the snapshot."""
        return self._core.state()

    def set_state(self, state: "_core.EnvState") -> None:
        if not isinstance(state, _core.EnvState):
            raise TypeError(f"set_state takes a state from get_state(), got {type(state).__name__}")
        self._core.restore(state)

    def describe(self) -> dict:
        """The env's shape: keypoint_len, image_shape, obs_mode, horizon, action_repeat,
        variations, cloth_grid (particles along x and z) and num_particles."""
        return self._core.describe()

    def config_toml(self) -> str:
        """The env's whole configuration as TOML, every default filled in."""
        return self._core.config_toml()


class ScriptedPolicy:
    """The scripted fold (the oracle behind every plot's top line): it reads the cloth's
    corners from the env, so it works in every observation mode.

        policy = ScriptedPolicy()
        obs, info = env.reset(seed=0)
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(env))
            if terminated or truncated:
                break
    """

    def __init__(self) -> None:
        self._policy = _core.ScriptedPolicy()

    def __call__(self, env: gym.Env) -> np.ndarray:
        inner = env.unwrapped
        if not isinstance(inner, ClothFoldEnv):
            raise TypeError(f"ScriptedPolicy acts on a ClothFoldEnv, got {type(inner).__name__}")
        return self._policy.act(inner._core)
