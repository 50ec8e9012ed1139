"""Train one shared policy for every vehicle of the tracking env with PPO or MaskablePPO.

Usage::

    python -m training.train --algo maskable_ppo --scenario fig9 --set duration_s=300 \\
        --timesteps 500000 --n-envs 8 --seed 0 --out runs/mppo_fig9

``--n-envs K`` env copies run side by side, each agent of each copy is one SB3 env slot
(:class:`training.vec_env.MultiAgentVecEnv`: K x n_agents slots, one network for all). With
several ``--scenario`` names the copies take them in turn (copy k runs scenario k mod S); all
of them must give the same observation and action spaces. ``--set PATH=VALUE`` overrides any
config field of every scenario (``duration_s=300``, ``n_uav=2``, ``target.motion=evasive``; the
value is read as JSON when it parses). ``--timesteps`` counts env-agent steps (slot steps): one
env step of a 2-vehicle team is 2 timesteps.

The network is SB3's ``MultiInputPolicy`` with :class:`training.features.TrackingExtractor`
(agent-centred map views through a small CNN, plus the vector through an MLP) and two 64-unit
layers for the policy and the value heads.

Every ``--eval-every`` timesteps (and at the start and the end) the current policy plays
``--eval-episodes`` fresh episodes of the first scenario (seeds ``--eval-seed``, ``+1``, …, the
same every time) through ``baselines.evaluate.run_episode``; the paper's metrics
(``baselines.metrics.episode_metrics``: first detection, ρ, observed %, mean joint P_D) go to
TensorBoard (``eval/…``) and to ``eval.csv``.

Outputs in ``--out``: ``model.zip`` (the final model), ``run.json`` (command line, seed, every
scenario's config, hyperparameters, library versions, timing), ``eval.csv``, ``returns.csv`` (the
training episodes' team returns), ``learning_curve.png``, ``tb/`` (TensorBoard) and
``checkpoints/``.

Threads: torch uses ``--threads`` intra-op threads (default 1). On a 2-core machine one thread
for the network leaves the other core to the envs (``--subprocess`` steps each copy in its own
process); the batched convolutions gain little from a second thread here.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import os
import platform
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn
from tqdm import tqdm

from baselines.evaluate import parse_overrides, run_episode, scenario_config
from baselines.metrics import episode_metrics
from tracking_env.config import SCENARIOS, Config, ConfigError
from tracking_env.env import UrbanTrackingEnv
from training.features import TrackingExtractor
from training.policy import ALGORITHMS, LearnedPolicy
from training.vec_env import MultiAgentVecEnv

#: Columns of ``eval.csv``.
EVAL_FIELDS = (
    "timesteps",
    "wall_s",
    "episodes",
    "detected_fraction",
    "first_detection_s",
    "rho_percent",
    "rho_after_detection_percent",
    "observed_percent",
    "mean_joint_pd",
)


@dataclass(frozen=True)
class Hyperparameters:
    """PPO settings (SB3 names); ``n_steps`` is per slot, ``batch_size`` in slot steps."""

    n_steps: int = 128
    batch_size: int = 256
    n_epochs: int = 4
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5


def build_configs(scenarios: Sequence[str], overrides: dict[str, Any]) -> list[Config]:
    """One validated config per scenario name, with the overrides applied to each."""
    configs = []
    for name in scenarios:
        if name not in SCENARIOS:
            raise ValueError(f"unknown scenario {name!r}: expected one of {sorted(SCENARIOS)}")
        configs.append(scenario_config(name, overrides))
    return configs


def make_vec_env(
    configs: Sequence[Config], n_copies: int, subprocess: bool = False, start_method: str | None = None
) -> MultiAgentVecEnv:
    """``n_copies`` env copies, copy k built from ``configs[k % len(configs)]``."""
    factories = [
        functools.partial(UrbanTrackingEnv, config=configs[k % len(configs)]) for k in range(n_copies)
    ]
    return MultiAgentVecEnv(factories, subprocess=subprocess, start_method=start_method)


def make_model(
    algo: str, env: Any, seed: int, hyper: Hyperparameters, tensorboard_dir: Path | None = None
) -> BaseAlgorithm:
    """A fresh PPO / MaskablePPO with the tracking feature extractor (CPU)."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo={algo!r} is not known: expected one of {sorted(ALGORITHMS)}")
    policy_kwargs = {
        "features_extractor_class": TrackingExtractor,
        "net_arch": {"pi": [64, 64], "vf": [64, 64]},
    }
    return ALGORITHMS[algo](
        "MultiInputPolicy",
        env,
        policy_kwargs=policy_kwargs,
        tensorboard_log=None if tensorboard_dir is None else str(tensorboard_dir),
        seed=seed,
        device="cpu",
        verbose=0,
        **vars(hyper),
    )


class StepTimer(VecEnvWrapper):
    """Accumulates the wall time spent stepping and resetting the wrapped vector env (s)."""

    def __init__(self, venv: Any) -> None:
        super().__init__(venv)
        self.seconds = 0.0
        self.steps = 0
        self._start = 0.0

    def reset(self) -> VecEnvObs:
        start = time.perf_counter()
        obs = self.venv.reset()
        self.seconds += time.perf_counter() - start
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._start = time.perf_counter()
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        result = self.venv.step_wait()
        self.seconds += time.perf_counter() - self._start
        self.steps += self.num_envs
        return result


@dataclass
class Timing:
    """Where the training wall time went (s)."""

    rollout_s: float = 0.0
    train_s: float = 0.0
    eval_s: float = 0.0
    eval_in_rollout_s: float = 0.0
    total_s: float = 0.0
    env_s: float = 0.0
    timesteps: int = 0

    def summary(self) -> dict[str, float]:
        """Totals, the policy-forward share of the rollouts, and steps per second."""
        collection_s = self.rollout_s - self.eval_in_rollout_s
        return {
            "total_s": self.total_s,
            "rollout_collection_s": collection_s,
            "env_step_s": self.env_s,
            "policy_forward_and_buffer_s": max(0.0, collection_s - self.env_s),
            "train_update_s": self.train_s,
            "eval_s": self.eval_s,
            "timesteps": self.timesteps,
            "steps_per_s": self.timesteps / self.total_s if self.total_s else math.nan,
            "env_only_steps_per_s": self.timesteps / self.env_s if self.env_s else math.nan,
        }


class TimingCallback(BaseCallback):
    """Splits the wall time into rollout collection and the gradient updates (``train()``)."""

    def __init__(self, timing: Timing, timer: StepTimer) -> None:
        super().__init__()
        self.timing = timing
        self.timer = timer
        self._rollout_end: float | None = None
        self._start = 0.0
        self._rollout_start = 0.0

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()

    def _on_rollout_start(self) -> None:
        now = time.perf_counter()
        if self._rollout_end is not None:
            self.timing.train_s += now - self._rollout_end
        self._rollout_start = now

    def _on_rollout_end(self) -> None:
        self._rollout_end = time.perf_counter()
        self.timing.rollout_s += self._rollout_end - self._rollout_start

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        now = time.perf_counter()
        if self._rollout_end is not None:
            self.timing.train_s += now - self._rollout_end
        self.timing.total_s = now - self._start
        self.timing.env_s = self.timer.seconds
        self.timing.timesteps = self.num_timesteps


class ProgressCallback(BaseCallback):
    """A tqdm bar over the timesteps (SB3's own bar needs ``rich``, which is optional)."""

    def __init__(self, total: int, disable: bool = False) -> None:
        super().__init__()
        self.total = total
        self.disable = disable
        self.bar: tqdm | None = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(
            total=self.total,
            desc="training",
            unit="step",
            unit_scale=True,
            disable=self.disable,
            file=sys.stderr,
            mininterval=1.0 if sys.stderr.isatty() else 30.0,
        )

    def _on_step(self) -> bool:
        assert self.bar is not None
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        assert self.bar is not None
        self.bar.close()


class ReturnRecorder(BaseCallback):
    """Records each finished training episode's team return (one entry per copy, not per agent).

    Needs ``VecMonitor`` infos (``info["episode"]``). ``rows`` holds (timesteps, return, length).
    """

    def __init__(self, n_agents: int) -> None:
        super().__init__()
        self.n_agents = n_agents
        self.rows: list[tuple[int, float, int]] = []

    def _on_step(self) -> bool:
        for slot, info in enumerate(self.locals["infos"]):
            episode = info.get("episode")
            if episode is not None and slot % self.n_agents == 0:
                self.rows.append((self.num_timesteps, float(episode["r"]), int(episode["l"])))
        return True


class EvalMetricsCallback(BaseCallback):
    """Plays the current policy on fixed-seed episodes and logs the paper's metrics.

    Args:
        config: the env config of the evaluation episodes.
        every: timesteps between evaluations (also one at the start and one at the end).
        episodes: episodes per evaluation (seeds ``seed`` … ``seed + episodes - 1``).
        seed: seed of the first evaluation episode.
        csv_path: ``eval.csv`` to write (rewritten after every evaluation).
        timing: receives the evaluation wall time.
    """

    def __init__(
        self, config: Config, every: int, episodes: int, seed: int, csv_path: Path, timing: Timing
    ) -> None:
        super().__init__()
        self.config = config
        self.every = every
        self.episodes = episodes
        self.seed = seed
        self.csv_path = csv_path
        self.timing = timing
        self.rows: list[dict[str, float]] = []
        self._env: UrbanTrackingEnv | None = None
        self._next = 0
        self._start = 0.0

    def _on_training_start(self) -> None:
        self._env = UrbanTrackingEnv(config=self.config)
        self._start = time.perf_counter()
        self.evaluate()
        self._next = self.num_timesteps + self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self.evaluate(in_rollout=True)
            self._next += self.every * max(1, math.ceil((self.num_timesteps - self._next + 1) / self.every))
        return True

    def _on_training_end(self) -> None:
        if not self.rows or self.rows[-1]["timesteps"] != self.num_timesteps:
            self.evaluate()

    def evaluate(self, in_rollout: bool = False) -> dict[str, float]:
        """Run the evaluation episodes now; log and return their mean metrics.

        ``in_rollout``: called from inside rollout collection (its time is then taken out of
        the collection time).
        """
        assert self._env is not None
        start = time.perf_counter()
        policy = LearnedPolicy(self._env, self.model, deterministic=True)
        metrics = [
            episode_metrics(run_episode(self._env, policy, self.seed + k)) for k in range(self.episodes)
        ]
        detections = [m["first_detection_s"] for m in metrics if m["first_detection_s"] is not None]
        rho = float(np.mean([m["rho_percent"] for m in metrics]))
        after = [m["rho_after_detection_percent"] for m in metrics]
        after = [a for a in after if not math.isnan(a)]
        row = {
            "timesteps": self.num_timesteps,
            "wall_s": time.perf_counter() - self._start,
            "episodes": self.episodes,
            "detected_fraction": len(detections) / self.episodes,
            "first_detection_s": float(np.mean(detections)) if detections else math.nan,
            "rho_percent": rho,
            "rho_after_detection_percent": float(np.mean(after)) if after else math.nan,
            "observed_percent": 100.0 - rho,
            "mean_joint_pd": float(np.mean([m["mean_joint_pd"] for m in metrics])),
        }
        self.rows.append(row)
        for key in EVAL_FIELDS[3:]:
            self.logger.record(f"eval/{key}", row[key])
        self.logger.dump(self.num_timesteps)
        write_csv(self.csv_path, EVAL_FIELDS, [[r[k] for k in EVAL_FIELDS] for r in self.rows])
        seconds = time.perf_counter() - start
        self.timing.eval_s += seconds
        if in_rollout:
            self.timing.eval_in_rollout_s += seconds
        return row


def write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """Write a CSV with a header row."""
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)


def plot_learning_curve(
    returns: Sequence[tuple[int, float, int]], evals: Sequence[dict[str, float]], path: Path, title: str = ""
) -> None:
    """Training episode return and evaluation observed % against timesteps, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    if returns:
        steps = np.array([r[0] for r in returns])
        values = np.array([r[1] for r in returns])
        top.plot(steps, values, ".", alpha=0.3, color="tab:blue", label="episode")
        width = max(1, len(values) // 20)
        smooth = np.convolve(values, np.ones(width) / width, mode="valid")
        top.plot(steps[width - 1 :], smooth, color="tab:blue", label=f"mean of {width}")
        top.legend(loc="lower right")
    top.set_ylabel("training episode team return")
    top.set_title(title)
    top.grid(alpha=0.3)
    if evals:
        bottom.plot(
            [e["timesteps"] for e in evals], [e["observed_percent"] for e in evals], "o-", color="tab:green"
        )
    bottom.set_ylabel("eval observed time (%)")
    bottom.set_xlabel("timesteps (env-agent steps)")
    bottom.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def library_versions() -> dict[str, str]:
    """Versions of Python and of the libraries a run depends on."""
    from importlib.metadata import PackageNotFoundError, version

    versions = {"python": platform.python_version()}
    for name in (
        "tracking-env",
        "numpy",
        "torch",
        "stable-baselines3",
        "sb3-contrib",
        "gymnasium",
        "pettingzoo",
    ):
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def train(args: argparse.Namespace, argv: Sequence[str]) -> dict[str, Any]:
    """Run one training as configured by the parsed CLI arguments; returns the run record."""
    torch.set_num_threads(args.threads)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    overrides = parse_overrides(args.overrides)
    configs = build_configs(args.scenario, overrides)
    hyper = Hyperparameters(
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        learning_rate=args.learning_rate,
        gamma=args.gamma,
        ent_coef=args.ent_coef,
    )
    record: dict[str, Any] = {
        "command": "python -m training.train " + shlex.join(argv),
        "algo": args.algo,
        "seed": args.seed,
        "timesteps": args.timesteps,
        "n_copies": args.n_envs,
        "scenarios": list(args.scenario),
        "overrides": overrides,
        "subprocess": args.subprocess,
        "threads": args.threads,
        "hyperparameters": vars(hyper),
        "features_extractor": TrackingExtractor.__name__,
        "eval": {"every": args.eval_every, "episodes": args.eval_episodes, "seed": args.eval_seed},
        "configs": [c.to_dict() for c in configs],
        "versions": library_versions(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "finished": False,
    }
    (out / "run.json").write_text(json.dumps(record, indent=2))
    vec_env = make_vec_env(configs, args.n_envs, args.subprocess, args.start_method)
    timer = StepTimer(vec_env)
    env = VecMonitor(timer)
    try:
        model = make_model(args.algo, env, args.seed, hyper, out / "tb")
        record["n_slots"] = vec_env.num_envs
        record["parameters"] = sum(p.numel() for p in model.policy.parameters())
        timing = Timing()
        returns = ReturnRecorder(vec_env.n_agents)
        evaluator = EvalMetricsCallback(
            configs[0], args.eval_every, args.eval_episodes, args.eval_seed, out / "eval.csv", timing
        )
        callbacks = CallbackList(
            [
                TimingCallback(timing, timer),
                ProgressCallback(args.timesteps, disable=args.quiet),
                CheckpointCallback(
                    max(1, args.checkpoint_every // vec_env.num_envs),
                    str(out / "checkpoints"),
                    name_prefix="model",
                ),
                returns,
                evaluator,
            ]
        )
        model.learn(total_timesteps=args.timesteps, callback=callbacks, tb_log_name=args.algo)
        model.save(out / "model.zip")
    finally:
        env.close()
    write_csv(out / "returns.csv", ("timesteps", "team_return", "length"), returns.rows)
    plot_learning_curve(
        returns.rows, evaluator.rows, out / "learning_curve.png", title=f"{args.algo}, {record['scenarios']}"
    )
    record.update(timing=timing.summary(), final_eval=evaluator.rows[-1], finished=True)
    (out / "run.json").write_text(json.dumps(record, indent=2, default=float))
    return record


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser."""
    parser = argparse.ArgumentParser(prog="python -m training.train", description=__doc__.split("\n")[0])
    parser.add_argument("--algo", choices=sorted(ALGORITHMS), default="maskable_ppo")
    parser.add_argument("--scenario", nargs="+", default=["fig9"], help=f"one or more of {sorted(SCENARIOS)}")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], help="config PATH=VALUE override"
    )
    parser.add_argument("--timesteps", type=_positive, required=True, help="env-agent steps to train for")
    parser.add_argument("--n-envs", type=_positive, default=8, help="env copies (slots: copies x agents)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--subprocess", action="store_true", help="step each env copy in its own process")
    parser.add_argument("--start-method", default=None, help="multiprocessing start method with --subprocess")
    parser.add_argument("--eval-every", type=_positive, default=50_000, help="timesteps between evaluations")
    parser.add_argument("--eval-episodes", type=_positive, default=5)
    parser.add_argument("--eval-seed", type=int, default=10_000, help="seed of the first evaluation episode")
    parser.add_argument(
        "--checkpoint-every", type=_positive, default=100_000, help="timesteps between checkpoints"
    )
    parser.add_argument("--threads", type=_positive, default=1, help="torch intra-op threads")
    defaults = Hyperparameters()
    parser.add_argument("--n-steps", type=_positive, default=defaults.n_steps, help="rollout steps per slot")
    parser.add_argument("--batch-size", type=_positive, default=defaults.batch_size)
    parser.add_argument("--n-epochs", type=_positive, default=defaults.n_epochs)
    parser.add_argument("--learning-rate", type=float, default=defaults.learning_rate)
    parser.add_argument("--gamma", type=float, default=defaults.gamma)
    parser.add_argument("--ent-coef", type=float, default=defaults.ent_coef)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        build_configs(args.scenario, parse_overrides(args.overrides))
    except (ValueError, ConfigError) as err:
        parser.error(str(err))
    record = train(args, argv)
    final = record["final_eval"]
    timing = record["timing"]
    print(
        f"trained {record['timesteps']:,} steps in {timing['total_s']:.0f} s ({timing['steps_per_s']:.0f} steps/s); "
        f"final eval: observed {final['observed_percent']:.1f} %, mean joint P_D {final['mean_joint_pd']:.3f}; "
        f"model in {args.out / 'model.zip'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
