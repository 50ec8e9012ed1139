"""A rollout's views resampled once per update: the same features, gradients and weights."""

import copy

import numpy as np
import pytest
import torch

import training.view_cache as view_cache
from tracking_env.config import make_config
from training.anchor import AnchorMixin
from training.train import Hyperparameters, make_model, make_vec_env
from training.view_cache import CachedViewsMixin, cache_views

SMALL = Hyperparameters(n_steps=32, batch_size=32, n_epochs=2, learning_rate=1e-3)


@pytest.fixture
def fig9_env():
    vec_env = make_vec_env([make_config("fig9")], 1)
    yield vec_env
    vec_env.close()


def _filled(model) -> None:
    """Collect one rollout into ``model.rollout_buffer`` (what ``learn`` does before ``train``)."""
    _, callback = model._setup_learn(SMALL.n_steps * model.n_envs, None)
    callback.on_training_start(locals(), globals())
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=SMALL.n_steps)


def test_the_extractor_reads_stacked_views_as_it_reads_maps(fig9_env):
    extractor = make_model("maskable_ppo", fig9_env, 0, SMALL).policy.features_extractor
    generator = torch.Generator().manual_seed(0)
    observations = {
        "map": torch.rand(6, 8, 49, 49, generator=generator),
        "vector": torch.rand(6, 11, generator=generator) * 2 - 1,
        "action_mask": torch.ones(6, 5),
    }
    observations["vector"][:, 4] = torch.tensor([1.0, 0.0, 1.0, 0.0, 1.0, 0.0])
    stacked = extractor.stacked_views(observations)
    local, wide = extractor.views(observations)
    assert stacked.shape == (6, 2, 9, 25, 25)
    assert torch.equal(stacked[:, 0], local) and torch.equal(stacked[:, 1], wide)
    with torch.no_grad():
        from_maps = extractor(observations)
        from_views = extractor({**observations, "map": stacked})
    assert torch.equal(from_maps, from_views)


def test_cache_views_puts_each_stored_observation_s_views_in_place_of_its_map(fig9_env):
    model = make_model("maskable_ppo", fig9_env, 1, SMALL)
    _filled(model)
    buffer = model.rollout_buffer
    maps, vectors = buffer.observations["map"].copy(), buffer.observations["vector"].copy()
    assert maps.shape == (SMALL.n_steps, 2, 8, 49, 49)
    extractor = model.policy.features_extractor
    assert cache_views(buffer, extractor)
    views = buffer.observations["map"]
    assert views.shape == (SMALL.n_steps, 2, 2, 9, 25, 25) and views.dtype == np.float32
    for step, slot in [(0, 0), (7, 1), (SMALL.n_steps - 1, 0)]:
        with torch.no_grad():
            alone = extractor.stacked_views(
                {
                    "map": torch.from_numpy(maps[step, slot][None]),
                    "vector": torch.from_numpy(vectors[step, slot][None]),
                }
            )
        np.testing.assert_allclose(views[step, slot], alone[0].numpy(), rtol=0, atol=1e-6)
    # The views are not resampled twice, nor once the buffer is flattened.
    assert not cache_views(buffer, extractor)
    next(buffer.get(SMALL.batch_size))
    assert not cache_views(buffer, extractor)
    assert not cache_views(buffer, torch.nn.Linear(1, 1))


@pytest.mark.parametrize("algo", ["maskable_ppo", "ppo"])
def test_an_update_on_cached_views_trains_the_same_weights(fig9_env, algo, monkeypatch):
    model = make_model(algo, fig9_env, 2, SMALL, fine_tuning=True)
    model.set_fine_tuning(value_warmup=0, anchor_coef=1.0)
    assert isinstance(model, CachedViewsMixin) and isinstance(model, AnchorMixin)
    _filled(model)
    buffer = copy.deepcopy(model.rollout_buffer)
    weights, optimizer = (
        copy.deepcopy(model.policy.state_dict()),
        copy.deepcopy(model.policy.optimizer.state_dict()),
    )
    trained = []
    for cached in (True, False):
        model.rollout_buffer = copy.deepcopy(buffer)
        model.policy.load_state_dict(weights)
        model.policy.optimizer.load_state_dict(optimizer)
        if not cached:
            monkeypatch.setattr(view_cache, "cache_views", lambda *_: False)
        np.random.seed(3)  # the mini-batches' order (SB3 draws it from numpy's global state)
        model.train()
        # Flattened by the update: (N, 2, 9, 25, 25) views or (N, 8, 49, 49) maps.
        assert model.rollout_buffer.observations["map"].ndim == (5 if cached else 4)
        trained.append({name: p.detach().clone() for name, p in model.policy.named_parameters()})
    for name, value in trained[0].items():
        assert not torch.equal(value, weights[name]), f"{name} did not train"
        torch.testing.assert_close(value, trained[1][name], rtol=0, atol=1e-6, msg=name)
