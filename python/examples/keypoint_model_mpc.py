"""Plan a fold with a learned keypoint model: model-predictive control by CEM, scored by
the fold's performance measure evaluated on the model's predicted keypoints.

The model is not clothwm's MDN-RNN but a simpler, more structured one: one small MLP shared
by all 24 keypoints, predicting each keypoint's next displacement from its height, its
position relative to each picker, each picker's action and grasp flag, and the previous
step's motion (which says whether the keypoint moved with a picker, i.e. is held). The
pickers move as commanded, clipped to the box their positions have spanned in the data.

The procedure is the study's planning variant's (`kp-plan`): random rollouts, then real
episodes planned with the model, the model refitted on every real rollout after each one.

    pip install ./python
    python python/examples/keypoint_model_mpc.py --seed 0
"""

from __future__ import annotations

import argparse
import time
import tomllib  # Python >= 3.11

import numpy as np

import clothwm

KEYPOINT_COLS, KEYPOINT_ROWS = 6, 4  # [env.observation] keypoint_grid
NUM_KEYPOINTS = KEYPOINT_COLS * KEYPOINT_ROWS
# The fold's pairs among the keypoints: column c with column 5 - c, row by row; B (the
# half that should stay) is the second of each pair.
PAIRS = [(r * KEYPOINT_COLS + c, r * KEYPOINT_COLS + KEYPOINT_COLS - 1 - c)
         for r in range(KEYPOINT_ROWS) for c in range(KEYPOINT_COLS // 2)]
A_SIDE = np.array([a for a, _ in PAIRS])
B_SIDE = np.array([b for _, b in PAIRS])


def keypoint_performance(kp: np.ndarray, kp0: np.ndarray, drag_weight: float) -> np.ndarray:
    """SoftGym's ClothFold performance on keypoints (..., 24, 3) instead of all particles."""
    fold = np.linalg.norm(kp[..., A_SIDE, :] - kp[..., B_SIDE, :], axis=-1).mean(-1)
    drag = np.linalg.norm(kp[..., B_SIDE, :] - kp0[..., B_SIDE, :], axis=-1).mean(-1)
    return -fold - drag_weight * drag


def split(obs: np.ndarray):
    return obs[..., : 3 * NUM_KEYPOINTS].reshape(*obs.shape[:-1], NUM_KEYPOINTS, 3), obs[
        ..., 3 * NUM_KEYPOINTS :
    ].reshape(*obs.shape[:-1], 2, 3)


def features(kp, pk, act, prev_kp, prev_pk, prev_act, step_m, threshold):
    """Per-keypoint inputs (B, 24, F) in decimetres: translation-free, shared by keypoints."""
    b = kp.shape[0]
    moved = (kp - prev_kp) * 10
    out = [kp[..., 1:2] * 10, moved]
    for i in range(2):
        rel = (pk[:, None, i] - kp) * 10
        pick = np.broadcast_to((act[:, None, 4 * i + 3 : 4 * i + 4] > threshold), (b, NUM_KEYPOINTS, 1))
        prev_pick = np.broadcast_to((prev_act[:, None, 4 * i + 3 : 4 * i + 4] > threshold), (b, NUM_KEYPOINTS, 1))
        command = np.broadcast_to(act[:, None, 4 * i : 4 * i + 3] * step_m * 10, (b, NUM_KEYPOINTS, 3))
        picker_moved = np.broadcast_to((pk - prev_pk)[:, None, i] * 10, (b, NUM_KEYPOINTS, 3))
        follows = np.linalg.norm(moved - picker_moved, axis=-1, keepdims=True)
        out += [rel, np.linalg.norm(rel, axis=-1, keepdims=True), pick, prev_pick, command,
                picker_moved, follows]
    return np.concatenate(out, -1).astype(np.float32)


class Mlp:
    """ReLU MLP trained by Adam on mean squared error, backpropagation by hand."""

    def __init__(self, sizes, rng):
        self.w = [rng.normal(0, np.sqrt(2 / a), (a, b)).astype(np.float32) for a, b in zip(sizes, sizes[1:])]
        self.b = [np.zeros(b, np.float32) for b in sizes[1:]]
        self.moments = [(np.zeros_like(p), np.zeros_like(p)) for p in self.w + self.b]
        self.t = 0

    def __call__(self, x, keep=False):
        layers = [x]
        for i, (w, b) in enumerate(zip(self.w, self.b)):
            x = x @ w + b
            if i < len(self.w) - 1:
                x = np.maximum(x, 0)
            layers.append(x)
        return (x, layers) if keep else x

    def train_step(self, x, y, lr):
        out, layers = self(x, keep=True)
        g = 2 * (out - y) / y.size
        grads_w, grads_b = [None] * len(self.w), [None] * len(self.w)
        for i in reversed(range(len(self.w))):
            grads_w[i], grads_b[i] = layers[i].T @ g, g.sum(0)
            if i > 0:
                g = (g @ self.w[i].T) * (layers[i] > 0)
        self.t += 1
        for p, grad, (m, v) in zip(self.w + self.b, grads_w + grads_b, self.moments):
            m *= 0.9
            m += 0.1 * grad
            v *= 0.999
            v += 0.001 * grad * grad
            p -= lr * (m / (1 - 0.9**self.t)) / (np.sqrt(v / (1 - 0.999**self.t)) + 1e-8)


def transitions(episodes):
    """Rows (kp, pk, act, prev kp, prev pk, prev act, next kp, next pk) of every step."""
    rows = [[] for _ in range(8)]
    for obs, actions in episodes:
        kp, pk = split(obs)
        prev_kp = np.concatenate([kp[:1], kp[:-2]])
        prev_pk = np.concatenate([pk[:1], pk[:-2]])
        prev_act = np.concatenate([np.zeros((1, 8), np.float32), actions[:-1]])
        for r, v in zip(rows, [kp[:-1], pk[:-1], actions, prev_kp, prev_pk, prev_act, kp[1:], pk[1:]]):
            r.append(v)
    return [np.concatenate(r) for r in rows]


class KeypointModel:
    def __init__(self, step_m, threshold, hidden, epochs, lr, members, rng):
        self.step_m, self.threshold, self.members = step_m, threshold, members
        self.hidden, self.epochs, self.lr, self.rng = hidden, epochs, lr, rng

    def fit(self, episodes):
        kp, pk, act, pkp, ppk, pact, kp2, pk2 = transitions(episodes)
        x = features(kp, pk, act, pkp, ppk, pact, self.step_m, self.threshold).reshape(-1, self.input_dim)
        y = ((kp2 - kp) * 100).reshape(-1, 3).astype(np.float32)  # centimetres
        self.nets = [Mlp([self.input_dim, self.hidden, self.hidden, 3], self.rng) for _ in range(self.members)]
        for net in self.nets:
            for _ in range(self.epochs):
                order = self.rng.permutation(len(x))
                for i in range(0, len(x), 256):
                    batch = order[i : i + 256]
                    net.train_step(x[batch], y[batch], self.lr)
        seen = np.concatenate([pk, pk2])
        self.low, self.high = seen.min((0, 1)), seen.max((0, 1))

    # Height and motion, then per picker: offset, distance, grasp now and before, command,
    # the picker's motion and how far the keypoint's motion was from it.
    input_dim = 4 + 2 * 13

    def predict(self, kp, pk, act, pkp, ppk, pact):
        x = features(kp, pk, act, pkp, ppk, pact, self.step_m, self.threshold).reshape(-1, self.input_dim)
        # An ensemble's mean (one member: that member).
        kp_next = kp + np.mean([net(x) for net in self.nets], 0).reshape(kp.shape) / 100
        pk_next = np.clip(pk + act.reshape(-1, 2, 4)[:, :, :3] * self.step_m, self.low, self.high)
        return kp_next, pk_next

    def one_step_error(self, episodes):
        """Mean squared error per keypoint (m²) on `episodes`, and that of "nothing moves"."""
        kp, pk, act, pkp, ppk, pact, kp2, _ = transitions(episodes)
        pred, _ = self.predict(kp, pk, act, pkp, ppk, pact)
        return float(((pred - kp2) ** 2).sum(-1).mean()), float(((kp - kp2) ** 2).sum(-1).mean())


class Planner:
    """CEM over action sequences (clothwm's `[policy.cem]` defaults), scored in the model,
    or with `model=None` in the simulator."""

    def __init__(self, model, horizon_steps, drag_weight, seed, horizon=10, population=32,
                 elites=4, iterations=3, init_std=0.5, min_std=0.05, momentum=0.1):
        self.model, self.steps, self.drag_weight, self.seed = model, horizon_steps, drag_weight, seed
        self.h, self.pop, self.elites, self.iters = horizon, population, elites, iterations
        self.init_std, self.min_std, self.momentum = init_std, min_std, momentum

    def model_scores(self, seqs, kp0, kp, pk, prev):
        """Sum over each sequence of the keypoint performance the model predicts."""
        state = [np.repeat(v[None], len(seqs), 0) for v in (kp, pk)]
        history = [np.repeat(v[None], len(seqs), 0) for v in prev]
        score = np.zeros(len(seqs))
        for j in range(seqs.shape[1]):
            nxt = self.model.predict(*state, seqs[:, j], *history)
            history, state = [*state, seqs[:, j]], list(nxt)
            score += keypoint_performance(state[0], kp0[None], self.drag_weight)
        return score

    def simulator_scores(self, env, seqs, kp0):
        """The same sums with the simulator itself stepping the keypoints (the ceiling)."""
        start = env.get_state()
        score = np.zeros(len(seqs))
        for i, seq in enumerate(seqs):
            env.set_state(start)
            for a in seq:
                obs, *_ = env.step(a)
                score[i] += keypoint_performance(split(obs)[0], kp0, self.drag_weight)
        env.set_state(start)
        return score

    def episode(self, env, episode_seed):
        obs, _ = env.reset(seed=episode_seed)
        kp0, _ = split(obs)
        plan = np.zeros((self.h, 8), np.float32)
        prev = (*split(obs), np.zeros(8, np.float32))
        observations, actions, norm = [obs], [], 0.0
        for t in range(self.steps):
            rng = np.random.default_rng([self.seed, episode_seed, t])
            h = min(self.h, self.steps - t)
            mean, std = plan[:h].copy(), np.full((h, 8), self.init_std, np.float32)
            kp, pk = split(obs)
            best = (-np.inf, None)
            for it in range(self.iters):
                noise = rng.standard_normal((self.pop, h, 8)).astype(np.float32)
                if it == 0:
                    noise[0] = 0  # the plan carried over from the last step
                seqs = np.clip(mean + std * noise, -1, 1)
                if self.model is None:
                    score = self.simulator_scores(env, seqs, kp0)
                else:
                    score = self.model_scores(seqs, kp0, kp, pk, prev)
                order = np.argsort(-score, kind="stable")
                if score[order[0]] > best[0]:
                    best = (score[order[0]], seqs[order[0]].copy())
                elite = seqs[order[: self.elites]]
                mean = self.momentum * mean + (1 - self.momentum) * elite.mean(0)
                std = np.maximum(self.momentum * std + (1 - self.momentum) * elite.std(0), self.min_std)
            action = best[1][0]
            plan = np.zeros((self.h, 8), np.float32)
            plan[: h - 1] = best[1][1:]
            prev = (kp, pk, action)
            obs, _, _, _, info = env.step(action)
            observations.append(obs)
            actions.append(action)
            norm = info["normalized_performance"]
        return (np.array(observations), np.array(actions, np.float32)), norm


def random_episodes(env, seeds, rng, steps):
    out = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        observations, actions = [obs], []
        for _ in range(steps):
            a = rng.uniform(-1, 1, 8).astype(np.float32)
            obs, *_ = env.step(a)
            observations.append(obs)
            actions.append(a)
        out.append((np.array(observations), np.array(actions, np.float32)))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="quick")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--random-rollouts", type=int, default=30, help="quick's study.random_rollouts")
    p.add_argument("--heldout-rollouts", type=int, default=10, help="random rollouts for the one-step error")
    p.add_argument("--episodes", type=int, default=27, help="planned real episodes (quick: 1 500 + 27 x 50 = 2 850 real steps)")
    p.add_argument("--epochs", type=int, default=5, help="the model overfits 1 500 steps after ~5")
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--ensemble", type=int, default=1, help="models trained apart, their mean predicted")
    p.add_argument("--horizon", type=int, default=None, help="env steps per episode (the preset's)")
    p.add_argument("--simulator", action="store_true",
                   help="score with the simulator instead of the model: one episode, the planner's ceiling")
    args = p.parse_args(argv)

    kwargs = {} if args.horizon is None else {"horizon": args.horizon}
    env = clothwm.ClothFoldEnv(preset=args.preset, obs_mode="keypoints", **kwargs)
    config = tomllib.loads(env.config_toml())
    steps = config["horizon"]
    step_m = config["action"]["max_displacement_m"] * config["action_repeat"]
    pick_threshold = config["action"]["pick_threshold"]
    drag_weight = config["reward"]["drag_weight"]
    if config["observation"]["keypoint_grid"] != [KEYPOINT_COLS, KEYPOINT_ROWS]:
        p.error("the env's keypoint grid must be 6 x 4 (the default)")
    rng = np.random.default_rng(args.seed)
    if args.simulator:
        t0 = time.time()
        _, norm = Planner(None, steps, drag_weight, args.seed).episode(env, 10**7 + 1000 * args.seed)
        print(f"simulator: final normalised performance {norm:.3f} ({time.time() - t0:.1f} s)")
        return norm
    data = random_episodes(env, range(1000 * args.seed, 1000 * args.seed + args.random_rollouts), rng, steps)
    heldout = random_episodes(env, range(10**6, 10**6 + args.heldout_rollouts), rng, steps)
    model = KeypointModel(step_m, pick_threshold, args.hidden, args.epochs, args.lr, args.ensemble, rng)
    model.fit(data)
    train_err, train_still = model.one_step_error(data)
    err, still = model.one_step_error(heldout)
    print(f"one-step error per keypoint (m^2): training {train_err:.3e} (nothing moves {train_still:.3e}), "
          f"held out {err:.3e} (nothing moves {still:.3e})", flush=True)
    planner = Planner(model, steps, drag_weight, args.seed)
    real_steps, finals = len(data) * steps, []
    for e in range(args.episodes):
        t0 = time.time()
        episode, norm = planner.episode(env, 10**7 + 1000 * args.seed + e)
        data.append(episode)
        real_steps += steps
        finals.append(norm)
        print(f"episode {e}: real env steps {real_steps}, final normalised performance {norm:.3f} ({time.time() - t0:.1f} s)", flush=True)
        model.fit(data)
    print(f"best final normalised performance {max(finals, default=float('nan')):.3f}")
    return train_err, train_still, finals


if __name__ == "__main__":
    main()
