"""The single env: Gymnasium's checker, seeding, spaces, bad input, state, the oracle."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import clothwm


@pytest.mark.parametrize("mode", ["keypoints", "rgb", "both", "particles"])
def test_check_env_passes_on_every_observation_mode(mode, fast):
    env = gym.make(clothwm.ENV_ID, obs_mode=mode, render_mode="rgb_array", **fast)
    with warnings.catch_warnings():
        # Keypoints are positions in metres: their box is unbounded, which the checker notes.
        warnings.filterwarnings("ignore", message=".*infinity.*")
        check_env(env.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    if mode == "keypoints":
        assert obs.shape == (78,) and obs.dtype == np.float32
    elif mode == "rgb":
        assert obs.shape == (24, 32, 3) and obs.dtype == np.uint8
    elif mode == "particles":
        n = env.unwrapped.describe()["num_particles"]
        nx, nz = env.unwrapped.describe()["cloth_grid"]
        assert n == nx * nz and obs["particles"].shape == (n, 3)
        assert obs["pickers"].shape == (2, 3) and list(obs["held"]) == [-1, -1]
        # The keypoints are particles: the first is the cloth's first corner.
        assert np.array_equal(obs["particles"][0], info["keypoints"][:3])
    else:
        assert set(obs) == {"keypoints", "rgb"}
    # The keypoints are in info whatever the mode.
    assert info["keypoints"].shape == (78,)
    env.close()


def rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info["normalized_performance"])]
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        out.append((obs, r, te, tr, info["normalized_performance"]))
    return out


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    return np.array_equal(a, b)


def test_the_same_seed_gives_the_same_episode_bit_for_bit(fast):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (6, 8)).astype(np.float32)
    kw = dict(fast, obs_mode="both", variations=5)
    first = rollout(clothwm.ClothFoldEnv(**kw), 7, actions)
    again = rollout(clothwm.ClothFoldEnv(**kw), 7, actions)
    for x, y in zip(first, again):
        assert same(x[0], y[0]) and x[1:] == y[1:]
    other = rollout(clothwm.ClothFoldEnv(**kw), 8, actions)
    assert not same(first[0][0], other[0][0]), "seeds 7 and 8 pick different variations"
    assert first[-1][3] is True, "truncated at the horizon"


def test_episode_truncates_at_the_horizon_and_then_refuses_steps(fast):
    env = clothwm.ClothFoldEnv(**fast)
    env.reset(seed=0)
    flags = [env.step(np.zeros(8, np.float32))[2:4] for _ in range(6)]
    assert flags == [(False, False)] * 5 + [(False, True)]
    with pytest.raises(RuntimeError, match="call reset first"):
        env.step(np.zeros(8, np.float32))


@pytest.mark.parametrize(
    "action, error, message",
    [
        (np.array([0, 0, np.nan, 0, 0, 0, 0, 0], np.float32), ValueError, "component 2 is NaN"),
        (np.array([0, 0, 0, 0, 0, 0, 0, np.inf]), ValueError, "component 7 is inf"),
        (np.zeros(7, np.float32), ValueError, r"shape \(8,\)"),
        (np.zeros((2, 8), np.float32), ValueError, r"shape \(8,\)"),
        (np.array(["a"] * 8), TypeError, "dtype <U1"),
        (np.zeros(8, np.complex64), TypeError, "dtype complex64"),
        ([0.0] * 8 + [1.0], ValueError, r"got \(9,\)"),
    ],
)
def test_a_bad_action_is_a_clear_python_exception(action, error, message, fast):
    env = clothwm.ClothFoldEnv(**fast)
    env.reset(seed=0)
    with pytest.raises(error, match=message):
        env.step(action)
    # The env is still usable: a bad action moved nothing.
    obs, *_ = env.step(np.zeros(8))
    assert np.isfinite(obs).all()


def test_out_of_range_and_integer_actions_are_accepted_and_clipped(fast):
    a = clothwm.ClothFoldEnv(**fast)
    b = clothwm.ClothFoldEnv(**fast)
    a.reset(seed=0)
    b.reset(seed=0)
    big = a.step(np.array([5, 0, 0, 0, -3, 0, 0, 0]))[0]
    clipped = b.step(np.array([1, 0, 0, 0, -1, 0, 0, 0], np.float32))[0]
    assert np.array_equal(big, clipped)


def test_bad_settings_are_errors_that_name_them(fast, tmp_path):
    with pytest.raises(ValueError, match="obs_mode must be one of"):
        clothwm.ClothFoldEnv(obs_mode="pixels")
    with pytest.raises(ValueError, match="unknown preset `fast`"):
        clothwm.ClothFoldEnv(preset="fast")
    with pytest.raises(ValueError, match="env.horizon"):
        clothwm.ClothFoldEnv(horizon=0)
    with pytest.raises(ValueError, match="unknown field `substepz`"):
        clothwm.ClothFoldEnv(overrides={"sim.solver.substepz": 3})
    with pytest.raises(FileNotFoundError, match="does not exist"):
        clothwm.ClothFoldEnv(config=tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[evn]\nhorizon = 5\n")
    with pytest.raises(ValueError, match="unknown section `evn`"):
        clothwm.ClothFoldEnv(config=bad)
    good = tmp_path / "good.toml"
    good.write_text("[env]\nhorizon = 5\n[cmaes]\npopsize = 4\n")
    env = clothwm.ClothFoldEnv(config=good)
    assert env.horizon == 5
    with pytest.raises(ValueError, match="render_mode"):
        clothwm.ClothFoldEnv(render_mode="human")


def test_presets_and_overrides_reach_the_env():
    quick = clothwm.ClothFoldEnv(preset="quick")
    assert quick.horizon == 50  # quick's [env] section
    assert "spacing_m = 0.02" in quick.config_toml()
    env = clothwm.ClothFoldEnv(preset="quick", horizon=7, cloth=(20, 12), overrides={"action_repeat": 2})
    d = env.describe()
    assert (d["horizon"], d["cloth_grid"], d["action_repeat"]) == (7, (20, 12), 2)
    # quick's 4 corners seen from each picker, then the pickers: 3 × (2 × 4 + 2)
    assert d["keypoint_len"] == 30 and d["obs_mode"] == "keypoints"
    corners = clothwm.ClothFoldEnv(overrides={"observation.keypoints": "corners"})
    assert corners.observation_space.shape == (18,), "SoftGym's 4 corners and 2 pickers"


def test_render_draws_any_size(fast):
    env = clothwm.ClothFoldEnv(render_mode="rgb_array", render_size=(90, 120), **fast)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (90, 120, 3) and frame.dtype == np.uint8
    assert frame.std() > 10, "the frame shows a scene, not a flat colour"
    assert env.render_frame(33, 17).shape == (17, 33, 3)
    with pytest.warns(UserWarning, match="render_mode"):
        assert clothwm.ClothFoldEnv(**fast).render() is None


def test_a_restored_state_continues_exactly(fast):
    env = clothwm.ClothFoldEnv(obs_mode="both", **fast)
    env.reset(seed=2)
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (5, 8))
    env.step(actions[0])
    state = env.get_state()
    assert state.steps == 1
    first = [env.step(a) for a in actions[1:]]
    other = clothwm.ClothFoldEnv(obs_mode="both", **fast)
    obs, info = other.reset(options={"state": state})
    assert info["step"] == 1
    for a, want in zip(actions[1:], first):
        got = other.step(a)
        assert same(got[0], want[0]) and got[1:4] == want[1:4]
    with pytest.raises(ValueError, match="another configuration"):
        clothwm.ClothFoldEnv(horizon=9).set_state(state)
    with pytest.raises(TypeError, match="get_state"):
        env.set_state("state")
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"variation": 1})
    with pytest.raises(ValueError, match="non-negative int"):
        env.reset(seed=-3)
    assert env.reset(seed=np.uint32(2))[1]["step"] == 0


def test_the_scripted_policy_folds():
    env = clothwm.ClothFoldEnv(preset="quick", horizon=100)
    policy = clothwm.ScriptedPolicy()
    for _ in range(2):  # the second episode checks that the fold starts over
        env.reset(seed=0)
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(env))
            if terminated or truncated:
                break
        assert info["normalized_performance"] > 0.7, info
    with pytest.raises(TypeError, match="ClothFoldEnv"):
        policy(gym.make("CartPole-v1"))


def test_held_reports_what_each_picker_holds():
    env = clothwm.ClothFoldEnv(preset="quick", horizon=100)
    policy = clothwm.ScriptedPolicy()
    env.reset(seed=0)
    held = []
    for _ in range(40):
        *_, info = env.step(policy(env))
        held.append(info["held"])
    assert held[0] == (None, None)
    assert any(a is not None and b is not None for a, b in held), "the fold grasps both corners"


def clothwm_cli():
    """The CLI: $CLOTHWM_BIN, else the workspace's release build, else on PATH."""
    import os
    import shutil
    from pathlib import Path

    if os.environ.get("CLOTHWM_BIN"):
        return os.environ["CLOTHWM_BIN"]  # named: it must be there
    built = Path(__file__).resolve().parents[2] / "target" / "release" / "clothwm"
    for candidate in (str(built), shutil.which("clothwm")):
        if candidate and os.path.isfile(candidate):
            return candidate
    return None


def test_datasets_are_plain_npz(tmp_path):
    """`clothwm collect` writes World Models' layout; numpy reads it without clothwm."""
    import subprocess

    exe = clothwm_cli()
    if exe is None:
        pytest.skip("no clothwm CLI: build it with `cargo build --release` or set CLOTHWM_BIN")
    out = tmp_path / "d"
    subprocess.run(
        [exe, "collect", "--preset", "smoke", "--rollouts", "2", "--out", str(out)],
        check=True,
        capture_output=True,
    )
    data = np.load(out / "rollout_000000.npz")
    obs, actions = data["observations"], data["actions"]
    assert obs.dtype == np.uint8 and obs.ndim == 4 and obs.shape[-1] == 3
    assert actions.shape == (obs.shape[0], 8)
    assert data["keypoints"].shape == (obs.shape[0], 78)
    assert np.all(np.abs(actions) <= 1)


def test_particles_follow_a_grasp_and_refuse_variations(fast):
    env = clothwm.ClothFoldEnv(obs_mode="particles", **dict(fast, horizon=20))
    oracle = clothwm.ScriptedPolicy()
    obs, _ = env.reset(seed=0)
    held = set()
    while not held:
        obs, _, _, truncated, _ = env.step(oracle(env))
        held = {int(h) for h in obs["held"] if h >= 0}
        assert not truncated, "the scripted fold grasps within 20 steps"
    assert held, "the scripted fold grasps within its first steps"
    for h in held:
        # A held particle sits within a picker's reach of that picker's centre.
        gaps = np.linalg.norm(obs["pickers"] - obs["particles"][h], axis=1)
        assert gaps.min() < 0.06, gaps
    with pytest.raises(ValueError, match="variations"):
        clothwm.ClothFoldEnv(obs_mode="particles", variations=3, **fast)
    with pytest.raises(ValueError, match="not particles"):
        clothwm.make_vec(2, obs_mode="particles", **fast)
