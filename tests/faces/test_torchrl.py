"""TorchRL: ``PettingZooWrapper(env=..., use_mask=True)`` takes the env as it is, and a random
rollout keeps to the action masks."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("torchrl")

import torch
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

import tracking_env


def test_wrapper_specs_and_a_masked_random_rollout() -> None:
    """Agents grouped by kind, infos as tensors, and every random action legal: the rollout's
    masks are the first 5 entries of each flat observation (the mask leads the flat layout)."""
    base = tracking_env.parallel_env(scenario="fig12", n_uav=2, n_ugv=2, observation="flat")
    env = PettingZooWrapper(env=base, use_mask=True)
    assert env.group_map == {"uav": ["uav_0", "uav_1"], "ugv": ["ugv_0", "ugv_1"]}
    check_env_specs(env)
    rollout = env.rollout(30)
    assert rollout.batch_size == torch.Size([30])
    for group in ("uav", "ugv"):
        mask = rollout[group, "action_mask"]
        observation = rollout[group, "observation"]
        assert observation.shape == (30, 2, 5 + 8 * 49 * 49 + 11)
        assert torch.equal(mask, observation[..., :5].bool())
        action = rollout[group, "action"]
        assert mask.gather(-1, action.unsqueeze(-1)).all()
        info = rollout["next", group, "info"]
        assert info["detected"].shape == (30, 2, 4) and info["target_position"].shape == (30, 2, 2)
        times = info["time_s"][:, 0].tolist()
        assert times == [2.0 * (k + 1) for k in range(30)]
    # first_detection_s is inf until the first step on which some vehicle detected the target.
    detected = rollout["next", "uav", "info", "detected"][:, 0].any(-1).tolist()
    first = rollout["next", "uav", "info", "first_detection_s"][:, 0].tolist()
    seen = math.inf
    for k, hit in enumerate(detected):
        if seen == math.inf and hit:
            seen = 2.0 * (k + 1)
        assert first[k] == seen
    assert math.inf in first and seen < math.inf, "the rollout starts before the first detection and sees it"
