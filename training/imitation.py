"""Behaviour cloning of the auction planner: record its decisions, fit the SB3 policy to them.

Two steps, each a command::

    python -m training.imitation record --distribution train:mixed --steps 50000 --seed 0 --out data/auction
    python -m training.imitation record --heldout heldout:cities --steps 5000 --out data/auction_heldout
    python -m training.imitation clone --data data/auction --eval-data data/auction_heldout \\
        --epochs 5 --seed 0 --out runs/bc
    python -m training.imitation record --distribution train:mixed --steps 50000 --seed 1 \\
        --act-with learned:runs/bc --out data/dagger1
    python -m training.imitation clone --data data/auction data/dagger1 --init-from runs/bc \\
        --epochs 3 --seed 0 --out runs/bc_dagger1

**record** plays :class:`baselines.AuctionPlanner` (Algorithm 1, horizon 3) on episodes drawn
from a training distribution (:class:`training.distributions.DistributionEnv`, seeded) or on
the members of a held-out set in turn, and stores, per env-agent step, what the agent observed
and what the auction chose. With ``--act-with learned:DIR`` the vehicles execute that model's
actions instead (the auction's, with probability ``--expert-share`` per env step) while the
auction's choice at every state they reach is still the label: one round of DAgger (Ross, Gordon
and Bagnell, 2011), which teaches the clone to recover from the states its own mistakes lead to,
where the auction's own episodes never go. ``--steps`` counts env-agent steps (one env step of a 1 + 1 team is
two). A dataset directory holds plain ``.npy`` arrays (read with ``allow_pickle=False``; nothing
in them can run code) and ``dataset.json`` (the command, seed, source, counts, timing):

| file | dtype, shape | what |
| --- | --- | --- |
| ``map.npy`` | float16 (S, 8, 49, 49) | the observation's map channels (float16 halves the memory) |
| ``vector.npy`` | float32 (S, 11) | the observation's vector |
| ``action_mask.npy`` | int8 (S, 5) | the legal actions |
| ``action.npy`` | int64 (S,) | the auction's action |
| ``action_values.npy`` | float32 (S, 5) | the auction's value of each first action: the return J of the best legal path starting with it, against the weights of the round the agent won (-inf where no legal path starts with it); the action is their first maximum in float64 (float32 rounding ties 0.3 % of them) |
| ``returns.npy`` | float32 (S,) | discounted team return from this step to the episode's end (``--gamma``) |
| ``episode.npy`` | int32 (S,) | the episode each sample comes from |

**clone** builds the same network as ``python -m training.train`` (``MaskablePPO`` with
:class:`training.features.TrackingExtractor`), or starts from a saved model's weights
(``--init-from``), and minimizes, over the samples of one or more datasets (``--data A B …``) in mini-batches, the cross-entropy
of its masked action logits against the auction's actions plus ``--value-coef`` times the squared
error of its value against the recorded returns (so that PPO fine-tuning starts from a value
head that fits the cloned behaviour). With ``--soft-labels TEMPERATURE`` the policy term is
instead the cross-entropy against :func:`soft_targets` of the auction's recorded action values
(a softmax of each first action's best return, at a temperature relative to the best one): the
network then learns how much worse each alternative is, not only which one the auction took,
and near-ties between equally good moves (a quarter of the decisions are within 1 % of the
best) no longer count as mistakes. Whole episodes are held out for validation
(``--val-fraction``). It reports the accuracy (the policy's most probable legal action equals the
auction's) on the training, validation and every ``--eval-data`` set, and writes the model in our
format (``policy.json``, ``policy.safetensors``: ``--policy learned:OUT``,
``python -m training.train --init-from DIR``), ``run.json`` (command, seed, settings, the data's
records, per-epoch losses and accuracies, timing) and ``history.csv``.

Both commands write their ``--out`` by the rules of :mod:`baselines.outputs`: it may be missing,
empty or an earlier output of ours that nobody changed (replaced); anything else is refused
(``--overwrite`` moves it aside whole), and so is an ``--out`` another run is writing; the output
appears at the end by renames, and Ctrl-C, SIGTERM or a full disk end the run in one line with
``--out`` as it was.

The ``imitation`` library was not used: its releases pin gymnasium 0.29 and stable-baselines3
2.2, while we run gymnasium 1.x and stable-baselines3 2.9; the loop here is short.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from baselines.evaluate import parse_overrides
from baselines.outputs import ResultsDir, run_command, staged
from baselines.provenance import portable_command, portable_path, portable_value
from baselines.signals import exit_quietly_on_signals
from tracking_env.safe_files import read_json_file
from training.extra import library_versions, require_training_extra
from training.extractor_settings import extractor_help, settings_for_run

#: The arrays of a dataset directory, by file stem.
ARRAYS = ("map", "vector", "action_mask", "action", "returns", "episode")
#: Arrays that datasets recorded before they existed lack (``--soft-labels`` needs them).
OPTIONAL_ARRAYS = ("action_values",)
DATASET_FILE = "dataset.json"
#: Largest ``dataset.json`` read (ours hold a few numbers per episode).
MAX_RECORD_BYTES = 16 << 20
#: What ``--overwrite`` does.
OVERWRITE_HELP = (
    "move what is at --out aside whole (to OUT.old-<UTC time>) when it is not a previous output of "
    "ours; nothing is deleted"
)


def _command(argv: Sequence[str]) -> list[str]:
    """The command line an output records."""
    return ["python", "-m", "training.imitation", *argv]


def discounted_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """Return-to-go ``G_t = r_t + gamma G_{t+1}`` of one episode's rewards (T,), with G_T = 0."""
    out = np.zeros(len(rewards), dtype=np.float64)
    running = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        running = float(rewards[t]) + gamma * running
        out[t] = running
    return out


def record(
    steps: int,
    seed: int,
    out: Path,
    distribution: str | None = None,
    heldout: str | None = None,
    n_uav: int = 1,
    n_ugv: int = 1,
    gamma: float = 0.99,
    horizon: int = 3,
    argv: Sequence[str] = (),
    overrides: dict[str, Any] | None = None,
    act_with: str | None = None,
    expert_share: float = 0.0,
    threads: int = 1,
    overwrite: bool = False,
    results: ResultsDir | None = None,
) -> dict[str, Any]:
    """Record at least ``steps`` env-agent steps of the auction planner (whole episodes) into ``out``.

    Exactly one of ``distribution`` (a training distribution name) and ``heldout`` (a held-out
    set's name; its members are played in turn with seeds ``seed``, ``seed + 1``, …) is given;
    ``overrides`` (nested config fields, e.g. ``{"duration_s": 40}``) change the held-out members.
    ``act_with`` (a learned-policy spec, ``learned:DIR``) makes that model drive the episodes:
    at each env step the team executes the auction's actions with probability ``expert_share``
    and the model's (deterministic) otherwise, drawn from a stream of ``seed``; the labels are
    always the auction's. ``threads``: torch intra-op threads of the model's forward passes (one
    is the fastest for one team's batch, and recordings side by side would otherwise each start
    a thread per core and contend for them). ``out`` follows the rules of
    :mod:`baselines.outputs` (``overwrite`` moves what is not ours aside); with ``results``
    (prepared by the caller, who commits it) the dataset is written into its staging instead.

    Returns:
        The dataset record (also written to ``out/dataset.json``).
    """
    from baselines.policies import AuctionPlanner
    from tracking_env.distributions import distribution as get_distribution
    from tracking_env.distributions import heldout_configs
    from tracking_env.env import UrbanTrackingEnv
    from training.distributions import DistributionEnv

    if (distribution is None) == (heldout is None):
        raise ValueError("give exactly one of --distribution and --heldout")
    if not 0.0 <= expert_share <= 1.0:
        raise ValueError(f"expert_share={expert_share} must be in [0, 1]")
    if threads < 1:
        raise ValueError(f"threads={threads} must be at least 1")
    learner = None if act_with is None else _load_learner(act_with, threads)
    mixing = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    source: Any
    if distribution is not None:
        source = DistributionEnv(get_distribution(distribution), n_uav, n_ugv)
    else:
        members = heldout_configs(heldout or "", {"n_uav": n_uav, "n_ugv": n_ugv, **(overrides or {})})
    columns: dict[str, list[np.ndarray]] = {name: [] for name in ARRAYS + OPTIONAL_ARRAYS}
    start = time.perf_counter()
    total, episode, map_seeds = 0, 0, []
    with staged(out, overwrite, _command(argv), results) as staging:
        while total < steps:
            if distribution is not None:
                observations, _ = source.reset(seed=seed if episode == 0 else None)
                env, map_seeds = source.env, [*map_seeds, source.map_seed]
            else:
                env = UrbanTrackingEnv(config=members[episode % len(members)], observation="dict")
                observations, _ = env.reset(seed=seed + episode)
            planner = AuctionPlanner(env, horizon=horizon)
            driver = None if learner is None else learner(env)
            agents = list(env.possible_agents)
            rewards = []
            while env.agents:
                actions = planner.act(observations)
                executed = actions
                if driver is not None and mixing.random() >= expert_share:
                    executed = driver.act(observations)
                for agent in agents:
                    obs = observations[agent]
                    columns["map"].append(obs["map"].astype(np.float16))
                    columns["vector"].append(obs["vector"].astype(np.float32))
                    columns["action_mask"].append(obs["action_mask"].astype(np.int8))
                    columns["action"].append(np.int64(actions[agent]))
                    columns["action_values"].append(planner.action_values[agent].astype(np.float32))
                    columns["episode"].append(np.int32(episode))
                observations, step_rewards, _, _, _ = env.step(executed)
                rewards.append(float(step_rewards[agents[0]]))
            returns = discounted_returns(np.array(rewards), gamma).astype(np.float32)
            columns["returns"].extend(np.repeat(returns, len(agents)))
            total += len(rewards) * len(agents)
            episode += 1
        for name in ARRAYS + OPTIONAL_ARRAYS:
            np.save(staging / f"{name}.npy", np.stack(columns[name]), allow_pickle=False)
        info = {
            "command": "python -m training.imitation " + shlex.join(portable_command(argv)),
            "policy": "auction",
            "acted_by": "auction" if act_with is None else portable_value(act_with),
            "expert_share": 1.0 if act_with is None else expert_share,
            "threads": threads,
            "horizon": horizon,
            "seed": seed,
            "distribution": distribution,
            "heldout": heldout,
            "team": {"n_uav": n_uav, "n_ugv": n_ugv},
            "gamma": gamma,
            "samples": total,
            "episodes": episode,
            "map_seeds": map_seeds,
            "seconds": time.perf_counter() - start,
            "versions": library_versions(),
        }
        (staging / DATASET_FILE).write_text(json.dumps(info, indent=2))
    return info


def _check_act_with(spec: str) -> Path:
    """The model directory of ``--act-with learned:DIR``.

    Raises:
        ValueError: another spec, or DIR without a ``policy.json`` (naming what is there).
    """
    from tracking_env.policies import PolicySpec

    parsed = PolicySpec.parse(spec)
    if parsed.name != "learned" or not parsed.argument:
        raise ValueError(f"--act-with {spec!r}: expected learned:DIR, a model directory of ours")
    directory = Path(parsed.argument)
    if not (directory / "policy.json").is_file():
        found = (
            "nothing"
            if not os.path.lexists(directory)
            else ("a file" if not directory.is_dir() else "a directory without policy.json")
        )
        raise ValueError(
            f"--act-with {spec!r}: {directory} is {found}; expected a model directory of ours "
            "(policy.json and policy.safetensors: python -m training.train's or clone's --out)"
        )
    return directory


def _load_learner(spec: str, threads: int = 1) -> Any:
    """A factory ``env -> LearnedPolicy`` of the model ``spec`` (``learned:DIR``), loaded once,
    with ``threads`` torch threads in this process."""
    import torch

    from training.model_format import load_policy
    from training.policy import LearnedPolicy

    directory = _check_act_with(spec)
    torch.set_num_threads(threads)
    policy, _ = load_policy(directory)
    policy.set_training_mode(False)
    return lambda env: LearnedPolicy(env, policy, deterministic=True)


def load_datasets(directories: Sequence[Path]) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """The arrays of several datasets end to end, with their records; episode numbers are
    renumbered so that no two datasets share one (0 … E_1 - 1, then E_1 …). An array of
    :data:`OPTIONAL_ARRAYS` is kept only when every dataset has it.

    Raises:
        ValueError: no directory, or datasets whose arrays differ in shape (other observations).
    """
    if not directories:
        raise ValueError("--data: give at least one dataset directory")
    loaded = [load_dataset(directory) for directory in directories]
    names = ARRAYS + tuple(name for name in OPTIONAL_ARRAYS if all(name in arrays for arrays, _ in loaded))
    for (arrays, _), directory in zip(loaded[1:], directories[1:], strict=True):
        for name in names:
            if arrays[name].shape[1:] != loaded[0][0][name].shape[1:]:
                raise ValueError(
                    f"{directory}: {name}.npy has samples of shape {arrays[name].shape[1:]}, "
                    f"{directories[0]} of {loaded[0][0][name].shape[1:]}"
                )
    if len(loaded) == 1:
        return {name: loaded[0][0][name] for name in names}, [loaded[0][1]]
    offsets = np.cumsum([0] + [int(arrays["episode"].max()) + 1 for arrays, _ in loaded[:-1]])
    merged = {
        name: np.concatenate(
            [
                arrays[name] + np.int32(offset) if name == "episode" else arrays[name]
                for (arrays, _), offset in zip(loaded, offsets, strict=True)
            ]
        )
        for name in names
    }
    return merged, [info for _, info in loaded]


def load_dataset(directory: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays (memory-mapped: read from disk as they are indexed) and the record of a dataset
    directory (no pickles are read); those of :data:`OPTIONAL_ARRAYS` when present.

    Raises:
        FileNotFoundError: a missing file; ValueError: a record that is not a regular file of
            bounded size and depth, an array that is not a regular file, or arrays of different
            lengths.
    """
    directory = Path(directory)
    info_path = directory / DATASET_FILE
    if not info_path.is_file():
        raise FileNotFoundError(
            f"no {DATASET_FILE} in {directory}: not a dataset of training.imitation record"
        )
    info = read_json_file(info_path, MAX_RECORD_BYTES, "dataset record")
    present = ARRAYS + tuple(name for name in OPTIONAL_ARRAYS if (directory / f"{name}.npy").is_file())
    for name in present:
        if not (directory / f"{name}.npy").is_file():  # a FIFO or a device would block or never end
            raise ValueError(f"{directory / name}.npy is not a regular file: only regular files are read")
    arrays = {name: np.load(directory / f"{name}.npy", mmap_mode="r", allow_pickle=False) for name in present}
    lengths = {name: len(a) for name, a in arrays.items()}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"{directory}: the arrays have different lengths {lengths}")
    return arrays, info


def _batch(arrays: dict[str, np.ndarray], index: np.ndarray) -> tuple[dict[str, Any], Any, Any, Any]:
    """Torch tensors of the samples ``index``: observations, actions, masks (bool), returns."""
    import torch

    obs = {
        "map": torch.from_numpy(arrays["map"][index].astype(np.float32)),
        "vector": torch.from_numpy(arrays["vector"][index]),
        "action_mask": torch.from_numpy(arrays["action_mask"][index].astype(np.float32)),
    }
    masks = arrays["action_mask"][index].astype(bool)
    actions = torch.from_numpy(arrays["action"][index])
    returns = torch.from_numpy(arrays["returns"][index])
    return obs, actions, masks, returns


def soft_targets(
    values: np.ndarray, masks: np.ndarray, actions: np.ndarray, temperature: float
) -> np.ndarray:
    """Target distributions (S, A) float32 from the auction's first-action values.

    ``q_a ∝ exp((v_a - v*) / (temperature v*))`` over the legal actions ``a`` (``masks`` (S, A)
    bool) of finite value ``v_a`` (``values`` (S, A), units of J), ``v*`` the best of them: the
    temperature is relative to the best return, so an action ``temperature`` x 100 % worse than
    the best weighs ``1/e`` of it whatever the scale of the returns (which spans orders of
    magnitude between a lost and a tracked target). A sample whose best value is not positive
    and finite gets the one-hot of its recorded action (``actions`` (S,)).
    """
    legal = masks & np.isfinite(values)
    best = np.where(legal, values, -np.inf).max(axis=1)
    usable = np.isfinite(best) & (best > 0.0)
    scale = np.where(usable, temperature * best, 1.0)
    shift = np.where(usable, best, 0.0)
    logits = np.where(legal, (values - shift[:, None]) / scale[:, None], -np.inf)
    logits[~usable] = -np.inf
    logits[~usable, actions[~usable]] = 0.0
    weights = np.exp(logits)
    return (weights / weights.sum(axis=1, keepdims=True)).astype(np.float32)


def choices(
    policy: Any, arrays: dict[str, np.ndarray], index: np.ndarray, batch_size: int = 1024
) -> np.ndarray:
    """The policy's most probable legal action (int64 (len(index),)) on the samples ``index``."""
    import torch

    policy.set_training_mode(False)
    picked = [np.empty(0, dtype=np.int64)]
    with torch.no_grad():
        for begin in range(0, len(index), batch_size):
            obs, _, masks, _ = _batch(arrays, index[begin : begin + batch_size])
            probs = policy.get_distribution(obs, action_masks=masks).distribution.probs
            picked.append(probs.argmax(dim=1).numpy().astype(np.int64))
    return np.concatenate(picked)


def accuracy(policy: Any, arrays: dict[str, np.ndarray], index: np.ndarray, batch_size: int = 1024) -> float:
    """Fraction of the samples ``index`` where the policy's most probable legal action is the
    recorded one (NaN for no sample)."""
    if len(index) == 0:
        return float("nan")
    return float(np.mean(choices(policy, arrays, index, batch_size) == arrays["action"][index]))


def value_regret(arrays: dict[str, np.ndarray], index: np.ndarray, picked: np.ndarray) -> float:
    """Mean relative return given up by the actions ``picked`` on the samples ``index``:
    ``(v* - v_picked) / v*`` from the recorded action values, over the samples whose best value
    is positive and finite (NaN when there is none, or no ``action_values``). 0 for the auction's
    own choices; unlike the accuracy, picking either of two equally good moves costs nothing."""
    if "action_values" not in arrays or len(index) == 0:
        return float("nan")
    values = np.asarray(arrays["action_values"][index], dtype=np.float64)
    masks = arrays["action_mask"][index].astype(bool)
    best = np.where(masks, values, -np.inf).max(axis=1)
    usable = np.isfinite(best) & (best > 0.0)
    if not usable.any():
        return float("nan")
    got = values[np.arange(len(index)), picked]
    return float(np.mean((best[usable] - got[usable]) / best[usable]))


def split_episodes(
    episodes: np.ndarray, val_fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices of the training and validation sets: whole episodes go to validation
    (``val_fraction`` of them, at least one when there are two or more and the fraction is > 0)."""
    ids = np.unique(episodes)
    n_val = (
        0 if val_fraction == 0 or len(ids) < 2 else min(len(ids) - 1, max(1, round(val_fraction * len(ids))))
    )
    val_ids = rng.choice(ids, size=n_val, replace=False)
    is_val = np.isin(episodes, val_ids)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def clone(
    data: Path | Sequence[Path],
    out: Path,
    eval_data: Sequence[Path] = (),
    epochs: int = 5,
    batch_size: int = 256,
    learning_rate: float = 5e-4,
    value_coef: float = 0.1,
    val_fraction: float = 0.1,
    seed: int = 0,
    threads: int = 1,
    argv: Sequence[str] = (),
    progress: bool = True,
    init_from: Path | None = None,
    extractor: dict[str, int | float] | None = None,
    soft_labels: float | None = None,
    overwrite: bool = False,
    results: ResultsDir | None = None,
) -> dict[str, Any]:
    """Fit a MaskablePPO policy to recorded datasets (see the module) and save it in ``out``.

    ``data`` is one dataset directory or several (joined); ``init_from`` a saved model whose
    weights the fit starts from (a fresh network otherwise); ``extractor`` the feature
    extractor's settings (:data:`training.extractor_settings.EXTRACTOR_SETTINGS`);
    ``soft_labels`` a temperature (> 0): fit :func:`soft_targets` of the recorded action
    values instead of the recorded actions (every dataset must hold ``action_values.npy``).
    ``out``, ``overwrite`` and ``results`` as for :func:`record`.

    Returns:
        The run record (also ``out/run.json``).
    """
    require_training_extra("behaviour cloning")
    import torch
    from torch.nn import functional

    from tracking_env.config import make_config
    from training.model_format import save_policy
    from training.train import Hyperparameters, make_model, make_vec_env
    from training.train import init_from as init_from_model

    directories = [Path(data)] if isinstance(data, (str, Path)) else [Path(d) for d in data]
    arrays, infos = load_datasets(directories)
    if soft_labels is not None:
        _check_soft_labels(soft_labels, arrays, directories)
    extra = [load_dataset(path) for path in eval_data]
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    train_idx, val_idx = split_episodes(arrays["episode"], val_fraction, rng)
    vec_env = make_vec_env([make_config("fig9")], 1)
    try:
        model = make_model(
            "maskable_ppo", vec_env, seed, Hyperparameters(learning_rate=learning_rate), extractor=extractor
        )
        started_from = None if init_from is None else init_from_model(model, Path(init_from))
    finally:
        vec_env.close()
    policy = model.policy
    optimizer = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    history = []
    start = time.perf_counter()
    with staged(out, overwrite, _command(argv), results) as staging:
        for epoch in range(1, epochs + 1):
            policy.set_training_mode(True)
            order = rng.permutation(train_idx)
            losses = []
            for begin in range(0, len(order), batch_size):
                index = order[begin : begin + batch_size]
                obs, actions, masks, returns = _batch(arrays, index)
                if soft_labels is None:
                    values, log_prob, _ = policy.evaluate_actions(obs, actions, action_masks=masks)
                    policy_loss = -log_prob.mean()
                else:
                    targets = soft_targets(
                        arrays["action_values"][index], masks, arrays["action"][index], soft_labels
                    )
                    values, log_probs = _values_and_log_probs(policy, obs, masks)
                    policy_loss = -(torch.from_numpy(targets) * log_probs).sum(dim=1).mean()
                value_loss = functional.mse_loss(values.flatten(), returns)
                loss = policy_loss + value_coef * value_loss
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(policy.parameters(), 0.5)
                optimizer.step()
                losses.append((float(policy_loss.detach()), float(value_loss.detach())))
            row = {
                "epoch": epoch,
                "seconds": time.perf_counter() - start,
                "cross_entropy": float(np.mean([p for p, _ in losses])),
                "value_mse": float(np.mean([v for _, v in losses])),
            }
            for split, index in (("train", train_idx), ("val", val_idx)):
                picked = choices(policy, arrays, index)
                row[f"{split}_accuracy"] = (
                    float(np.mean(picked == arrays["action"][index])) if len(index) else float("nan")
                )
                row[f"{split}_regret"] = value_regret(arrays, index, picked)
            for k, (extra_arrays, _) in enumerate(extra):
                row[f"eval{k}_accuracy"] = accuracy(
                    policy, extra_arrays, np.arange(len(extra_arrays["action"]))
                )
            history.append(row)
            if progress:
                print(" ".join(f"{key} {value:.4g}" for key, value in row.items()), file=sys.stderr)
        record = {
            "command": "python -m training.imitation " + shlex.join(portable_command(argv)),
            "algo": "maskable_ppo",
            "method": "behaviour cloning of the auction planner",
            "seed": seed,
            "data": {
                "paths": [portable_path(d) for d in directories],
                "samples": sum(info["samples"] for info in infos),
                "episodes": sum(info["episodes"] for info in infos),
                "datasets": [
                    {
                        "path": portable_path(d),
                        **{k: info[k] for k in ("samples", "episodes", "distribution", "heldout", "seed")},
                        "acted_by": portable_value(info.get("acted_by", "auction")),
                    }
                    for d, info in zip(directories, infos, strict=True)
                ],
            },
            "init_from": started_from,
            "features_extractor_kwargs": dict(extractor or {}),
            "eval_data": [
                {
                    "path": portable_path(p),
                    **{k: i[k] for k in ("samples", "episodes", "distribution", "heldout", "seed")},
                }
                for p, (_, i) in zip(eval_data, extra, strict=True)
            ],
            "settings": {
                "labels": "actions" if soft_labels is None else "soft",
                "soft_label_temperature": soft_labels,
                "epochs": epochs,
                "batch_size": batch_size,
                "learning_rate": learning_rate,
                "value_coef": value_coef,
                "val_fraction": val_fraction,
                "threads": threads,
                "train_samples": len(train_idx),
                "val_samples": len(val_idx),
            },
            "history": history,
            "parameters": sum(p.numel() for p in policy.parameters()),
            "seconds": time.perf_counter() - start,
            "versions": library_versions(),
            "machine": {"platform": platform.platform()},
        }
        policy.set_training_mode(False)
        save_policy(
            policy, staging, training={k: record[k] for k in ("command", "algo", "method", "seed", "data")}
        )
        (staging / "run.json").write_text(json.dumps(record, indent=2))
        header = list(history[0])
        lines = [",".join(header)] + [",".join(f"{row[h]}" for h in header) for row in history]
        (staging / "history.csv").write_text("\n".join(lines) + "\n")
    return record


def _check_soft_labels(
    temperature: float, arrays: dict[str, np.ndarray], directories: Sequence[Path]
) -> None:
    """Refuse a temperature that is not a finite number > 0, or data without action values.

    Raises:
        ValueError: naming the value or the datasets that lack ``action_values.npy``.
    """
    if isinstance(temperature, bool) or not 0.0 < float(temperature) < float("inf"):
        raise ValueError(f"--soft-labels {temperature!r}: the temperature must be a finite number > 0")
    if "action_values" not in arrays:
        lacking = [str(d) for d in directories if not (Path(d) / "action_values.npy").is_file()]
        raise ValueError(
            f"--soft-labels needs the auction's action values, and {lacking} hold none "
            "(recorded before action_values.npy existed: record them again)"
        )
    if arrays["action_values"].shape != arrays["action_mask"].shape:
        raise ValueError(
            f"action_values.npy has shape {arrays['action_values'].shape}, "
            f"expected that of action_mask.npy {arrays['action_mask'].shape}"
        )


def _values_and_log_probs(policy: Any, obs: dict[str, Any], masks: np.ndarray) -> tuple[Any, Any]:
    """The value (B, 1) and the masked log-probabilities (B, A) of every action, in one pass
    through the features (as ``evaluate_actions``, which gives one action's)."""
    features = policy.extract_features(obs)
    if policy.share_features_extractor:
        latent_pi, latent_vf = policy.mlp_extractor(features)
    else:
        latent_pi = policy.mlp_extractor.forward_actor(features[0])
        latent_vf = policy.mlp_extractor.forward_critic(features[1])
    distribution = policy.action_dist.proba_distribution(action_logits=policy.action_net(latent_pi))
    distribution.apply_masking(masks)
    return policy.value_net(latent_vf), distribution.distribution.logits


def build_parser() -> argparse.ArgumentParser:
    """The CLI's parser: the ``record`` and ``clone`` commands."""
    parser = argparse.ArgumentParser(prog="python -m training.imitation", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    rec = commands.add_parser("record", help="record the auction planner's decisions")
    source = rec.add_mutually_exclusive_group(required=True)
    source.add_argument("--distribution", help="a training distribution, e.g. train:mixed")
    source.add_argument("--heldout", help="a held-out set, e.g. heldout:cities")
    rec.add_argument("--steps", type=int, required=True, help="env-agent steps to record (whole episodes)")
    rec.add_argument("--seed", type=int, default=0, help="seed (default: %(default)s)")
    rec.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="n_uav=N or n_ugv=N: the team (default: 1 + 1)",
    )
    rec.add_argument(
        "--gamma", type=float, default=0.99, help="discount of the recorded returns (default: %(default)s)"
    )
    rec.add_argument(
        "--act-with",
        metavar="learned:DIR",
        help="a model that drives the episodes while the auction labels them (DAgger)",
    )
    rec.add_argument(
        "--expert-share",
        type=float,
        default=0.0,
        help="with --act-with: probability per env step of executing the auction's actions (default: %(default)s)",
    )
    rec.add_argument(
        "--threads", type=int, default=1, help="with --act-with: torch threads (default: %(default)s)"
    )
    rec.add_argument(
        "--out", type=Path, required=True, help="a new or empty directory, or a previous dataset (replaced)"
    )
    rec.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    fit = commands.add_parser("clone", help="fit the policy to a recorded dataset")
    fit.add_argument(
        "--data", type=Path, nargs="+", required=True, help="dataset directories of record (joined)"
    )
    fit.add_argument("--init-from", type=Path, help="a model directory whose weights the fit starts from")
    fit.add_argument("--eval-data", type=Path, nargs="*", default=[], help="datasets to report accuracy on")
    fit.add_argument("--epochs", type=int, default=5, help="passes over the data (default: %(default)s)")
    fit.add_argument("--batch-size", type=int, default=256, help="samples per step (default: %(default)s)")
    fit.add_argument(
        "--learning-rate", type=float, default=5e-4, help="Adam learning rate (default: %(default)s)"
    )
    fit.add_argument(
        "--value-coef", type=float, default=0.1, help="weight of the value loss (default: %(default)s)"
    )
    fit.add_argument(
        "--val-fraction", type=float, default=0.1, help="episodes held out (default: %(default)s)"
    )
    fit.add_argument(
        "--extractor",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="feature-extractor setting, repeatable (the extractor's default where not given; with "
        "--init-from the loaded model's, and settings that build another network are refused): "
        + extractor_help(),
    )
    fit.add_argument(
        "--soft-labels",
        type=float,
        metavar="TEMPERATURE",
        help="fit the auction's action values (a softmax of temperature TEMPERATURE x the best "
        "value, > 0) instead of its actions; the data must hold action_values.npy (default: the actions)",
    )
    fit.add_argument("--seed", type=int, default=0, help="seed (default: %(default)s)")
    fit.add_argument("--threads", type=int, default=1, help="torch threads (default: %(default)s)")
    fit.add_argument(
        "--out", type=Path, required=True, help="a new or empty directory, or a previous model (replaced)"
    )
    fit.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    fit.add_argument("--quiet", action="store_true", help="no per-epoch lines")
    return parser


def _check(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` naming the first option out of range."""
    positive = ["steps", "threads"] if args.command == "record" else ["epochs", "batch_size", "threads"]
    for name in positive:
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}={getattr(args, name)} must be at least 1")
    if args.seed < 0:
        raise ValueError(f"--seed={args.seed} must be at least 0")
    if args.command == "record":
        if not 0.0 <= args.gamma <= 1.0:
            raise ValueError(f"--gamma={args.gamma} must be in [0, 1]")
        if not 0.0 <= args.expert_share <= 1.0:
            raise ValueError(f"--expert-share={args.expert_share} must be in [0, 1]")
        if args.act_with is not None:
            _check_act_with(args.act_with)
        if args.act_with is None and args.expert_share != 0.0:
            raise ValueError("--expert-share needs --act-with")
        team = parse_overrides(args.overrides)
        unknown = sorted(set(team) - {"n_uav", "n_ugv"})
        if unknown:
            raise ValueError(f"--set {unknown}: only n_uav and n_ugv can be set here")
        for key, value in team.items():
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 8:
                raise ValueError(f"--set {key}={value!r} must be an integer in [1, 8]")
        from tracking_env.distributions import DISTRIBUTIONS, HELDOUT

        if args.distribution is not None and args.distribution not in DISTRIBUTIONS:
            raise ValueError(f"--distribution {args.distribution!r}: expected one of {sorted(DISTRIBUTIONS)}")
        if args.heldout is not None and args.heldout not in HELDOUT:
            raise ValueError(f"--heldout {args.heldout!r}: expected one of {sorted(HELDOUT)}")
    else:
        if args.learning_rate <= 0 or args.value_coef < 0 or not 0.0 <= args.val_fraction < 1.0:
            raise ValueError(
                f"--learning-rate={args.learning_rate} must be > 0, --value-coef={args.value_coef} >= 0 and "
                f"--val-fraction={args.val_fraction} in [0, 1)"
            )
        if args.init_from is not None and not (args.init_from / "policy.json").is_file():
            raise ValueError(
                f"--init-from {args.init_from}: no policy.json there (a model directory of ours)"
            )
        settings_for_run(args.extractor, args.init_from)
        if args.soft_labels is not None and not 0.0 < args.soft_labels < float("inf"):
            raise ValueError(f"--soft-labels={args.soft_labels} must be a finite number > 0")


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI. Exit codes: 0; 2 on a bad option or a refused ``--out``; 1 when the disk filled or
    the output could not be swapped in; 130 on Ctrl-C and 143 on SIGTERM (one line each)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _check(args)
    except ValueError as err:
        parser.error(str(err))
    what = "dataset" if args.command == "record" else "model"

    def work(results: ResultsDir) -> list[str]:
        try:
            return [(_record if args.command == "record" else _clone)(args, argv, results)]
        except (ValueError, FileNotFoundError) as err:  # a model or dataset that does not fit
            parser.error(str(err))

    return run_command(parser, args.out, args.overwrite, _command(argv), work, what)


def _record(args: argparse.Namespace, argv: Sequence[str], results: ResultsDir) -> str:
    """``record`` as the command line says, into ``results``; the line to print."""
    team = parse_overrides(args.overrides)
    info = record(
        args.steps,
        args.seed,
        args.out,
        args.distribution,
        args.heldout,
        team.get("n_uav", 1),
        team.get("n_ugv", 1),
        args.gamma,
        argv=argv,
        act_with=args.act_with,
        expert_share=args.expert_share,
        threads=args.threads,
        results=results,
    )
    return (
        f"recorded {info['samples']:,} env-agent steps ({info['episodes']} episodes) in "
        f"{info['seconds']:.0f} s into {args.out}/"
    )


def _clone(args: argparse.Namespace, argv: Sequence[str], results: ResultsDir) -> str:
    """``clone`` as the command line says, into ``results``; the line to print."""
    rec = clone(
        args.data,
        args.out,
        args.eval_data,
        args.epochs,
        args.batch_size,
        args.learning_rate,
        args.value_coef,
        args.val_fraction,
        args.seed,
        args.threads,
        argv,
        not args.quiet,
        args.init_from,
        settings_for_run(args.extractor, args.init_from),
        args.soft_labels,
        results=results,
    )
    last = rec["history"][-1]
    return (
        f"cloned in {rec['seconds']:.0f} s: accuracy train {last['train_accuracy']:.3f}, validation "
        f"{last['val_accuracy']:.3f}; model in {args.out}/"
    )


if __name__ == "__main__":
    code = main()
    exit_quietly_on_signals("the run had ended")
    raise SystemExit(code)
