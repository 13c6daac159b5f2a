"""Env steps per second from Python, to compare with `clothwm env bench` on the same
settings, and the vector env's speed-up over one env. Prints one JSON object.

    python python/bench/bench_env.py                       # 49 x 30 cloth, SoftGym's default
    clothwm env bench --no-render --json                   # the same env from Rust

The lone env is driven by the scripted fold, as `clothwm env bench` is; the vector envs by
uniform random actions (one fixed sequence), each env stepping `--steps` steps, and are
compared with one lone env driven by the same actions.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import clothwm


def lone_scripted(steps: int, kw: dict) -> float:
    env = clothwm.ClothFoldEnv(**kw)
    policy = clothwm.ScriptedPolicy()
    env.reset(seed=0)
    env.step(policy(env))  # warm-up: first frame buffers
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(policy(env))
        if terminated or truncated:
            env.reset(seed=0)
    return steps / (time.perf_counter() - start)


def lone_random(steps: int, actions: np.ndarray, kw: dict) -> float:
    env = clothwm.ClothFoldEnv(**kw)
    env.reset(seed=0)
    start = time.perf_counter()
    for t in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[t])
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def vector(n: int, steps: int, actions: np.ndarray, kw: dict, sim_threads=None) -> float:
    envs = clothwm.make_vec(n, sim_threads=sim_threads, **kw)
    envs.reset(seed=0)
    batch = [np.ascontiguousarray(np.repeat(actions[t][None], n, axis=0)) for t in range(steps)]
    start = time.perf_counter()
    for t in range(steps):
        envs.step(batch[t])
    return n * steps / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=200, help="env steps per timed run (per env)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs; the fastest is reported")
    p.add_argument("--cloth", default="49x30", help="particles along x and z")
    p.add_argument("--obs-mode", default="keypoints", choices=["keypoints", "rgb", "both"])
    p.add_argument("--vector", default="1,2,4,8", help="vector sizes to time")
    args = p.parse_args()
    nx, nz = (int(v) for v in args.cloth.lower().split("x"))
    kw = dict(cloth=(nx, nz), obs_mode=args.obs_mode)
    actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, 8)).astype(np.float32)

    best = lambda f: max(f() for _ in range(args.repeats))  # noqa: E731
    out = {
        "cloth": [nx, nz],
        "obs_mode": args.obs_mode,
        "steps": args.steps,
        "repeats": args.repeats,
        "cpus": os.cpu_count(),
        "lone_scripted_steps_per_s": best(lambda: lone_scripted(args.steps, kw)),
        "lone_random_steps_per_s": best(lambda: lone_random(args.steps, actions, kw)),
        "vector": {},
    }
    for n in (int(v) for v in args.vector.split(",")):
        rate = best(lambda: vector(n, args.steps, actions, kw))
        one_each = best(lambda: vector(n, args.steps, actions, kw, sim_threads=1))
        out["vector"][str(n)] = {
            "steps_per_s": rate,
            "speedup_over_lone": rate / out["lone_random_steps_per_s"],
            "steps_per_s_one_physics_thread_each": one_each,
        }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
