"""Train a linear keypoint controller to fold with pycma, one candidate per env of a
vector env: each generation is `popsize` episodes stepped in parallel in Rust.

    pip install cma
    python examples/cma_fold.py --generations 60
"""

from __future__ import annotations

import argparse

import cma
import numpy as np

import clothwm


def evaluate(envs, params: np.ndarray, seed: int) -> np.ndarray:
    """Episode returns of one linear controller per env: action = tanh(W · obs + b)."""
    n, k = envs.num_envs, envs.single_observation_space.shape[0]
    weights = params[:, : 8 * k].reshape(n, 8, k)
    bias = params[:, 8 * k :]
    obs, _ = envs.reset(seed=[seed] * n)
    total = np.zeros(n)
    done = np.zeros(n, bool)
    while not done.all():
        actions = np.tanh(np.einsum("nak,nk->na", weights, obs) + bias).astype(np.float32)
        obs, reward, terminated, truncated, _ = envs.step(actions)
        total += np.where(done, 0.0, reward)
        done |= terminated | truncated
    return total


def main(argv=None) -> float:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--generations", type=int, default=60)
    p.add_argument("--popsize", type=int, default=16)
    p.add_argument("--sigma0", type=float, default=0.5)
    p.add_argument("--preset", default="quick")
    p.add_argument("--horizon", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    envs = clothwm.make_vec(args.popsize, preset=args.preset, horizon=args.horizon)
    k = envs.single_observation_space.shape[0]
    es = cma.CMAEvolutionStrategy(
        np.zeros(8 * k + 8), args.sigma0, {"popsize": args.popsize, "seed": args.seed + 1, "verbose": -9}
    )
    best = -np.inf
    for g in range(args.generations):
        candidates = np.array(es.ask())
        returns = evaluate(envs, candidates, args.seed)
        es.tell(list(candidates), list(-returns))  # pycma minimises
        best = max(best, returns.max())
        print(f"generation {g + 1:3d}: best return {returns.max():8.3f}, best so far {best:8.3f}")
    return best


if __name__ == "__main__":
    main()
