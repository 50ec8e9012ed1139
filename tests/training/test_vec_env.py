"""MultiAgentVecEnv: shapes, SB3 step/reset semantics, seeding, masks, subprocess stepping."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pytest

import tracking_env
from tracking_env.env import VECTOR_FIELDS
from training.vec_env import MultiAgentVecEnv

TIME = VECTOR_FIELDS.index("time")
# A UGV in the middle of the east-west street north = -37.5 m, between the blocks centred at
# east 18.75 m: buildings north and south of it, so with free-space motion (8 m moves) only
# stay, E and W are legal.
MID_BLOCK_UGV = (-37.5, 18.75)
MID_BLOCK_MASK = [1, 0, 1, 0, 1]


def make_env(max_cycles: int = 4, **kwargs: Any) -> tracking_env.UrbanTrackingEnv:
    return tracking_env.parallel_env(
        observation="dict", scenario=kwargs.pop("scenario", "fig9"), max_cycles=max_cycles, **kwargs
    )


def vec(n_copies: int = 2, subprocess: bool = False, **kwargs: Any) -> MultiAgentVecEnv:
    factory = functools.partial(make_env, **kwargs)
    return MultiAgentVecEnv([factory] * n_copies, subprocess=subprocess, start_method="fork")


def random_actions(venv: MultiAgentVecEnv, rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.choice(np.flatnonzero(row)) for row in venv.action_masks()])


def rollout(venv: MultiAgentVecEnv, seed: int, steps: int) -> list[tuple]:
    venv.seed(seed)
    obs = venv.reset()
    rng = np.random.default_rng(123)
    trace = [tuple(obs[k].copy() for k in sorted(obs))]
    for _ in range(steps):
        obs, rewards, dones, _ = venv.step(random_actions(venv, rng))
        trace.append((*(obs[k].copy() for k in sorted(obs)), rewards.copy(), dones.copy()))
    return trace


def same(a: list[tuple], b: list[tuple]) -> bool:
    return all(
        len(x) == len(y) and all(np.array_equal(u, v) for u, v in zip(x, y, strict=True))
        for x, y in zip(a, b, strict=True)
    )


def test_observations_match_the_space_for_every_slot() -> None:
    venv = vec(n_copies=3)
    space = make_env().observation_space("uav_0")
    assert venv.num_envs == 6 and venv.n_agents == 2
    assert venv.observation_space == space
    obs = venv.reset()
    obs2, rewards, dones, infos = venv.step(np.zeros(6, dtype=np.int64) + 2)
    for batch in (obs, obs2):
        assert set(batch) == {"map", "vector", "action_mask"}
        for key, sub in space.spaces.items():
            assert batch[key].shape == (6, *sub.shape)
            assert batch[key].dtype == sub.dtype
        for slot in range(6):
            assert space.contains({k: batch[k][slot] for k in batch})
    assert rewards.shape == (6,) and rewards.dtype == np.float32
    assert dones.shape == (6,) and dones.dtype == bool
    assert len(infos) == 6
    # Slots 0, 2, 4 are the UAVs, 1, 3, 5 the UGVs (vector: is_uav, is_ugv).
    np.testing.assert_array_equal(obs["vector"][:, VECTOR_FIELDS.index("is_uav")], [1, 0, 1, 0, 1, 0])
    assert venv.slot_agent(3) == (1, "ugv_0")
    venv.close()


def test_step_matches_the_env_and_auto_resets_after_truncation() -> None:
    venv = vec(n_copies=1, max_cycles=3)
    reference = make_env(max_cycles=3)
    venv.seed(5)
    obs = venv.reset()
    ref_obs, _ = reference.reset(seed=5)
    np.testing.assert_array_equal(obs["map"][0], ref_obs["uav_0"]["map"])
    actions = [np.array([0, 2]), np.array([4, 2]), np.array([2, 4])]
    for t, action in enumerate(actions, start=1):
        obs, rewards, dones, infos = venv.step(action)
        ref_obs, ref_rewards, _, _, ref_infos = reference.step(
            {"uav_0": int(action[0]), "ugv_0": int(action[1])}
        )
        assert rewards[0] == pytest.approx(ref_rewards["uav_0"])
        assert infos[1]["observed"] == ref_infos["ugv_0"]["observed"]
        assert infos[0]["joint_pd"] == ref_infos["uav_0"]["joint_pd"]
        last = t == 3
        assert list(dones) == [last, last]
        assert [i["TimeLimit.truncated"] for i in infos] == [last, last]
        assert all(("terminal_observation" in i) == last for i in infos)
    for slot, agent in enumerate(("uav_0", "ugv_0")):
        terminal = infos[slot]["terminal_observation"]
        np.testing.assert_array_equal(terminal["map"], ref_obs[agent]["map"])
        assert terminal["vector"][TIME] == pytest.approx(1.0)
    # The returned observation is the next episode's first one: the env's own next reset.
    fresh, _ = reference.reset()
    for slot, agent in enumerate(("uav_0", "ugv_0")):
        np.testing.assert_array_equal(obs["map"][slot], fresh[agent]["map"])
        np.testing.assert_array_equal(obs["vector"][slot], fresh[agent]["vector"])
    assert obs["vector"][0, TIME] == 0.0
    # The episode after the reset runs its full length again.
    _, _, dones, infos = venv.step(np.array([2, 0]))
    assert not dones.any() and not infos[0]["TimeLimit.truncated"]
    venv.close()


def test_termination_is_not_flagged_as_truncation() -> None:
    # A capture radius larger than the area ends the episode at the first step by capture.
    venv = vec(n_copies=1, max_cycles=10, capture_radius_m=1000.0)
    venv.seed(0)
    venv.reset()
    _, _, dones, infos = venv.step(np.array([2, 0]))
    assert dones.all()
    assert [i["TimeLimit.truncated"] for i in infos] == [False, False]
    assert all("terminal_observation" in i for i in infos)
    venv.close()


def test_action_masks_are_the_observations_masks() -> None:
    venv = vec(
        n_copies=2,
        max_cycles=5,
        ugv_starts=(MID_BLOCK_UGV,),
        uav_starts=((0.0, 0.0, 0.0),),
        ugv={"motion": "free"},
    )
    obs = venv.reset()
    masks = venv.action_masks()
    assert masks.shape == (4, 5) and masks.dtype == bool
    np.testing.assert_array_equal(masks, obs["action_mask"].astype(bool))
    assert masks[1].astype(int).tolist() == MID_BLOCK_MASK
    assert masks[3].astype(int).tolist() == MID_BLOCK_MASK
    assert masks[0].all()
    # The path MaskablePPO uses: env_method("action_masks") answers per slot.
    np.testing.assert_array_equal(np.stack(venv.env_method("action_masks")), masks)
    assert venv.has_attr("action_masks")
    obs, _, _, _ = venv.step(np.array([2, 2, 2, 4]))
    np.testing.assert_array_equal(venv.action_masks(), obs["action_mask"].astype(bool))
    venv.close()


def test_seed_returns_per_copy_seeds_and_fixes_the_rollout() -> None:
    a, b = vec(n_copies=3), vec(n_copies=3)
    assert a.seed(11) == [11, 12, 13]
    # 10 steps with episodes of 4: two automatic resets inside.
    first, second = rollout(a, 11, 10), rollout(b, 11, 10)
    assert same(first, second)
    assert not same(first, rollout(b, 12, 10))
    # Copy k with seed s + k is the same episode as copy 0 with seed s + k.
    single = vec(n_copies=1)
    single.seed(12)
    np.testing.assert_array_equal(single.reset()["map"], rollout(a, 11, 0)[0][1][2:4])
    for venv in (a, b, single):
        venv.close()


def test_subprocess_rollouts_equal_in_process_rollouts() -> None:
    inproc, sub = vec(n_copies=2), vec(n_copies=2, subprocess=True)
    try:
        assert same(rollout(inproc, 3, 9), rollout(sub, 3, 9))
        assert sub.get_attr("possible_agents", indices=[0, 3]) == [["uav_0", "ugv_0"]] * 2
        assert [s.shape for s in sub.env_method("state", indices=[1])] == [
            inproc.env_method("state")[0].shape
        ]
        np.testing.assert_array_equal(sub.action_masks(), inproc.action_masks())
        with pytest.raises(AttributeError):
            sub.get_attr("no_such_attribute")
        # The pipes are still in step after the failure.
        assert sub.get_attr("render_mode") == [None] * 4
    finally:
        inproc.close()
        sub.close()


def test_attribute_access_is_per_slot() -> None:
    venv = vec(n_copies=2)
    venv.reset()
    assert venv.get_attr("possible_agents", indices=2) == [["uav_0", "ugv_0"]]
    venv.set_attr("marker", "x", indices=[3])
    assert venv.get_attr("marker", indices=[2, 3]) == ["x", "x"]
    with pytest.raises(AttributeError):
        venv.get_attr("marker", indices=[0])
    assert venv.env_is_wrapped(tracking_env.UrbanTrackingEnv) == [True] * 4
    assert venv.env_is_wrapped(MultiAgentVecEnv) == [False] * 4
    with pytest.raises(IndexError):
        venv.get_attr("render_mode", indices=[4])
    venv.close()


def test_agents_with_different_spaces_are_refused() -> None:
    factory = functools.partial(make_env, uav={"roll_angles_deg": (-20.0, 0.0, 20.0)})
    with pytest.raises(ValueError, match="observation spaces differ"):
        MultiAgentVecEnv([factory])
    with pytest.raises(ValueError, match="env_fns is empty"):
        MultiAgentVecEnv([])


def test_a_failing_env_in_a_worker_is_reported() -> None:
    factory = functools.partial(make_env, uav={"roll_angles_deg": (-20.0, 0.0, 20.0)})
    with pytest.raises(RuntimeError, match="observation spaces differ"):
        MultiAgentVecEnv([factory], subprocess=True, start_method="fork")


def same_infos(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> None:
    """Per-slot infos equal key for key, arrays and observations bit for bit."""
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for key, value in x.items():
            if isinstance(value, dict) and key == "terminal_observation":
                assert all(np.array_equal(value[k], y[key][k]) for k in value)
            elif isinstance(value, np.ndarray):
                assert np.array_equal(value, y[key])
            else:
                assert value == y[key], key


def test_batched_worlds_roll_out_as_the_copies() -> None:
    """The tracking env's copies stepped as one vector env give the copies' own rollouts,
    infos included, across automatic resets."""
    factory = functools.partial(make_env, scenario="fig12", n_uav=1, n_ugv=2)
    batched = MultiAgentVecEnv([factory] * 3)
    copies = MultiAgentVecEnv([factory] * 3, batched=False)
    assert batched._worlds and not copies._worlds
    for venv in (batched, copies):
        venv.seed(7)
    obs = [venv.reset() for venv in (batched, copies)]
    assert all(np.array_equal(obs[0][k], obs[1][k]) for k in obs[0])
    same_infos(batched.reset_infos, copies.reset_infos)
    rng = np.random.default_rng(5)
    for _ in range(11):
        actions = random_actions(copies, rng)
        a, b = batched.step(actions), copies.step(actions)
        for key in a[0]:
            assert np.array_equal(a[0][key], b[0][key])
        assert np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
        for x, y in zip(a[3], b[3], strict=True):
            assert x.keys() == y.keys()
            for key in x:
                if key == "terminal_observation":
                    assert all(np.array_equal(x[key][k], y[key][k]) for k in x[key])
                else:
                    assert (
                        np.array_equal(x[key], y[key]) if isinstance(x[key], np.ndarray) else x[key] == y[key]
                    )
        np.testing.assert_array_equal(batched.action_masks(), copies.action_masks())
    # Attribute calls see each copy's running episode.
    for x, y in zip(batched.env_method("state"), copies.env_method("state"), strict=True):
        np.testing.assert_array_equal(x, y)
    assert batched.get_attr("agents") == copies.get_attr("agents")


def test_copies_of_two_configs_form_two_batches() -> None:
    fig9 = functools.partial(make_env)
    fig12 = functools.partial(make_env, scenario="fig12")
    batched = MultiAgentVecEnv([fig9, fig12, fig9])
    copies = MultiAgentVecEnv([fig9, fig12, fig9], batched=False)
    assert [group.copies for group in batched._worlds] == [[0, 2], [1]]
    assert same(rollout(batched, 4, 9), rollout(copies, 4, 9))


def test_the_default_flat_box_is_refused_with_the_format_to_give() -> None:
    """The slots need a Dict (their masks are its ``action_mask``): the default Box is refused with
    the argument to pass."""
    with pytest.raises(
        ValueError, match=r'the SB3 slots take a Dict observation space, got Box.*observation="dict"'
    ):
        MultiAgentVecEnv([lambda: tracking_env.parallel_env(max_cycles=4)])
