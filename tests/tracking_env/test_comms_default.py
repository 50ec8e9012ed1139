"""Full communication, the default, is the env as it was before the ``comms`` section existed.

The recorded episodes below were played by the code before the section was added (the same
seeds, the auction planner choosing every action): the actions and the detections are integers and
must be equal, the rewards equal within a few units of the last place. On the machine they were
recorded on, the merged code reproduces the observations and beliefs of those episodes bit for
bit (a SHA-256 over every step's maps, vectors and belief).
"""

from __future__ import annotations

import numpy as np
import pytest

import tracking_env
from baselines.policies import AuctionPlanner

#: Per case: the env's arguments, the seed, per agent its actions as digits (one a step), the
#: steps with a detection (1), the sum of the team's reward over the steps and its first three.
RECORDED = {
    "fig12, 2 UAV + 2 UGV": (
        {"scenario": "fig12", "n_uav": 2, "n_ugv": 2},
        0,
        (
            "003140034133010031003444124423133000000344400020300003104200",
            "000230322120003313223341312313223410444240003444441444300103",
            "242424003442210200431344444444444444444444411111144224010003",
            "444443300442222144301200341231000000013013000013013000000001",
        ),
        "000000000011110110011000010011111111001011111001001011111101",
        34.816642126412184,
        (0.05028123687479677, 0.04557346271981622, 0.05033673754673623),
    ),
    "the default scenario": (
        {},
        3,
        (
            "2222223001330004340000000230024024210004",
            "1111111111333000004444444442333111204002",
        ),
        "0000011001111111110100000011011111101110",
        21.132979904360024,
        (0.056971891172941914, 0.20629335355797218, 0.2642890480082233),
    ),
}


def _play(kwargs: dict, seed: int, steps: int) -> tuple[list[list[int]], str, list[float], list]:
    """The auction's actions, the steps with a detection ("1" a step with one, else "0"), the
    team's rewards and every step's (maps, vectors, belief) over ``steps`` steps."""
    env = tracking_env.parallel_env(observation="dict", **kwargs)
    observations, _ = env.reset(seed=seed)
    planner = AuctionPlanner(env)
    planner.reset(seed)
    actions, detected, rewards, arrays = [], "", [], []
    for _ in range(steps):
        chosen = planner.act(observations)
        actions.append([chosen[a] for a in env.possible_agents])
        observations, reward, _, _, infos = env.step(chosen)
        rewards.append(reward[env.possible_agents[0]])
        detected += "1" if infos[env.possible_agents[0]]["detected"].any() else "0"
        maps = np.stack([observations[a]["map"] for a in env.possible_agents])
        vectors = np.stack([observations[a]["vector"] for a in env.possible_agents])
        arrays.append((maps, vectors, np.array(env.world_state.belief)))
    return actions, detected, rewards, arrays


@pytest.mark.parametrize("case", list(RECORDED))
def test_the_default_plays_the_recorded_episodes(case: str) -> None:
    kwargs, seed, recorded_actions, recorded_detected, total, first_rewards = RECORDED[case]
    actions, detected, rewards, _ = _play(kwargs, seed, len(recorded_actions[0]))
    by_agent = ["".join(str(row[i]) for row in actions) for i in range(len(recorded_actions))]
    assert tuple(by_agent) == recorded_actions
    assert detected == recorded_detected
    assert sum(rewards) == pytest.approx(total, rel=1e-12)
    assert rewards[:3] == pytest.approx(list(first_rewards), rel=1e-12)


def test_full_whatever_its_other_fields_is_the_default_bit_for_bit() -> None:
    """``comms.model="full"`` ignores range, loss and relay: one shared belief, no links, no comms
    infos, and the same episode as no ``comms`` at all, array for array."""
    kwargs = {"scenario": "fig12", "n_uav": 2, "n_ugv": 2}
    default = _play(kwargs, 5, 25)
    for comms in ({"model": "full"}, {"model": "full", "range_m": 0.0, "loss": 1.0, "relay": False}):
        other = _play({**kwargs, "comms": comms}, 5, 25)
        assert other[:3] == default[:3]
        for mine, theirs in zip(other[3], default[3], strict=True):
            for a, b in zip(mine, theirs, strict=True):
                assert a.dtype == b.dtype and np.array_equal(a, b)
    env = tracking_env.parallel_env(**kwargs)
    _, infos = env.reset(seed=0)
    assert env.world.links is None
    assert env.world_state.belief.shape == env.world.belief.shape  # one belief, not one per vehicle
    assert not {"links", "heard", "heard_age_s", "groups", "messages"} & set(infos["uav_0"])
