"""AgileRL: MADDPG on the env as a PettingZoo parallel env (its ``PzDummyVecEnv``), the action
masks read from infos, a replay buffer and a few learning steps, as its off-policy loop does."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("agilerl")

import torch
from agilerl.algorithms import MADDPG
from agilerl.components.data import MultiAgentTransition, transition_to_tensordict
from agilerl.components.replay_buffer import ReplayBuffer
from agilerl.vector import PzDummyVecEnv

import tracking_env

STEPS = 24
BATCH = 8


def test_maddpg_keeps_to_the_info_masks_and_learns() -> None:
    """24 steps of 12-step episodes (two whole episodes) of 1 UAV + 2 UGVs: every action MADDPG picks is
    legal under the mask its info carried, those masks equal the flat observation's first 5
    entries (except right after the autoreset, where ``PzDummyVecEnv`` pairs the new episode's
    observation with the last step's info), and ``learn`` on replayed batches gives finite losses."""
    torch.manual_seed(0)
    base = tracking_env.parallel_env(scenario="fig12", n_uav=1, n_ugv=2, max_cycles=12, observation="flat")
    env = PzDummyVecEnv(base)
    agent_ids = base.possible_agents
    agent = MADDPG(
        observation_spaces=[base.observation_space(a) for a in agent_ids],
        action_spaces=[base.action_space(a) for a in agent_ids],
        agent_ids=agent_ids,
        net_config={"encoder_config": {"hidden_size": [32]}, "head_config": {"hidden_size": [32]}},
        batch_size=BATCH,
        learn_step=4,
        device="cpu",
    )
    memory = ReplayBuffer(max_size=1000)
    obs, info = env.reset(seed=0)
    masked_seen = 0
    losses = []
    just_reset = False
    for step in range(STEPS):
        action, raw_action = agent.get_action(obs=obs, infos=info)
        for a in agent_ids:
            mask = np.asarray(info[a]["action_mask"]).reshape(-1)
            if not just_reset:
                np.testing.assert_array_equal(mask, np.asarray(obs[a]).reshape(-1)[:5])
            chosen = int(np.asarray(action[a]).reshape(-1)[0])
            assert mask[chosen] == 1, (a, chosen, mask)
            masked_seen += int((mask == 0).any())
        next_obs, reward, termination, truncation, info = env.step(action)
        just_reset = bool(np.asarray(truncation[agent_ids[0]]).any())
        assert just_reset == (step % 12 == 11)
        transition = transition_to_tensordict(
            MultiAgentTransition(
                obs=obs, action=raw_action, reward=reward, next_obs=next_obs, done=termination
            )
        )
        transition.batch_size = torch.Size([1])
        memory.add(transition)
        if step % 4 == 0 and len(memory) >= BATCH:
            losses.append(agent.learn(memory.sample(BATCH)))
        obs = next_obs
    assert masked_seen > 0, "the UGVs met at least one masked move"
    assert len(losses) == 4  # steps 8, 12, 16, 20
    values = np.array([_numbers(loss) for loss in losses], dtype=float)
    assert values.size and np.isfinite(values).all()


def _numbers(loss: object) -> list[float]:
    """The numbers of a loss as ``learn`` returns it: a number, or dicts and tuples of them."""
    if isinstance(loss, dict):
        return [x for value in loss.values() for x in _numbers(value)]
    if isinstance(loss, (tuple, list)):
        return [x for value in loss for x in _numbers(value)]
    return [float(loss)]
