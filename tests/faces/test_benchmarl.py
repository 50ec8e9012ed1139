"""BenchMARL: MAPPO through its Python API on the env as a custom task, as docs/libraries.md gives it
(in the ``.venv-benchmarl`` of ``.ci/run``: BenchMARL pins TorchRL 0.11)."""

from __future__ import annotations

import pytest

pytest.importorskip("benchmarl")

import torch


def test_mappo_trains_on_the_env_as_a_custom_task(recipe_blocks_of, namespace_for, one_torch_thread) -> None:
    """The task's groups are the env's (UAVs and UGVs), each observing the 19224-entry Box with the
    mask from the infos as its action mask and the global state for the critic; two iterations of
    200 frames run and move every group's policy weights."""
    build, run = recipe_blocks_of("BenchMARL")
    namespace = namespace_for("BenchMARL")
    exec(compile(build, "docs/libraries.md (BenchMARL, build)", "exec"), namespace)
    experiment = namespace["experiment"]
    assert experiment.group_map == {"uav": ["uav_0", "uav_1"], "ugv": ["ugv_0"]}
    for group, agents in experiment.group_map.items():
        assert experiment.observation_spec[group, "observation"].shape == (len(agents), 19224)
        assert experiment.action_mask_spec[group, "action_mask"].shape == (len(agents), 5)
    assert experiment.state_spec["state"].shape == (2 + 6 * 3 + 49 * 49,)
    policies = experiment.group_policies
    before = {group: [p.detach().clone() for p in policies[group].parameters()] for group in policies}
    exec(compile(run, "docs/libraries.md (BenchMARL, run)", "exec"), namespace)
    assert experiment.total_frames == 400 and experiment.n_iters_performed == 2
    for group, weights in before.items():
        after = list(policies[group].parameters())
        assert any(not torch.equal(w, a) for w, a in zip(weights, after, strict=True)), group
