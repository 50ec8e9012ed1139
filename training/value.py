"""Leaf values from rollouts: record the auction's leaves and what followed them, fit the value.

Three commands::

    python -m training.value record --distribution train:mixed --episodes 300 --seed 0 --out data/leaves_mixed
    python -m training.value fit --data data/leaves_mixed data/leaves_streets --steps 30 --gamma 1 \\
        --epochs 30 --seed 0 --out runs/leaf_value
    python -m training.value record --distribution train:mixed --episodes 300 --seed 2 \\
        --leaf-value runs/leaf_value --out data/leaves_mixed_r1
    python -m training.value check --model runs/leaf_value --data data/leaves_heldout

**record** plays :class:`baselines.AuctionPlanner` (horizon n, default 3; with ``--leaf-value
DIR`` the auction with that model's learned leaves, for a round of fitting on the states the
improved planner reaches) on episodes drawn from a training distribution (seeded, as
:class:`training.distributions.DistributionEnv` draws them) or on the members of a held-out set
in turn (for measurements only). At every decision t it keeps the tree and the predicted belief;
n steps later, when the actions the team executed from t are known, it takes the leaf of the
tree those actions reach (a leaf of the decision's own tree: the executed sequence) and stores,
for every vehicle in the order the auction assigned them, what the planner sees at that leaf:
the coarse mass of the last depth's weights after the earlier winners' paths were discounted
(the residual weights of that round), and the leaf pose. The team's rewards of every step are
kept, so that the fit can form any target Σ_{s=1..H} gamma^(s-1) r_{t+n+s}. A dataset
directory holds plain ``.npy`` arrays (read with ``allow_pickle=False``) and ``dataset.json``:

| file | dtype, shape | what |
| --- | --- | --- |
| ``mass.npy`` | float32 (S, N, Rc, Cc) | coarse residual mass of each round, in assignment order |
| ``leaves.npy`` | float32 (S, N, 4) | the leaf rows (north, east, heading, is-UAV) in that order |
| ``leaf_step.npy`` | int32 (S,) | the env step of the leaf (t + n) |
| ``episode.npy`` | int32 (S,) | the sample's episode |
| ``rewards.npy`` | float32 (R,) | every episode's team rewards, end to end |
| ``offsets.npy`` | int64 (E + 1,) | episode e's rewards are ``rewards[offsets[e]:offsets[e + 1]]`` |
| ``free.npy`` | bool (E, rows, cols) | each episode's free cells (its buildings) |

**fit** builds the features (:class:`baselines.leaf_value.LeafFeatures`, on each episode's map)
and fits :class:`training.value_model.ValueNet` so that the team's value, the sum of its
vehicles' values (each on its round's residual weights and its teammates assigned before it),
matches the target (mean squared error; Adam; whole episodes held out for validation). It
writes the model folder (``value.json``, ``value.safetensors``), ``history.csv`` and
``learning_curve.png``.

**check** prints what a model predicts against the targets of a dataset (R², mean error,
by decile of the prediction) and writes them as JSON with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from baselines.leaf_value import Featurizer, LeafFeatures, ValueTarget, leaf_rows
from baselines.outputs import ResultsDir, run_command, staged
from baselines.provenance import portable_command, portable_path

#: The arrays of a dataset directory, by file stem.
ARRAYS = ("mass", "leaves", "leaf_step", "episode", "rewards", "offsets", "free")
DATASET_FILE = "dataset.json"
#: What a dataset's record says it is.
DATASET_KIND = "tracking-env leaf values"


def _command(argv: Sequence[str]) -> list[str]:
    """The command line an output records."""
    return ["python", "-m", "training.value", *argv]


def record(
    episodes: int,
    seed: int,
    out: Path,
    distribution: str | None = None,
    heldout: str | None = None,
    n_uav: int = 1,
    n_ugv: int = 1,
    horizon: int = 3,
    block_cells: int = 3,
    leaf_value: Path | None = None,
    argv: Sequence[str] = (),
    progress: bool = True,
    overrides: dict[str, Any] | None = None,
    overwrite: bool = False,
    results: ResultsDir | None = None,
) -> dict[str, Any]:
    """Record ``episodes`` episodes of the auction's leaves into ``out`` (see the module).

    Exactly one of ``distribution`` and ``heldout`` is given (a held-out set's members are played
    in turn with seeds ``seed``, ``seed + 1``, …; ``overrides``, nested config fields such as
    ``{"duration_s": 40}``, change them). ``leaf_value``: a leaf-value model folder that the
    recorded auction plans with.

    Returns:
        The dataset record (also ``out/dataset.json``).
    """
    from baselines.policies import AuctionPlanner
    from tracking_env.distributions import distribution as get_distribution
    from tracking_env.distributions import heldout_configs
    from tracking_env.env import UrbanTrackingEnv
    from training.distributions import DistributionEnv
    from training.leaf_policy import load_leaf_value

    if (distribution is None) == (heldout is None):
        raise ValueError("give exactly one of --distribution and --heldout")
    if episodes < 1:
        raise ValueError(f"episodes={episodes} must be at least 1")
    model = None if leaf_value is None else load_leaf_value(leaf_value)
    features = LeafFeatures(block_cells=block_cells)
    if distribution is not None:
        source = DistributionEnv(get_distribution(distribution), n_uav, n_ugv)
    else:
        members = heldout_configs(heldout or "", {"n_uav": n_uav, "n_ugv": n_ugv, **(overrides or {})})
    columns: dict[str, list[np.ndarray]] = {name: [] for name in ARRAYS if name != "offsets"}
    offsets = [0]
    map_seeds: list[int] = []
    grid_shape: tuple[int, ...] | None = None
    cell_size_m = 0.0
    start = time.perf_counter()
    with staged(out, overwrite, _command(argv), results) as staging:
        for episode in range(episodes):
            if distribution is not None:
                observations, _ = source.reset(seed=seed if episode == 0 else None)
                env, map_seeds = source.env, [*map_seeds, source.map_seed]
            else:
                env = UrbanTrackingEnv(config=members[episode % len(members)])
                observations, _ = env.reset(seed=seed + episode)
            if grid_shape not in (None, env.world.city.grid.shape):
                raise ValueError("every episode of a dataset must have the same grid")
            grid_shape, cell_size_m = env.world.city.grid.shape, env.world.city.grid.cell_size_m
            planner = AuctionPlanner(env, horizon=horizon, leaf_value=model)
            featurizer = Featurizer.build(features, env.world.city.grid, env.world.city.free)
            rewards = _record_episode(env, observations, planner, featurizer, episode, columns)
            offsets.append(offsets[-1] + len(rewards))
            columns["rewards"].append(np.asarray(rewards, dtype=np.float32))
            columns["free"].append(env.world.city.free.copy())
            if progress:
                print(
                    f"episode {episode + 1}/{episodes}: {len(rewards)} steps, "
                    f"{time.perf_counter() - start:.0f} s",
                    file=sys.stderr,
                )
        np.save(staging / "mass.npy", np.stack(columns["mass"]).astype(np.float32), allow_pickle=False)
        np.save(staging / "leaves.npy", np.stack(columns["leaves"]).astype(np.float32), allow_pickle=False)
        np.save(staging / "leaf_step.npy", np.array(columns["leaf_step"], dtype=np.int32), allow_pickle=False)
        np.save(staging / "episode.npy", np.array(columns["episode"], dtype=np.int32), allow_pickle=False)
        np.save(staging / "rewards.npy", np.concatenate(columns["rewards"]), allow_pickle=False)
        np.save(staging / "offsets.npy", np.array(offsets, dtype=np.int64), allow_pickle=False)
        np.save(staging / "free.npy", np.stack(columns["free"]), allow_pickle=False)
        info = {
            "kind": DATASET_KIND,
            "command": shlex.join(portable_command(_command(argv))),
            "planner": "auction" if leaf_value is None else f"auction+value:{portable_path(leaf_value)}",
            "horizon": horizon,
            "block_cells": block_cells,
            "grid": list(grid_shape or ()),
            "cell_size_m": cell_size_m,
            "seed": seed,
            "distribution": distribution,
            "heldout": heldout,
            "team": {"n_uav": n_uav, "n_ugv": n_ugv},
            "samples": len(columns["leaf_step"]),
            "episodes": episodes,
            "map_seeds": map_seeds,
            "seconds": time.perf_counter() - start,
        }
        (staging / DATASET_FILE).write_text(json.dumps(info, indent=2))
    return info


def _record_episode(
    env: Any,
    observations: dict[str, Any],
    planner: Any,
    featurizer: Featurizer,
    episode: int,
    columns: dict[str, list],
) -> list[float]:
    """Play one episode from its first ``observations`` with ``planner`` and append its leaves
    to ``columns``; its rewards."""
    model, n = planner.model, planner.horizon
    agents = list(env.possible_agents)
    pending: deque[tuple[int, np.ndarray, dict, list[str], tuple[str, ...]]] = deque()
    executed: list[dict[str, int]] = []
    rewards: list[float] = []
    while env.agents:
        knowledge = env.team_knowledge()
        weights = model.predicted_beliefs(knowledge)
        trees = model.trees(knowledge)
        actions = planner.act(observations)
        pending.append((knowledge.step, weights, trees, [r.winner for r in planner.rounds], knowledge.kinds))
        observations, step_rewards, _, _, _ = env.step(actions)
        executed.append({agent: int(actions[agent]) for agent in agents})
        rewards.append(float(step_rewards[agents[0]]))
        if len(executed) - pending[0][0] >= n:
            _finish_decision(pending.popleft(), executed, agents, model, featurizer, episode, columns)
    return rewards


def _finish_decision(
    decision: tuple[int, np.ndarray, dict, list[str], tuple[str, ...]],
    executed: list[dict[str, int]],
    agents: list[str],
    model: Any,
    featurizer: Featurizer,
    episode: int,
    columns: dict[str, list],
) -> None:
    """Store the leaf that the actions executed from a decision's step reach in its tree: per
    vehicle in assignment order, the coarse residual mass of its round and its leaf row."""
    step, weights, trees, order, kinds = decision
    n = model.horizon
    weights = weights.copy()
    masses, rows = [], []
    for agent in order:
        kind = kinds[agents.index(agent)]
        tree = trees[agent]
        leaf = tree.leaf_of(tuple(executed[step + j][agent] for j in range(n)))
        masses.append(featurizer.coarse(weights[n]))
        rows.append(leaf_rows(kind, tree.states[n][leaf : leaf + 1])[0])
        model.discount(kind, tree, leaf, weights)
    columns["mass"].append(np.stack(masses))
    columns["leaves"].append(np.stack(rows))
    columns["leaf_step"].append(step + n)
    columns["episode"].append(episode)


# ---------------------------------------------------------------------------------------- data


def load_dataset(directory: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and the record of a dataset of :func:`record` (no pickles are read).

    Raises:
        FileNotFoundError: no dataset there; ValueError: arrays that do not fit together.
    """
    directory = Path(directory)
    info_path = directory / DATASET_FILE
    if not info_path.is_file():
        raise FileNotFoundError(f"no {DATASET_FILE} in {directory}: not a dataset of training.value record")
    info = json.loads(info_path.read_text(encoding="utf-8"))
    if not isinstance(info, dict) or info.get("kind") != DATASET_KIND:
        raise ValueError(f"{info_path}: not a leaf-value dataset (its 'kind' is not {DATASET_KIND!r})")
    arrays = {name: np.load(directory / f"{name}.npy", allow_pickle=False) for name in ARRAYS}
    n_samples, n_episodes = len(arrays["leaf_step"]), len(arrays["free"])
    consistent = (
        len(arrays["mass"]) == len(arrays["leaves"]) == len(arrays["episode"]) == n_samples
        and arrays["mass"].shape[1] == arrays["leaves"].shape[1]
        and len(arrays["offsets"]) == n_episodes + 1
        and arrays["offsets"][-1] == len(arrays["rewards"])
        and (n_samples == 0 or 0 <= arrays["episode"].min() <= arrays["episode"].max() < n_episodes)
    )
    if not consistent:
        raise ValueError(
            f"{directory}: the arrays do not fit together (shapes {[a.shape for a in arrays.values()]})"
        )
    return arrays, info


def targets(arrays: dict[str, np.ndarray], target: ValueTarget) -> np.ndarray:
    """(S,) float64 every sample's Σ_{s=1..H} gamma^(s-1) r, the rewards of the H steps after its
    leaf (``rewards[leaf_step + s - 1]`` of its episode), cut at the episode's end."""
    weights = target.gamma ** np.arange(target.steps)
    out = np.empty(len(arrays["leaf_step"]))
    rewards, offsets = arrays["rewards"].astype(np.float64), arrays["offsets"]
    for i, (episode, step) in enumerate(zip(arrays["episode"], arrays["leaf_step"], strict=True)):
        lo, hi = offsets[episode] + step, offsets[episode + 1]
        window = rewards[lo : min(hi, lo + target.steps)]
        out[i] = float(window @ weights[: len(window)])
    return out


@dataclass(frozen=True)
class Design:
    """The features of a dataset's vehicles, flat: row m is vehicle ``slot[m]`` of sample
    ``sample[m]``; ``features`` (M, F) float32."""

    features: np.ndarray
    sample: np.ndarray
    slot: np.ndarray


def design(
    arrays: dict[str, np.ndarray], info: dict[str, Any], features: LeafFeatures, target: ValueTarget
) -> Design:
    """Every vehicle's features of every sample (each on its round's residual mass, with the
    teammates assigned before it), one featurizer per episode's map.

    Raises:
        ValueError: the dataset's blocks are not the features' (``block_cells``).
    """
    from tracking_env.grid import Grid

    if info["block_cells"] != features.block_cells:
        raise ValueError(
            f"the dataset was recorded with blocks of {info['block_cells']} cells, the features use {features.block_cells}"
        )
    rows, cols = info["grid"]
    grid = Grid(rows, cols, float(info["cell_size_m"]))
    n_vehicles = arrays["mass"].shape[1]
    out = np.empty((len(arrays["leaf_step"]) * n_vehicles, features.size), dtype=np.float32)
    featurizers: dict[int, Featurizer] = {}
    offsets = arrays["offsets"]
    for s, (episode, step) in enumerate(zip(arrays["episode"], arrays["leaf_step"], strict=True)):
        episode = int(episode)
        if episode not in featurizers:
            featurizers = {episode: Featurizer.build(features, grid, arrays["free"][episode])}
        featurizer = featurizers[episode]
        left = int(offsets[episode + 1] - offsets[episode]) - int(step)
        steps_left = min(max(left, 0), target.steps) / target.steps
        leaves = arrays["leaves"][s].astype(np.float64)
        for k in range(n_vehicles):
            out[s * n_vehicles + k] = featurizer.features(
                arrays["mass"][s, k].astype(np.float64), steps_left, leaves[k : k + 1], leaves[:k, :2]
            )[0]
    sample = np.repeat(np.arange(len(arrays["leaf_step"])), n_vehicles)
    return Design(out, sample, np.tile(np.arange(n_vehicles), len(arrays["leaf_step"])))


def split_episodes(episode: np.ndarray, val_fraction: float, rng: np.random.Generator) -> np.ndarray:
    """(S,) bool: the samples of a random ``val_fraction`` of the episodes (validation)."""
    ids = np.unique(episode)
    n_val = round(val_fraction * len(ids))
    held = rng.choice(ids, size=n_val, replace=False) if n_val else np.array([], dtype=ids.dtype)
    return np.isin(episode, held)


def fit_quality(predicted: np.ndarray, observed: np.ndarray) -> dict[str, float]:
    """R², mean squared error and mean error (predicted - observed) of team values."""
    residual = predicted - observed
    variance = float(np.var(observed))
    mse = float(np.mean(residual**2))
    return {
        "r2": 1.0 - mse / variance if variance > 0 else float("nan"),
        "mse": mse,
        "bias": float(np.mean(residual)),
        "mean_target": float(np.mean(observed)),
    }


# ----------------------------------------------------------------------------------------- fit


@dataclass(frozen=True)
class Joined:
    """Several datasets' designs and targets end to end: ``rows[s]:rows[s + 1]`` are sample s's
    vehicles in ``features``; ``episode`` numbers every dataset's episodes apart."""

    features: np.ndarray
    rows: np.ndarray
    targets: np.ndarray
    episode: np.ndarray


def join(
    directories: Sequence[Path], features: LeafFeatures, target: ValueTarget
) -> tuple[Joined, list[dict]]:
    """The design and targets of every dataset in ``directories``, joined, with their records."""
    parts, infos, counts, episode_base = [], [], [], 0
    for directory in directories:
        arrays, info = load_dataset(directory)
        made = design(arrays, info, features, target)
        parts.append(
            (made.features, targets(arrays, target), arrays["episode"].astype(np.int64) + episode_base)
        )
        counts.append(np.full(len(arrays["leaf_step"]), arrays["mass"].shape[1]))
        episode_base += len(arrays["free"])
        infos.append(info)
    rows = np.concatenate([[0], np.cumsum(np.concatenate(counts))]).astype(np.int64)
    joined = Joined(
        np.concatenate([p[0] for p in parts]),
        rows,
        np.concatenate([p[1] for p in parts]),
        np.concatenate([p[2] for p in parts]),
    )
    return joined, infos


def _rows_of(joined: Joined, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The feature rows of ``samples`` and, per row, its position in ``samples``."""
    starts, counts = joined.rows[samples], joined.rows[samples + 1] - joined.rows[samples]
    owner = np.repeat(np.arange(len(samples)), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(starts, counts) + np.arange(len(owner)) - first, owner


def team_values(
    predict: Callable[[np.ndarray], np.ndarray], joined: Joined, samples: np.ndarray, chunk: int = 8192
) -> np.ndarray:
    """(len(samples),) float64 each sample's team value, the sum of ``predict`` over its vehicles'
    feature rows."""
    out = np.zeros(len(samples))
    for lo in range(0, len(samples), chunk):
        part = samples[lo : lo + chunk]
        rows, owner = _rows_of(joined, part)
        np.add.at(out[lo : lo + chunk], owner, predict(joined.features[rows]))
    return out


def _forward(net: Any) -> Callable[[np.ndarray], np.ndarray]:
    """The values of a network being fitted (its current weights), without gradients."""
    import torch

    def predict(features: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.from_numpy(features)).double().numpy()

    return predict


def fit(
    data: Sequence[Path],
    out: Path,
    target: ValueTarget,
    features: LeafFeatures | None = None,
    hidden: tuple[int, ...] = (32, 32),
    epochs: int = 30,
    batch_size: int = 512,
    learning_rate: float = 1e-3,
    val_fraction: float = 0.1,
    seed: int = 0,
    threads: int = 1,
    init_from: Path | None = None,
    argv: Sequence[str] = (),
    progress: bool = True,
    leaf_weight: float = 1.0,
    overwrite: bool = False,
    results: ResultsDir | None = None,
) -> dict[str, Any]:
    """Fit a leaf value to recorded datasets (see the module) and save it in ``out``, with
    ``leaf_weight`` the factor a planner gives its term by default.

    ``init_from``: a leaf-value folder whose settings and weights the fit starts from (its
    features' normalization kept); ``features`` and ``hidden`` are then taken from it.

    Returns:
        The training record (also in ``out/value.json``).
    """
    from training.extra import library_versions, require_training_extra

    require_training_extra("fitting a leaf value")
    import torch

    from training.value_model import LeafValue, ValueSettings

    started_from = None
    if init_from is not None:
        model = LeafValue.load(init_from, num_threads=threads)
        model = LeafValue(
            ValueSettings(model.settings.features, target, model.settings.hidden), model.net, leaf_weight
        )
        started_from = {"directory": portable_path(init_from), "sha256": _weights_sha(init_from)}
    else:
        model = LeafValue(
            ValueSettings(features or LeafFeatures(), target, tuple(hidden)), weight=leaf_weight
        )
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    directories = [Path(d) for d in data]
    start = time.perf_counter()
    joined, infos = join(directories, model.settings.features, target)
    prepared = time.perf_counter() - start
    held = split_episodes(joined.episode, val_fraction, rng)
    train_idx, val_idx = np.flatnonzero(~held), np.flatnonzero(held)
    if init_from is None:
        rows, _ = _rows_of(joined, train_idx)
        model.net.set_normalization(joined.features[rows])
    optimizer = torch.optim.Adam(model.net.parameters(), lr=learning_rate)
    y = torch.from_numpy(joined.targets)
    history = []
    with staged(out, overwrite, _command(argv), results) as staging:
        for epoch in range(1, epochs + 1):
            model.net.train()
            order = rng.permutation(train_idx)
            losses = []
            for lo in range(0, len(order), batch_size):
                batch = order[lo : lo + batch_size]
                rows, owner = _rows_of(joined, batch)
                values = model.net(torch.from_numpy(joined.features[rows])).double()
                team = torch.zeros(len(batch), dtype=torch.float64).index_add_(
                    0, torch.from_numpy(owner), values
                )
                loss = torch.mean((team - y[batch]) ** 2)
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                losses.append(float(loss.detach()))
            model.net.eval()
            row: dict[str, Any] = {
                "epoch": epoch,
                "seconds": round(time.perf_counter() - start, 2),
                "loss": float(np.mean(losses)),
            }
            for split, index in (("train", train_idx), ("val", val_idx)):
                predicted = team_values(_forward(model.net), joined, index) if len(index) else None
                quality = fit_quality(predicted, joined.targets[index]) if predicted is not None else {}
                row.update({f"{split}_{k}": v for k, v in quality.items() if k in ("r2", "mse", "bias")})
            history.append(row)
            if progress:
                print(" ".join(f"{k} {v:.4g}" for k, v in row.items()), file=sys.stderr)
        training = {
            "command": shlex.join(portable_command(_command(argv))),
            "method": "regression of the team's detection reward after the leaves of recorded rollouts",
            "seed": seed,
            "data": [
                {
                    "path": portable_path(d),
                    **{
                        k: info[k]
                        for k in ("planner", "distribution", "heldout", "team", "seed", "episodes", "samples")
                    },
                }
                for d, info in zip(directories, infos, strict=True)
            ],
            "init_from": started_from,
            "settings": {
                "epochs": epochs,
                "batch_size": batch_size,
                "learning_rate": learning_rate,
                "val_fraction": val_fraction,
                "threads": threads,
                "train_samples": len(train_idx),
                "val_samples": len(val_idx),
            },
            "parameters": sum(p.numel() for p in model.net.parameters() if p.requires_grad),
            "history": history,
            "seconds": {"features": round(prepared, 1), "total": round(time.perf_counter() - start, 1)},
            "versions": library_versions(),
        }
        model.save(staging, training)
        header = list(history[0])
        lines = [",".join(header)] + [",".join(str(row.get(h, "")) for h in header) for row in history]
        (staging / "history.csv").write_text("\n".join(lines) + "\n")
        learning_curve(history, staging / "learning_curve.png")
    return training


def _weights_sha(directory: Path) -> str:
    from training.value_model import SETTINGS_FILE

    return json.loads((Path(directory) / SETTINGS_FILE).read_text(encoding="utf-8"))["weights"]["sha256"]


def learning_curve(history: Sequence[dict[str, Any]], path: Path) -> None:
    """The fit's mean squared error and R² per epoch, training and validation, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [row["epoch"] for row in history]
    figure, (left, right) = plt.subplots(1, 2, figsize=(9, 3.4))
    for split in ("train", "val"):
        if f"{split}_mse" in history[0]:
            left.plot(epochs, [row[f"{split}_mse"] for row in history], label=split)
            right.plot(epochs, [row[f"{split}_r2"] for row in history], label=split)
    left.set(xlabel="epoch", ylabel="MSE of the team value", title="fit")
    right.set(xlabel="epoch", ylabel="R²", title="explained variance")
    for axis in (left, right):
        axis.grid(alpha=0.3)
        axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


# --------------------------------------------------------------------------------------- check


def check(model_dir: Path, data: Sequence[Path], bins: int = 10) -> dict[str, Any]:
    """What a leaf value predicts against the targets of recorded datasets: R², mean squared
    error, mean error, and per decile of the prediction the mean prediction and mean target."""
    from training.value_model import LeafValue

    model = LeafValue.load(model_dir)
    joined, infos = join([Path(d) for d in data], model.settings.features, model.settings.target)
    samples = np.arange(len(joined.targets))
    predicted = team_values(model.predict, joined, samples)
    edges = np.quantile(predicted, np.linspace(0, 1, bins + 1))
    which = np.clip(np.searchsorted(edges, predicted, side="right") - 1, 0, bins - 1)
    deciles = [
        {
            "predicted": float(predicted[which == b].mean()),
            "observed": float(joined.targets[which == b].mean()),
            "samples": int((which == b).sum()),
        }
        for b in range(bins)
        if (which == b).any()
    ]
    return {
        "model": portable_path(model_dir),
        "data": [portable_path(d) for d in data],
        "target": {"steps": model.settings.target.steps, "gamma": model.settings.target.gamma},
        "samples": len(samples),
        **fit_quality(predicted, joined.targets),
        "bins": deciles,
        "datasets": [{k: i[k] for k in ("planner", "distribution", "heldout", "team")} for i in infos],
    }


# ----------------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    """The CLI's parser: the ``record``, ``fit`` and ``check`` commands."""
    parser = argparse.ArgumentParser(prog="python -m training.value", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    rec = commands.add_parser("record", help="record the auction's leaves and the rewards that followed")
    source = rec.add_mutually_exclusive_group(required=True)
    source.add_argument("--distribution", help="a training distribution, e.g. train:mixed")
    source.add_argument("--heldout", help="a held-out set, e.g. heldout:cities (for measurements)")
    rec.add_argument("--episodes", type=int, required=True, help="episodes to record, >= 1")
    rec.add_argument("--seed", type=int, default=0, help="seed, >= 0 (default: %(default)s)")
    rec.add_argument("--n-uav", type=int, default=1, help="UAVs, 1-8 (default: %(default)s)")
    rec.add_argument("--n-ugv", type=int, default=1, help="UGVs, 1-8 (default: %(default)s)")
    rec.add_argument("--horizon", type=int, default=3, help="the tree's depth n, 1-6 (default: %(default)s)")
    rec.add_argument(
        "--block-cells",
        type=int,
        default=3,
        help="side of the mass blocks, 1-16 cells (default: %(default)s)",
    )
    rec.add_argument("--leaf-value", type=Path, help="a leaf-value folder the recorded auction plans with")
    rec.add_argument("--out", type=Path, required=True, help="a new or empty directory, or a dataset of ours")
    rec.add_argument("--overwrite", action="store_true", help="move whatever else is at --out aside")
    rec.add_argument("--quiet", action="store_true", help="no per-episode lines")
    fit_parser = commands.add_parser("fit", help="fit a leaf value to recorded datasets")
    fit_parser.add_argument(
        "--data", type=Path, nargs="+", required=True, help="dataset directories (joined)"
    )
    fit_parser.add_argument(
        "--steps",
        type=int,
        default=30,
        help="H, the steps after the leaf the value sums, 1-1000 (default: %(default)s)",
    )
    fit_parser.add_argument(
        "--gamma",
        type=float,
        default=1.0,
        help="discount per step, in (0, 1] (default: %(default)s, undiscounted)",
    )
    fit_parser.add_argument(
        "--hidden", type=int, nargs="+", default=[32, 32], help="hidden widths (default: %(default)s)"
    )
    fit_parser.add_argument(
        "--epochs", type=int, default=30, help="passes over the data, >= 1 (default: %(default)s)"
    )
    fit_parser.add_argument(
        "--batch-size", type=int, default=512, help="samples per step, >= 1 (default: %(default)s)"
    )
    fit_parser.add_argument(
        "--learning-rate", type=float, default=1e-3, help="Adam's, > 0 (default: %(default)s)"
    )
    fit_parser.add_argument(
        "--val-fraction", type=float, default=0.1, help="episodes held out, in [0, 1) (default: %(default)s)"
    )
    fit_parser.add_argument("--init-from", type=Path, help="a leaf-value folder the fit starts from")
    fit_parser.add_argument(
        "--leaf-weight",
        type=float,
        default=1.0,
        help="the factor of the leaf term in the tree's score that planners use by default, "
        "finite >= 0 (default: %(default)s)",
    )
    fit_parser.add_argument("--seed", type=int, default=0, help="seed, >= 0 (default: %(default)s)")
    fit_parser.add_argument(
        "--threads", type=int, default=1, help="torch threads, >= 1 (default: %(default)s)"
    )
    fit_parser.add_argument(
        "--out", type=Path, required=True, help="a new or empty directory, or a model folder of ours"
    )
    fit_parser.add_argument("--overwrite", action="store_true", help="move whatever else is at --out aside")
    fit_parser.add_argument("--quiet", action="store_true", help="no per-epoch lines")
    cmp = commands.add_parser("compare", help="policies on the same episodes, with their decision times")
    where = cmp.add_mutually_exclusive_group(required=True)
    where.add_argument("--distribution", help="a training distribution's draws (validation episodes)")
    where.add_argument("--scenario", help="a scenario or a held-out set")
    cmp.add_argument(
        "--policy", nargs="+", required=True, help="policy specs, optionally SPEC@H for horizon H"
    )
    cmp.add_argument("--episodes", type=int, default=20, help="episodes, >= 1 (default: %(default)s)")
    cmp.add_argument("--seed", type=int, default=0, help="seed, >= 0 (default: %(default)s)")
    cmp.add_argument("--n-uav", type=int, default=1, help="UAVs, 1-8 (default: %(default)s)")
    cmp.add_argument("--n-ugv", type=int, default=1, help="UGVs, 1-8 (default: %(default)s)")
    cmp.add_argument("--out", type=Path, help="write the per-episode rows as CSV to this file")
    chk = commands.add_parser("check", help="a leaf value's predictions against a dataset's targets")
    chk.add_argument("--model", type=Path, required=True, help="a leaf-value folder")
    chk.add_argument("--data", type=Path, nargs="+", required=True, help="dataset directories")
    chk.add_argument("--out", type=Path, help="write the figures as JSON to this file")
    return parser


def _check_args(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` naming the first option out of range."""
    if args.command == "record":
        bounds = {
            "episodes": (1, 10**7),
            "seed": (0, 2**63),
            "n_uav": (1, 8),
            "n_ugv": (1, 8),
            "horizon": (1, 6),
            "block_cells": (1, 16),
        }
    elif args.command == "fit":
        bounds = {
            "steps": (1, 1000),
            "epochs": (1, 10**6),
            "batch_size": (1, 10**7),
            "seed": (0, 2**63),
            "threads": (1, 256),
        }
        if not 0.0 < args.gamma <= 1.0:
            raise ValueError(f"--gamma={args.gamma} must be in (0, 1]")
        if not 0.0 < args.learning_rate < math.inf:
            raise ValueError(f"--learning-rate={args.learning_rate} must be a finite number > 0")
        if not 0.0 <= args.leaf_weight < math.inf:
            raise ValueError(f"--leaf-weight={args.leaf_weight} must be a finite number >= 0")
        if not 0.0 <= args.val_fraction < 1.0:
            raise ValueError(f"--val-fraction={args.val_fraction} must be in [0, 1)")
    elif args.command == "compare":
        bounds = {"episodes": (1, 10**6), "seed": (0, 2**63), "n_uav": (1, 8), "n_ugv": (1, 8)}
    else:
        return
    for name, (low, high) in bounds.items():
        value = getattr(args, name)
        if not low <= value <= high:
            raise ValueError(f"--{name.replace('_', '-')}={value} must be in [{low}, {high}]")
    if args.command == "record":
        from tracking_env.distributions import DISTRIBUTIONS, HELDOUT

        if args.distribution is not None and args.distribution not in DISTRIBUTIONS:
            raise ValueError(f"--distribution {args.distribution!r}: expected one of {sorted(DISTRIBUTIONS)}")
        if args.heldout is not None and args.heldout not in HELDOUT:
            raise ValueError(f"--heldout {args.heldout!r}: expected one of {sorted(HELDOUT)}")


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI. Exit codes: 0; 2 on a bad option or a refused ``--out``; 1 when the disk filled or
    the output could not be swapped in; 130 on Ctrl-C and 143 on SIGTERM (one line each)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _check_args(args)
    except ValueError as err:
        parser.error(str(err))
    if args.command in ("record", "fit"):

        def work(results: ResultsDir) -> list[str]:
            try:
                return [(_record if args.command == "record" else _fit)(args, argv, results)]
            except (ValueError, FileNotFoundError) as err:  # a model or dataset that does not fit
                parser.error(str(err))

        what = "dataset" if args.command == "record" else "model"
        return run_command(parser, args.out, args.overwrite, _command(argv), work, what)
    if args.command == "compare":
        from training.value_compare import compare, table, write_rows

        rows, cpu, wall = compare(
            args.policy, args.distribution, args.scenario, args.episodes, args.seed, args.n_uav, args.n_ugv
        )
        print(table(rows, args.policy, cpu, wall))
        if args.out is not None:
            write_rows(rows, args.out)
    else:
        figures = check(args.model, args.data)
        print(json.dumps({k: v for k, v in figures.items() if k != "bins"}, indent=2))
        for b in figures["bins"]:
            print(f"predicted {b['predicted']:7.3f}  observed {b['observed']:7.3f}  ({b['samples']} samples)")
        if args.out is not None:
            args.out.write_text(json.dumps(figures, indent=2))
    return 0


def _record(args: argparse.Namespace, argv: Sequence[str], results: ResultsDir) -> str:
    """``record`` as the command line says, into ``results``; the line to print."""
    info = record(
        args.episodes,
        args.seed,
        args.out,
        args.distribution,
        args.heldout,
        args.n_uav,
        args.n_ugv,
        args.horizon,
        args.block_cells,
        args.leaf_value,
        argv,
        not args.quiet,
        results=results,
    )
    return f"recorded {info['samples']:,} leaves ({info['episodes']} episodes) in {info['seconds']:.0f} s into {args.out}/"


def _fit(args: argparse.Namespace, argv: Sequence[str], results: ResultsDir) -> str:
    """``fit`` as the command line says, into ``results``; the line to print."""
    done = fit(
        args.data,
        args.out,
        ValueTarget(args.steps, args.gamma),
        LeafFeatures(),
        tuple(args.hidden),
        args.epochs,
        args.batch_size,
        args.learning_rate,
        args.val_fraction,
        args.seed,
        args.threads,
        args.init_from,
        argv,
        not args.quiet,
        args.leaf_weight,
        results=results,
    )
    last = done["history"][-1]
    return (
        f"fitted in {done['seconds']['total']:.0f} s: R² train {last['train_r2']:.3f}, validation "
        f"{last.get('val_r2', float('nan')):.3f}; model in {args.out}/"
    )


if __name__ == "__main__":
    raise SystemExit(main())
