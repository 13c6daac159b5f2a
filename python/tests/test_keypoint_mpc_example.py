"""The learned-keypoint-model planner example: its performance measure and its model."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import clothwm

pytest.importorskip("tomllib")  # the example reads the env's config with it (Python >= 3.11)


def load_example():
    path = Path(__file__).resolve().parents[1] / "examples" / "keypoint_model_mpc.py"
    spec = importlib.util.spec_from_file_location("keypoint_model_mpc", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_keypoint_performance_follows_the_env_reward():
    mpc = load_example()
    env = clothwm.ClothFoldEnv(preset="smoke", obs_mode="keypoints")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    kp0, _ = mpc.split(obs)
    ours, theirs = [], []
    for _ in range(env.horizon):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, 8).astype(np.float32))
        ours.append(mpc.keypoint_performance(mpc.split(obs)[0], kp0, 1.2))
        theirs.append(reward)
    assert np.std(theirs) > 0.01, "random actions moved the cloth"
    assert np.corrcoef(ours, theirs)[0, 1] > 0.9


def test_example_fits_its_data_and_plans_real_episodes(capsys):
    mpc = load_example()
    args = ["--preset", "smoke", "--horizon", "8", "--random-rollouts", "6", "--heldout-rollouts", "2",
            "--episodes", "2", "--epochs", "40"]
    train_err, nothing_moves, finals = mpc.main(args)
    out = capsys.readouterr().out
    assert out.count("episode ") == 2
    assert len(finals) == 2 and all(np.isfinite(finals))
    assert train_err < nothing_moves, (train_err, nothing_moves)
