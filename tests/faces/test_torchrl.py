"""TorchRL: ``PettingZooWrapper(env=...)`` takes the default env as it is, with or without
``use_mask=True``, a random rollout keeps to the action masks, and the rollout and multi-agent PPO
recipes of docs/libraries.md run as written."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("torchrl")

import torch
from tensordict import TensorDict
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

import tracking_env


@pytest.mark.parametrize("use_mask", [True, False])
def test_wrapper_specs_and_a_masked_random_rollout(use_mask: bool) -> None:
    """Agents grouped by kind, infos as tensors, and every random action legal: the rollout's
    masks (taken from the infos, with or without ``use_mask``) are the first 5 entries of each
    flat observation (the mask leads the flat layout)."""
    base = tracking_env.parallel_env(scenario="fig12", n_uav=2, n_ugv=2)
    env = PettingZooWrapper(env=base, use_mask=use_mask)
    assert env.group_map == {"uav": ["uav_0", "uav_1"], "ugv": ["ugv_0", "ugv_1"]}
    # use_mask adds each group's mask of live agents; the action mask comes from the infos either way.
    assert (("uav", "mask") in env.observation_spec.keys(True)) == use_mask
    assert ("ugv", "action_mask") in env.observation_spec.keys(True)
    check_env_specs(env)
    # Seeded (the env through set_seed, the random actions through torch): this episode starts
    # out of sight and first detects the target at 14 s. Unseeded, some rollouts never see it.
    torch.manual_seed(4)
    env.set_seed(4)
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


def test_the_documented_rollout_keeps_to_the_masks(recipe) -> None:
    """The rollout block of docs/libraries.md: 30 steps, +inf before the first detection."""
    rollout = recipe("Rollout")["rollout"]
    assert rollout.batch_size == torch.Size([30])
    mask, action = rollout["ugv", "action_mask"], rollout["ugv", "action"]
    assert mask.gather(-1, action.unsqueeze(-1)).all()
    assert rollout["next", "uav", "info", "first_detection_s"].shape == (30, 2)


def test_the_documented_multi_agent_ppo_recipe_trains(recipe_blocks_of) -> None:
    """The recipe of docs/libraries.md, run as written: every loss term finite, every group's actor
    and critic parameters moved by the updates, the advantages kept per group, and every action
    sampled by the trained policy legal under its mask while some UGV moves were masked."""
    build, train = recipe_blocks_of("Multi-agent PPO")
    namespace: dict = {}
    exec(compile(build, "docs/libraries.md (PPO, build)", "exec"), namespace)
    losses = namespace["losses"]
    assert set(losses) == {"uav", "ugv"}
    before = {
        (group, name): value.detach().clone()
        for group, loss in losses.items()
        for name, value in loss.named_parameters()
    }
    # One set of weights per group, shared by its agents (the UAV group has 2).
    for group in ("uav", "ugv"):
        mlp = losses[group].actor_network.module[0].module
        assert mlp.share_params and mlp.n_agents == len(namespace["env"].group_map[group])
    # Shared, so both UAVs map one observation to the same logits (independent weights would not).
    observation = torch.rand(3, 1, 5 + 8 * 49 * 49 + 11).expand(3, 2, -1)
    logits = losses["uav"].actor_network.module[0](TensorDict({("uav", "observation"): observation}, [3]))
    assert torch.allclose(logits["uav", "logits"][:, 0], logits["uav", "logits"][:, 1], atol=1e-6)
    exec(compile(train, "docs/libraries.md (PPO, train)", "exec"), namespace)

    history, terms, batch = namespace["history"], namespace["terms"], namespace["batch"]
    assert len(history) == 2 and batch.batch_size == torch.Size([200])
    assert all(math.isfinite(v) for entry in history for v in entry.values())
    for group in ("uav", "ugv"):
        for key in ("loss_objective", "loss_critic", "loss_entropy"):
            assert torch.isfinite(terms[group][key]).all(), (group, key)
        moved = [
            name
            for (g, name), value in before.items()
            if g == group and not torch.equal(value, dict(losses[group].named_parameters())[name])
        ]
        assert any("actor" in name for name in moved) and any("critic" in name for name in moved), group
        # GAE wrote each group's advantage under the group, none at the root.
        n_agents = len(namespace["env"].group_map[group])
        assert batch[group, "advantage"].shape == (200, n_agents, 1)
        mask, action = batch[group, "action_mask"], batch[group, "action"]
        assert mask.gather(-1, action.unsqueeze(-1)).all(), f"{group}: an illegal action was sampled"
    # UAVs fly over the buildings; UGVs' blocked moves are masked, some in every batch of 200 steps.
    assert not batch["ugv", "action_mask"].all(), "the batch has illegal actions to avoid"
    assert not {"advantage", "value_target"} & set(batch.keys())
