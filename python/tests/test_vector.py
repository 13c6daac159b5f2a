"""The vector env: the same trajectories as lone envs, autoreset, make_vec, bad input."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import clothwm


def lone_episodes(kw, seed, actions):
    """What a lone env gives for `actions`, with next-step autoreset done by hand."""
    env = clothwm.ClothFoldEnv(**kw)
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, info["variation"])]
    done = False
    for a in actions:
        if done:
            obs, info = env.reset()
            out.append((obs, 0.0, False, info["variation"]))
            done = False
        else:
            obs, r, te, tr, info = env.step(a)
            out.append((obs, r, tr, info["variation"]))
            done = te or tr
    return out


@pytest.mark.parametrize("mode", ["keypoints", "both"])
def test_each_env_of_the_vector_is_a_lone_env_across_autoresets(mode, fast):
    n, steps = 3, 15  # horizon 6: two autoresets
    kw = dict(fast, obs_mode=mode, variations=4)
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (steps, n, 8)).astype(np.float32)
    seeds = [4, None, 9]
    envs = clothwm.make_vec(n, **kw)
    obs, info = envs.reset(seed=seeds)
    got = [[(o, 0.0, False, v)] for o, v in zip(unbatch(obs, n), info["variation"])]
    for t in range(steps):
        obs, reward, terminated, truncated, info = envs.step(actions[t])
        assert not terminated.any()
        for i, o in enumerate(unbatch(obs, n)):
            got[i].append((o, float(reward[i]), bool(truncated[i]), int(info["variation"][i])))
    for i in range(n):
        want = lone_episodes(kw, seeds[i], actions[:, i])
        assert len(got[i]) == len(want)
        for t, (g, w) in enumerate(zip(got[i], want)):
            assert same(g[0], w[0]), f"env {i}, call {t}: observation"
            assert g[1:] == pytest.approx(w[1:], abs=0), f"env {i}, call {t}"
    assert sum(r[2] for r in got[0]) == 2, "two truncations"


def unbatch(obs, n):
    if isinstance(obs, dict):
        return [{k: v[i] for k, v in obs.items()} for i in range(n)]
    return list(obs)


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    return np.array_equal(a, b)


def test_an_int_seed_seeds_env_i_with_seed_plus_i(fast):
    envs = clothwm.make_vec(3, variations=10, **fast)
    _, info = envs.reset(seed=7)
    assert list(info["variation"]) == [7, 8, 9]
    _, info = envs.reset(seed=[np.int64(2), None, 5])
    assert (info["variation"][0], info["variation"][2]) == (2, 5)
    with pytest.raises(ValueError, match="non-negative"):
        envs.reset(seed=-1)


def test_make_vec_through_gymnasium_uses_the_rust_vector_env(fast):
    envs = gym.make_vec(clothwm.ENV_ID, num_envs=2, **fast)
    assert isinstance(envs.unwrapped, clothwm.ClothFoldVectorEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = envs.reset(seed=0)
    assert obs.shape == (2, 78) and envs.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert reward.shape == (2,) and reward.dtype == np.float32
    assert info["held"].shape == (2, 2) and info["_held"].all()
    assert info["keypoints"].shape == (2, 78)
    envs.close()


def test_copy_false_returns_the_batch_arrays_themselves(fast):
    envs = clothwm.make_vec(2, copy=False, obs_mode="rgb", **fast)
    first, _ = envs.reset(seed=0)
    second, *_ = envs.step(np.zeros((2, 8), np.float32))
    assert first is second, "one preallocated batch, written in place"
    copied = clothwm.make_vec(2, **fast)
    a, _ = copied.reset(seed=0)
    b, *_ = copied.step(np.ones((2, 8), np.float32))
    assert a is not b and not np.array_equal(a, b)


def test_a_bad_batch_action_names_the_env_and_moves_none(fast):
    envs = clothwm.make_vec(2, **fast)
    before, _ = envs.reset(seed=0)
    bad = np.zeros((2, 8), np.float32)
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="env 1: action component 3 is NaN"):
        envs.step(bad)
    with pytest.raises(ValueError, match=r"shape \(2, 8\)"):
        envs.step(np.zeros((3, 8), np.float32))
    with pytest.raises(TypeError, match="dtype"):
        envs.step(np.full((2, 8), "x"))
    with pytest.raises(ValueError, match="list of 2 seeds"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="num_envs"):
        clothwm.make_vec(0)
    with pytest.raises(ValueError, match="num_threads"):
        clothwm.make_vec(2, num_threads=0)
    with pytest.raises(TypeError, match="ClothFoldEnv's keyword arguments"):
        clothwm.make_vec(2, horizn=5)
    _, _, _, _, info = envs.step(np.zeros((2, 8), np.float32))
    assert list(info["step"]) == [1, 1], "the refused step moved no env"


def test_the_thread_count_does_not_change_a_result(fast):
    rng = np.random.default_rng(2)
    actions = rng.uniform(-1, 1, (4, 4, 8)).astype(np.float32)
    runs = []
    for threads in (1, 3):
        envs = clothwm.make_vec(4, num_threads=threads, **fast)
        assert envs.num_threads == threads
        obs, _ = envs.reset(seed=0)
        for a in actions:
            obs, *_ = envs.step(a)
        runs.append(obs)
    assert np.array_equal(runs[0], runs[1])


# Gravity near float32's limit, which validation accepts: the cloth blows up once lifted.
ABSURD = {"sim.solver.gravity_mps2": -3e38, "sim.solver.max_speed_mps": 3e38}


def test_a_blow_up_shows_in_the_vector_infos_as_in_a_lone_env(fast):
    n, steps, seeds = 2, 8, [1, 2]
    kw = dict(fast, horizon=20, overrides=ABSURD)
    # Random actions that grab and lift env 0's cloth within 5 steps (env 1's stays down).
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n, 8)).astype(np.float32)
    envs = clothwm.make_vec(n, **kw)
    _, info = envs.reset(seed=seeds)
    assert list(info["non_finite_positions"]) == [0, 0], "nothing simulated yet"
    for a in actions:
        _, _, _, _, info = envs.step(a)
    counts = info["non_finite_positions"]
    assert info["_non_finite_positions"].all()
    assert counts.shape == (n,) and np.issubdtype(counts.dtype, np.integer)
    assert counts[0] > 0, f"a blow-up went unseen: {counts}"
    for i, seed in enumerate(seeds):
        lone = clothwm.ClothFoldEnv(**kw)
        lone.reset(seed=seed)
        for a in actions:
            *_, lone_info = lone.step(a[i])
        assert counts[i] == lone_info["non_finite_positions"], f"env {i}"
    calm = clothwm.make_vec(n, **dict(kw, overrides=None))
    calm.reset(seed=seeds)
    for a in actions:
        *_, info = calm.step(a)
    assert list(info["non_finite_positions"]) == [0, 0]
