"""Recycled arrays: handed out again only when nobody holds them, so a step's outputs stay fresh."""

import numpy as np

import tracking_env
from tracking_env.buffers import Recycler


def test_an_array_held_anywhere_is_never_handed_out_again() -> None:
    pool = Recycler(keep=3)
    first = pool.empty((4, 5), np.float32)
    kept = {"a": pool.empty((4, 5), np.float32)}
    view = pool.empty((4, 5), np.float32)[1:]
    held = [first, kept["a"], view.base]
    for _ in range(5):
        new = pool.empty((4, 5), np.float32)
        assert all(new is not h for h in held)
        del new


def test_an_array_nobody_holds_is_handed_out_again_of_its_shape_and_type_only() -> None:
    pool = Recycler(keep=3)
    array = pool.empty((3, 3), np.float64)
    address = array.ctypes.data
    del array
    assert pool.empty((3, 4), np.float64).ctypes.data != address
    assert pool.empty((3, 3), np.float32).dtype == np.float32
    again = pool.empty((3, 3), np.float64)
    assert again.ctypes.data == address


def test_kept_observations_and_beliefs_of_a_vector_env_never_change() -> None:
    # The vector env hands out recycled arrays (copy=True): what a caller keeps must stay as it
    # was returned, while what it drops is reused.
    venv = tracking_env.vector_env(num_envs=3, scenario="fig9", max_cycles=6)
    obs, _ = venv.reset(seed=1)
    rng = np.random.default_rng(0)
    kept, snapshots = [], []
    for t in range(14):
        mask = obs["action_mask"]
        obs = venv.step(np.argmax(rng.random(mask.shape) * mask, axis=-1))[0]
        if t % 4 == 0:
            kept.append((obs, venv.batch.belief))
            snapshots.append((obs["map"].copy(), venv.batch.belief.copy()))
    for (observation, belief), (map_copy, belief_copy) in zip(kept, snapshots, strict=True):
        np.testing.assert_array_equal(observation["map"], map_copy)
        np.testing.assert_array_equal(belief, belief_copy)
