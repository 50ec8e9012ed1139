"""Fine-tuning a loaded policy with PPO: the masked KL, the value warm-up and the KL anchor."""

import itertools
import json
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking_env.config import make_config
from training.anchor import critic_only_parameters, masked_kl
from training.model_format import load_policy, save_policy
from training.train import Hyperparameters, make_model, make_vec_env
from training.train import main as train_main

SMALL = Hyperparameters(n_steps=32, batch_size=32, n_epochs=2, learning_rate=1e-3)


def test_masked_kl_by_hand():
    anchor = torch.tensor([[0.0, math.log(2.0), 0.0], [0.0, 0.0, 0.0]])
    policy = torch.tensor([[0.0, 0.0, 5.0], [0.0, 0.0, 0.0]])
    mask = torch.tensor([[True, True, False], [True, True, True]])
    # Row 0 over the legal actions: anchor (1/3, 2/3), policy (1/2, 1/2); row 1: equal.
    expected = 1 / 3 * math.log(2 / 3) + 2 / 3 * math.log(4 / 3)
    kl = masked_kl(anchor, policy, mask)
    assert kl[0].item() == pytest.approx(expected, rel=1e-6) and kl[1].item() == pytest.approx(0.0, abs=1e-7)
    # Without a mask the third action counts: anchor (1, 2, 1)/4, policy (1, 1, e^5)/(2 + e^5).
    z = 2 + math.exp(5.0)
    full = 0.25 * math.log(0.25 * z) + 0.5 * math.log(0.5 * z) + 0.25 * math.log(0.25 * z / math.exp(5.0))
    assert masked_kl(anchor[:1], policy[:1], None).item() == pytest.approx(full, rel=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-20, 20), min_size=5, max_size=5),
    st.lists(st.floats(-20, 20), min_size=5, max_size=5),
    st.lists(st.booleans(), min_size=5, max_size=5).filter(any),
)
def test_masked_kl_is_the_kl_of_the_renormalized_legal_actions(anchor, policy, legal):
    a, q, m = (torch.tensor([x], dtype=torch.float32) for x in (anchor, policy, legal))
    q.requires_grad_(True)
    kl = masked_kl(a, q, m.bool())
    kl.sum().backward()
    keep = np.flatnonzero(legal)
    p_brute = np.exp(np.array(anchor, dtype=np.float64)[keep])
    q_brute = np.exp(np.array(policy, dtype=np.float64)[keep])
    p_brute, q_brute = p_brute / p_brute.sum(), q_brute / q_brute.sum()
    assert kl.item() == pytest.approx(float(np.sum(p_brute * np.log(p_brute / q_brute))), abs=1e-4)
    assert kl.item() >= -1e-6
    assert torch.isfinite(q.grad).all() and torch.all(q.grad[0, ~m[0].bool()] == 0)


@pytest.fixture
def fig9_env():
    vec_env = make_vec_env([make_config("fig9")], 1)
    yield vec_env
    vec_env.close()


def test_value_warmup_trains_the_critic_only(fig9_env):
    model = make_model("maskable_ppo", fig9_env, 1, SMALL, fine_tuning=True)
    model.set_fine_tuning(value_warmup=10**6, anchor_coef=0.0)
    before = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
    model.learn(total_timesteps=128)
    critic = critic_only_parameters(model.policy)
    changed = {name for name, p in model.policy.named_parameters() if not torch.equal(before[name], p)}
    critic_names = {name for name, p in model.policy.named_parameters() if id(p) in critic}
    assert changed == critic_names and critic_names
    assert all(p.requires_grad for p in model.policy.parameters())
    # Past the warm-up every part learns.
    model.set_fine_tuning(value_warmup=0, anchor_coef=0.0)
    model.learn(total_timesteps=64, reset_num_timesteps=False)
    assert not torch.equal(before["action_net.weight"], model.policy.action_net.weight)
    assert not torch.equal(
        before["features_extractor.vector_mlp.0.weight"], model.policy.features_extractor.vector_mlp[0].weight
    )


def _buffer_kl(model) -> float:
    return float(
        np.mean(
            [
                masked_kl(
                    model.anchor.get_distribution(obs).distribution.logits,
                    model.policy.get_distribution(obs).distribution.logits,
                    masks,
                ).mean()
                for obs, masks in model._rollout_batches()
            ]
        )
    )


@pytest.mark.parametrize("algo", ["maskable_ppo", "ppo"])
def test_the_anchor_step_pulls_the_policy_back_to_the_anchor(fig9_env, algo):
    model = make_model(algo, fig9_env, 2, SMALL, fine_tuning=True)
    model.set_fine_tuning(value_warmup=0, anchor_coef=1.0)
    model.learn(total_timesteps=32)  # fills the rollout buffer (and takes one anchored update)
    with torch.no_grad():
        model.policy.action_net.weight.add_(torch.randn_like(model.policy.action_net.weight))
    with torch.no_grad():
        kls = [_buffer_kl(model)]
        assert kls[0] > 0.05
    for _ in range(3):
        model._anchor_step()
        with torch.no_grad():
            kls.append(_buffer_kl(model))
    assert kls[-1] < 0.7 * kls[0] and all(b < a for a, b in itertools.pairwise(kls))
    assert all(not p.requires_grad for p in model.anchor.parameters())


def test_a_fine_tuning_run_records_its_settings(fig9_env, tmp_path):
    start = tmp_path / "start"
    save_policy(make_model("maskable_ppo", fig9_env, 3, SMALL).policy, start)
    out = tmp_path / "run"
    argv = [
        "--scenario",
        "fig9",
        "--timesteps",
        "128",
        "--n-envs",
        "1",
        "--n-steps",
        "32",
        "--batch-size",
        "32",
    ]
    argv += ["--eval-episodes", "1", "--init-from", str(start), "--value-warmup", "64", "--anchor-kl", "0.5"]
    assert train_main([*argv, "--out", str(out), "--quiet"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["fine_tuning"] == {"value_warmup": 64, "anchor_coef": 0.5}
    assert load_policy(out)[1]["training"]["fine_tuning"] == {"value_warmup": 64, "anchor_coef": 0.5}
    plain = tmp_path / "plain"
    assert train_main([*argv[:14], "--out", str(plain), "--quiet"]) == 0
    assert json.loads((plain / "run.json").read_text())["fine_tuning"] is None


@pytest.mark.parametrize("flag", [["--value-warmup", "10"], ["--anchor-kl", "0.1"]])
def test_fine_tuning_options_need_a_model_to_start_from(flag, tmp_path, capsys):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        train_main(["--timesteps", "64", *flag, "--out", str(out)])
    assert exit_info.value.code == 2
    assert "give --init-from" in capsys.readouterr().err
    assert not out.exists()


def test_fine_tuning_option_ranges(tmp_path, capsys):
    with pytest.raises(SystemExit):
        train_main(["--timesteps", "64", "--anchor-kl", "-1", "--out", str(tmp_path / "x")])
    assert "-1.0 is out of range: allowed a finite number >= 0" in capsys.readouterr().err
