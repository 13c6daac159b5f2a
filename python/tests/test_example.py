"""The pycma example runs on the vector env (briefly)."""

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("cma")


def test_cma_example_runs_and_improves_on_doing_nothing(capsys):
    path = Path(__file__).resolve().parents[1] / "examples" / "cma_fold.py"
    spec = importlib.util.spec_from_file_location("cma_fold", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    best = module.main(["--generations", "3", "--popsize", "4", "--preset", "smoke", "--horizon", "8"])
    out = capsys.readouterr().out
    assert out.count("generation") == 3
    import numpy as np

    import clothwm

    # The untouched cloth's return over the same episode: the search found at least that.
    env = clothwm.ClothFoldEnv(preset="smoke", horizon=8)
    env.reset(seed=0)
    idle = sum(env.step(np.zeros(8, np.float32))[1] for _ in range(8))
    assert np.isfinite(best) and best >= idle - 1e-3
