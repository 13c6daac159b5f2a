"""Keyword arguments of the envs -> dotted overrides of clothwm's env configuration."""

from __future__ import annotations

import json
import math
import numbers
import os
from typing import Any, Iterable, Mapping, Optional, Sequence, Tuple, Union

OBS_MODES = ("keypoints", "rgb", "both", "particles")


def toml_value(value: Any, key: str) -> str:
    """A Python value as a TOML literal (numbers, booleans, strings, lists of them)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{key} must be a finite number, got {value}")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v, key) for v in value) + "]"
    if hasattr(value, "item"):  # numpy scalars
        return toml_value(value.item(), key)
    raise TypeError(f"{key}: cannot use a {type(value).__name__} as a config value")


def _size(value: Union[int, Sequence[int]], name: str) -> Tuple[int, int]:
    """(height, width) from an int or a pair."""
    if isinstance(value, int) and not isinstance(value, bool):
        pair = (value, value)
    elif isinstance(value, (list, tuple)) and len(value) == 2:
        pair = (int(value[0]), int(value[1]))
    else:
        raise ValueError(f"{name} must be an int or a (height, width) pair, got {value!r}")
    if min(pair) < 1:
        raise ValueError(f"{name} must be at least 1 pixel, got {value!r}")
    return pair


def core_settings(
    obs_mode: Optional[str] = "keypoints",
    image_size: Union[None, int, Sequence[int]] = None,
    cloth: Optional[Sequence[int]] = None,
    horizon: Optional[int] = None,
    action_repeat: Optional[int] = None,
    variations: Optional[int] = None,
    variation_seed: Optional[int] = None,
    preset: Optional[str] = None,
    config: Union[None, str, "os.PathLike[str]"] = None,
    overrides: Optional[Mapping[str, Any]] = None,
) -> dict:
    """The env keyword arguments (ClothFoldEnv's, documented there) as the Rust side takes
    them: the preset or config file, and the (key, TOML value) pairs applied over it."""
    out: list = []
    if obs_mode is not None:
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {', '.join(OBS_MODES)}; got {obs_mode!r}")
        out.append(("observation.mode", toml_value(obs_mode, "obs_mode")))
    if image_size is not None:
        h, w = _size(image_size, "image_size")
        out += [("render.height", str(h)), ("render.width", str(w))]
    if cloth is not None:
        if not (isinstance(cloth, (list, tuple)) and len(cloth) == 2 and min(cloth) >= 2):
            raise ValueError(
                f"cloth is (particles along x, along z), each at least 2, e.g. (96, 58); got {cloth!r}"
            )
        out.append(("sim.cloth.grid", toml_value([int(c) for c in cloth], "cloth")))
    for key, value in (
        ("horizon", horizon),
        ("action_repeat", action_repeat),
        ("variations.count", variations),
        ("variations.seed", variation_seed),
    ):
        if value is not None:
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{key} must be a non-negative int, got {value!r}")
            out.append((key, str(value)))
    for key, value in (overrides or {}).items():
        out.append((str(key), toml_value(value, str(key))))
    return {"preset": preset, "config": config_path(config), "overrides": out}


def config_path(config: Union[None, str, "os.PathLike[str]"]) -> Optional[str]:
    """A config file's path as text, with a clear error when it is missing."""
    if config is None:
        return None
    path = os.fspath(config)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"config file {path!r} does not exist")
    return path


def iter_seeds(seed: Union[None, int, Iterable[Optional[int]]], n: int) -> list:
    """Per-env seeds of a vector reset: an int s seeds env i with s + i (Gymnasium's rule)."""
    if seed is None:
        return [None] * n
    if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):
        if seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {seed!r}")
        return [int(seed) + i for i in range(n)]
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must be an int, None or a list of {n} seeds; got {len(seeds)}")
    for s in seeds:
        if s is not None and (isinstance(s, bool) or not isinstance(s, numbers.Integral) or s < 0):
            raise ValueError(f"seeds must be non-negative ints or None, got {s!r}")
    return [None if s is None else int(s) for s in seeds]
