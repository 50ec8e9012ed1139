"""Recycled arrays: handed out again only when nobody holds them, so a step's outputs stay fresh."""

import weakref

import numpy as np
import pytest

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


@pytest.mark.parametrize("observation", ["dict", "flat", "image"])
def test_kept_observations_and_beliefs_of_a_vector_env_never_change(observation: str) -> None:
    # The vector env hands out recycled arrays (copy=True): what a caller keeps must stay as it
    # was returned, while what it drops is reused.
    venv = tracking_env.vector_env(num_envs=3, scenario="fig9", max_cycles=6, observation=observation)
    obs, infos = venv.reset(seed=1)
    rng = np.random.default_rng(0)
    kept, snapshots = [], []
    for t in range(14):
        mask = infos["action_mask"]
        obs, _, _, _, infos = venv.step(np.argmax(rng.random(mask.shape) * mask, axis=-1))
        observed = obs if observation == "flat" else obs["map"]
        if t % 4 == 0:
            kept.append((observed, venv.batch.belief))
            snapshots.append((observed.copy(), venv.batch.belief.copy()))
    for (observed, belief), (observed_copy, belief_copy) in zip(kept, snapshots, strict=True):
        np.testing.assert_array_equal(observed, observed_copy)
        np.testing.assert_array_equal(belief, belief_copy)


def test_each_kind_keeps_its_own_free_arrays() -> None:
    # Five kinds asked in turn, as a vector env's step asks: none pushes another's arrays out.
    pool = Recycler(keep=2)
    kinds = [((3, k + 1), np.float64) for k in range(5)]
    first = {kind: pool.empty(*kind).ctypes.data for kind in kinds}
    for _ in range(3):
        assert {kind: pool.empty(*kind).ctypes.data for kind in kinds} == first
    assert pool.kept() == 5


@pytest.mark.parametrize("observation", ["dict", "flat", "image"])
def test_a_warm_vector_env_steps_on_the_same_buffers(observation: str) -> None:
    # Once warm, every array a step returns is one an earlier step returned (and the caller
    # dropped): no fresh memory, whose page faults cost more than the step at 1,024 worlds.
    venv = tracking_env.vector_env(num_envs=4, scenario="fig9", observation=observation)
    obs, infos = venv.reset(seed=1)
    rng = np.random.default_rng(0)
    masks = [infos["action_mask"]]

    def step(obs: dict | np.ndarray) -> dict | np.ndarray:
        mask = masks[-1]
        obs, _, _, _, infos = venv.step(np.argmax(rng.random(mask.shape) * mask, axis=-1))
        masks.append(infos["action_mask"])
        return obs

    def returned(obs: dict | np.ndarray) -> list[np.ndarray]:
        observed = obs if observation == "flat" else obs["map"]
        return [observed, venv.batch.belief, venv._events.marginal]

    for _ in range(2):
        obs = step(obs)
    seen = []
    for _ in range(3):
        obs = step(obs)
        seen += [weakref.ref(array) for array in returned(obs)]
    for _ in range(6):
        obs = step(obs)
        for array in returned(obs):
            assert any(ref() is array for ref in seen)
