"""stable-baselines3 and sb3-contrib: MaskablePPO on ``training.MultiAgentVecEnv``, and
``MultiInputPolicy`` reading the ``observation="image"`` map with its CNN."""

from __future__ import annotations

import functools

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")

import torch
from sb3_contrib import MaskablePPO
from stable_baselines3 import PPO
from stable_baselines3.common.torch_layers import NatureCNN

import tracking_env
from training import MultiAgentVecEnv


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_multi_input_policy_reads_the_image_map_with_nature_cnn() -> None:
    """With the image map SB3 picks NatureCNN for it (no ``normalize_images=False`` needed); with
    the float map it flattens it, and the first layer alone is 19,208 x 64 weights."""
    image = MultiAgentVecEnv([lambda: tracking_env.parallel_env(observation="image")])
    model = PPO("MultiInputPolicy", image, n_steps=16, batch_size=16, device="cpu", seed=0)
    extractors = model.policy.features_extractor.extractors
    assert isinstance(extractors["map"], NatureCNN)
    assert isinstance(extractors["vector"], torch.nn.Flatten)
    # NatureCNN on (8, 49, 49): 8x8/4 -> 11, 4x4/2 -> 4, 3x3/1 -> 2: 64 x 2 x 2 features into 256.
    convs = 8 * 32 * 64 + 32 + 32 * 64 * 16 + 64 + 64 * 64 * 9 + 64
    assert _params(extractors["map"]) == convs + (64 * 2 * 2) * 256 + 256
    model.learn(32)
    image.close()

    plain = MultiAgentVecEnv([lambda: tracking_env.parallel_env(observation="dict")])
    flat_model = PPO("MultiInputPolicy", plain, n_steps=16, batch_size=16, device="cpu", seed=0)
    assert isinstance(flat_model.policy.features_extractor.extractors["map"], torch.nn.Flatten)
    first = flat_model.policy.mlp_extractor.policy_net[0]
    assert first.in_features == 8 * 49 * 49 + 11 + 5
    plain.close()


@pytest.mark.parametrize("batched", [True, False])
def test_image_copies_give_the_parallel_envs_uint8_maps(batched: bool) -> None:
    """Copies of the "image" format, stepped as the worlds of one vector env or by themselves,
    give the parallel env's uint8 maps."""
    make = lambda: tracking_env.parallel_env(scenario="fig12", n_uav=1, n_ugv=1, observation="image")  # noqa: E731
    venv = MultiAgentVecEnv([make, make], batched=batched)
    reference = make()
    assert bool(venv._worlds) == batched
    venv.seed(5)
    obs = venv.reset()
    expected, _ = reference.reset(seed=6)
    assert obs["map"].dtype == np.uint8 and venv.observation_space.contains({k: v[0] for k, v in obs.items()})
    np.testing.assert_array_equal(
        obs["map"][2:], np.stack([expected[a]["map"] for a in reference.possible_agents])
    )
    actions = np.zeros(4, dtype=np.int64)
    obs, *_ = venv.step(actions)
    expected, *_ = reference.step(dict.fromkeys(reference.possible_agents, 0))
    np.testing.assert_array_equal(
        obs["map"][2:], np.stack([expected[a]["map"] for a in reference.possible_agents])
    )
    venv.close()


def test_maskable_ppo_never_samples_a_masked_action() -> None:
    """MaskablePPO trains a few rollouts on two copies of a 2 UAV + 2 UGV team; its masked
    predictions from the vec env's masks are always legal for the UGVs."""
    make = functools.partial(
        tracking_env.parallel_env, observation="dict", scenario="fig12", n_uav=2, n_ugv=2, max_cycles=20
    )
    venv = MultiAgentVecEnv([make, make])
    model = MaskablePPO("MultiInputPolicy", venv, n_steps=16, batch_size=64, n_epochs=1, device="cpu", seed=0)
    model.learn(2 * 16 * venv.num_envs)
    assert model.num_timesteps == 2 * 16 * venv.num_envs
    obs = venv.reset()
    for _ in range(10):
        masks = venv.action_masks()
        actions, _ = model.predict(obs, action_masks=masks)
        assert masks[np.arange(venv.num_envs), actions].all()
        obs, _, _, _ = venv.step(actions)
    venv.close()
