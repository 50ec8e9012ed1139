"""AgileRL 2.58: its MADDPG tutorial's loop and its IPPO docs' training loop, as docs/libraries.md
gives them, on the default env (in the ``.venv-agilerl`` of ``.ci/run``: AgileRL pins
``pettingzoo<1.27``)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("agilerl")

import tracking_env


def _numbers(loss: object) -> list[float]:
    """The numbers of a loss as ``learn`` returns it: a number, or dicts and tuples of them."""
    if isinstance(loss, dict):
        return [x for value in loss.values() for x in _numbers(value)]
    if isinstance(loss, (tuple, list)):
        return [x for value in loss for x in _numbers(value)]
    return [float(loss)]


def test_the_maddpg_tutorial_loop_learns_and_keeps_to_the_info_masks(recipe, one_torch_thread) -> None:
    """100 transitions of 1 UAV + 2 UGVs (two evolution steps of 25 steps of 2 vectorized envs) fill
    the buffer and train; then, on fresh episodes, every action the trained MADDPG picks from the infos' masks is
    legal, while some UGV moves are masked."""
    namespace = recipe("MADDPG")
    agent = namespace["population"].agents[0]
    assert agent.steps == 100 and len(namespace["memory"]) == 100
    env = tracking_env.parallel_env(scenario="fig12", n_uav=1, n_ugv=2, max_cycles=20)
    observations, infos = env.reset(seed=3)
    agent.set_training_mode(False)
    masked = 0
    while env.agents:
        actions, _ = agent.get_action(obs=observations, infos=infos)
        chosen = {a: int(np.asarray(actions[a]).reshape(-1)[0]) for a in env.agents}
        for a, action in chosen.items():
            assert infos[a]["action_mask"][action] == 1, (a, action, infos[a]["action_mask"])
            masked += int(not infos[a]["action_mask"].all())
        observations, _, _, _, infos = env.step(chosen)
    assert masked > 0, "the UGVs met masked moves"


def test_the_ippo_docs_loop_learns_without_infos(recipe, one_torch_thread) -> None:
    """IPPO's loop (``get_action`` without infos) collects 32 env steps and learns twice, with
    finite losses; one network per group (``uav``, ``ugv``)."""
    namespace = recipe("IPPO")
    agent, losses = namespace["agent"], namespace["losses"]
    assert agent.steps == 32 and len(losses) == 2
    values = np.array([x for loss in losses for x in _numbers(loss)])
    assert values.size and np.isfinite(values).all()
    assert set(agent.shared_agent_ids) == {"uav", "ugv"}


def test_ippo_fails_on_any_masks_in_its_vectorized_envs() -> None:
    """The reason for the one changed line: with the infos, IPPO 2.58 fails in its mask check on
    the arrays its vectorized env stacks (the docs' own call, ``get_action(obs=obs, infos=info)``)."""
    from agilerl.algorithms import IPPO
    from agilerl.vector.pz_async_vec_env import AsyncPettingZooVecEnv

    env = AsyncPettingZooVecEnv([lambda: tracking_env.parallel_env(max_cycles=5) for _ in range(2)])
    obs, info = env.reset()
    assert np.asarray(info["ugv_0"]["action_mask"]).shape == (2, 5)
    agent = IPPO(
        observation_spaces=[env.single_observation_space(a) for a in env.agents],
        action_spaces=[env.single_action_space(a) for a in env.agents],
        agent_ids=list(env.agents),
        device="cpu",
    )
    try:
        with pytest.raises(
            ValueError, match="truth value of an array with more than one element is ambiguous"
        ):
            agent.get_action(obs=obs, infos=info)
    finally:
        env.close()
