"""Writes the numpy fixtures read by crates/dataset/tests/numpy_fixtures.rs.

Run from this directory with `python3 make_fixtures.py` (needs numpy). The files hold only
the four World Models keys, the way the PyTorch World Models code's data generation saves
them. Values follow simple formulas that the Rust test recomputes independently.
"""

import numpy as np

T, H, W, A = 3, 4, 4, 8

observations = (np.arange(T * H * W * 3) * 7 % 256).astype(np.uint8).reshape(T, H, W, 3)
actions = ((np.arange(T * A) - 12) / 8.0).reshape(T, A)  # k/8 - 1.5: exact in f32
rewards = np.array([-0.5, 0.25, 0.1])  # 0.1 is not exact: f64 -> f32 rounding is tested
terminals = np.array([False, False, True])

# Compressed, float32 floats (what clothwm writes).
np.savez_compressed(
    "wm_compressed.npz",
    observations=observations,
    actions=actions.astype(np.float32),
    rewards=rewards.astype(np.float32),
    terminals=terminals,
)
# Uncompressed, numpy's default float64 floats (what a plain np.array of Python floats is).
np.savez(
    "wm_uncompressed_f8.npz",
    observations=observations,
    actions=actions,
    rewards=rewards,
    terminals=terminals,
)
# Fortran-order actions: must be refused with a clear error.
np.savez(
    "wm_fortran.npz",
    observations=observations,
    actions=np.asfortranarray(actions.astype(np.float32)),
    rewards=rewards.astype(np.float32),
    terminals=terminals,
)
# Big-endian rewards: must be refused with a clear error.
np.savez(
    "wm_big_endian.npz",
    observations=observations,
    actions=actions.astype(np.float32),
    rewards=rewards.astype(">f8"),
    terminals=terminals,
)
