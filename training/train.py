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
env step of a 2-vehicle team is 2 timesteps. SB3 trains whole rollouts, so the count is rounded
up to a multiple of ``n_steps x slots``; the run reports and records the steps it really took.

``--scenario-distribution NAME`` (``train:mixed``, ``train:streets``; see
:mod:`tracking_env.distributions`) trains on a distribution instead of ``--scenario``: every
episode of every copy draws a new city (map seeds the held-out test cities never use), target
motion, prior and random starts (:class:`training.distributions.DistributionEnv`). The team is
fixed per run (``--set n_uav=N --set n_ugv=N``, default 1 + 1; SB3 needs a fixed number of
slots), and the periodic evaluations play one validation draw seeded by ``--eval-seed``.
``--init-from DIR`` starts from the weights of a saved model of the same algorithm and network,
e.g. the behaviour clone of the auction planner written by ``python -m training.imitation clone``.

The network is SB3's ``MultiInputPolicy`` with :class:`training.features.TrackingExtractor`
(agent-centred map views through a small CNN, plus the vector through an MLP) and two 64-unit
layers for the policy and the value heads.

Every ``--eval-every`` timesteps (and at the start and the end) the current policy plays
``--eval-episodes`` fresh episodes of the first scenario (seeds ``--eval-seed``, ``+1``, …, the
same every time) through ``baselines.evaluate.run_episode``; the paper's metrics
(``baselines.metrics.episode_metrics``: first detection, ρ, observed %, mean joint P_D) go to
TensorBoard (``eval/…``) and to ``eval.csv``.

Outputs in ``--out``: ``policy.json`` and ``policy.safetensors`` (the final model in our format,
:mod:`training.model_format`, which loads without running code: ``--policy learned:OUT``),
``sb3_resume.zip`` (SB3's own zip with the optimizer state, to resume training with
``MaskablePPO.load``; it is a pickle, so load only your own), ``run.json`` (command line, seed,
every scenario's config, hyperparameters, library versions, timing, the steps trained),
``eval.csv``, ``returns.csv`` (the training episodes' team returns), ``learning_curve.png``,
``tb/`` (TensorBoard) and ``checkpoints/`` (SB3 zips).

Every option is checked before anything is built or written (ranges in ``--help``). ``--out``
must be missing, empty, or a previous output of ours that nobody changed (replaced at the end);
anything else is refused naming what is in the way (a file a user added inside ``checkpoints/``,
say), unless ``--overwrite`` moves it aside whole; a second run into the same ``--out`` while
one runs is refused, naming it. The run is staged in a hidden sibling directory and renamed in
when it finishes, so a failed or interrupted run (Ctrl-C, SIGTERM: one line, exit code 130 or
143) or a full disk (one line, exit code 1) leaves ``--out`` as it was (:mod:`baselines.outputs`).

Threads: torch uses ``--threads`` intra-op threads (default 1). On a 2-core machine one thread
for the network leaves the other core to the envs (``--subprocess`` steps each copy in its own
process); the batched convolutions gain little from a second thread here.

Only ``--help`` and the checks run without the ``training`` extra; training needs it and says so.

``--backend rllib`` trains with Ray RLlib instead (masked PPO with the same encoder,
``--num-env-runners`` Ray actors, ``--address`` or ``RAY_ADDRESS`` for a cluster): see
:mod:`training.rllib`; it needs the ``rllib`` extra. The options above keep their meaning, except
``--subprocess`` and ``--start-method`` (sb3 only) and ``--n-envs`` (copies per env runner).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import json
import math
import multiprocessing
import os
import platform
import shlex
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from baselines.evaluate import parse_overrides, scenario_config
from baselines.outputs import ResultsDir, run_command
from baselines.provenance import portable_command, portable_path
from baselines.signals import exit_quietly_on_signals
from tracking_env.config import SCENARIOS, Config, ConfigError
from tracking_env.distributions import DISTRIBUTIONS, distribution
from tracking_env.env import UrbanTrackingEnv
from training.extra import library_versions, require_training_extra
from training.extractor_settings import extractor_help, settings_for_run
from training.policy import ALGORITHM_NAMES

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

    from training.vec_env import MultiAgentVecEnv


@dataclass(frozen=True)
class Range:
    """The allowed values of a numeric option: an interval, finite, integers only if ``integer``."""

    low: float
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    integer: bool = False

    def __contains__(self, value: object) -> bool:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if self.integer and not isinstance(value, int):
            return False
        if not math.isfinite(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def __str__(self) -> str:
        kind = "an integer" if self.integer else "a finite number"
        low, high = (
            f"{int(x)}" if self.integer and math.isfinite(x) else f"{x:g}" for x in (self.low, self.high)
        )
        if self.high == math.inf:
            return f"{kind} {'>' if self.low_open else '>='} {low}"
        left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
        return f"{kind} in {left}{low}, {high}{right}"


#: The allowed values of every hyperparameter (``batch_size`` is also at most ``n_steps x slots``;
#: SB3's advantage normalization needs mini-batches of at least 2).
HYPER_RANGES: dict[str, Range] = {
    "n_steps": Range(1, integer=True),
    "batch_size": Range(2, integer=True),
    "n_epochs": Range(1, integer=True),
    "learning_rate": Range(0.0, low_open=True),
    "gamma": Range(0.0, 1.0, low_open=True),
    "gae_lambda": Range(0.0, 1.0),
    "clip_range": Range(0.0, low_open=True),
    "ent_coef": Range(0.0),
    "vf_coef": Range(0.0),
    "max_grad_norm": Range(0.0, low_open=True),
}
#: Largest seed: SB3 seeds NumPy's legacy generator, which takes seeds below 2**32.
MAX_SEED = 2**32 - 1
#: The training backends: stable-baselines3 here, or Ray RLlib (:mod:`training.rllib`).
BACKENDS = ("sb3", "rllib")


@dataclass(frozen=True)
class Hyperparameters:
    """PPO settings (SB3 names); ``n_steps`` is per slot, ``batch_size`` in slot steps.

    Raises:
        ValueError: a value outside :data:`HYPER_RANGES`, naming the field, the value and the range.
    """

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

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if value not in HYPER_RANGES[field.name]:
                raise ValueError(
                    f"{field.name}={value!r} is out of range: allowed {HYPER_RANGES[field.name]}"
                )

    def check_batch(self, slots: int) -> None:
        """Raise ``ValueError`` unless a mini-batch fits in one rollout of ``slots`` slots."""
        rollout = self.n_steps * slots
        if self.batch_size > rollout:
            raise ValueError(
                f"batch_size={self.batch_size} is out of range: allowed [2, n_steps x slots] = [2, {rollout}] "
                f"(n_steps {self.n_steps} x {slots} slots)"
            )


def build_configs(scenarios: Sequence[str], overrides: dict[str, Any]) -> list[Config]:
    """One validated config per scenario name, with the overrides applied to each.

    Raises:
        ValueError: an unknown scenario, or scenarios whose teams or grids differ (the copies
            of one vector env must share their spaces).
        ConfigError: an override out of range.
    """
    configs = []
    for name in scenarios:
        if name not in SCENARIOS:
            raise ValueError(f"unknown scenario {name!r}: expected one of {sorted(SCENARIOS)}")
        configs.append(scenario_config(name, overrides))
    shapes = {(c.n_uav, c.n_ugv, c.grid.rows, c.grid.cols) for c in configs}
    if len(shapes) > 1:
        raise ValueError(
            f"the scenarios {list(scenarios)} give different teams or grids (n_uav, n_ugv, rows, cols) "
            f"{sorted(shapes)}: the env copies of one run must share their spaces"
        )
    return configs


def distribution_team(overrides: dict[str, Any]) -> tuple[int, int]:
    """The fixed team of a distribution run: ``--set n_uav=N`` / ``n_ugv=N`` (default 1 + 1).

    Raises:
        ValueError: any other override, or a count outside [1, 8].
    """
    unknown = sorted(set(overrides) - {"n_uav", "n_ugv"})
    if unknown:
        raise ValueError(
            f"--set {unknown} with --scenario-distribution: only n_uav and n_ugv (the team) can be set"
        )
    team = []
    for key in ("n_uav", "n_ugv"):
        value = overrides.get(key, 1)
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 8:
            raise ValueError(f"--set {key}={value!r} is out of range: allowed an integer in [1, 8]")
        team.append(value)
    return team[0], team[1]


def run_configs(args: argparse.Namespace) -> list[Config]:
    """The configs of a run: one per ``--scenario``, or with ``--scenario-distribution`` one
    validation draw of the distribution (seeded by ``--eval-seed``: the periodic evaluations play
    it; the training copies draw their own scenarios)."""
    overrides = parse_overrides(args.overrides)
    if args.scenario_distribution is None:
        return build_configs(args.scenario, overrides)
    n_uav, n_ugv = distribution_team(overrides)
    chosen = distribution(args.scenario_distribution)
    return [chosen.draw(np.random.default_rng(args.eval_seed), n_uav, n_ugv)[0]]


def make_distribution_vec_env(
    name: str,
    overrides: dict[str, Any],
    n_copies: int,
    subprocess: bool = False,
    start_method: str | None = None,
) -> MultiAgentVecEnv:
    """``n_copies`` :class:`training.distributions.DistributionEnv` copies of a distribution."""
    require_training_extra("training")
    from training.distributions import DistributionEnv
    from training.vec_env import MultiAgentVecEnv

    n_uav, n_ugv = distribution_team(overrides)
    factory = functools.partial(DistributionEnv, distribution(name), n_uav, n_ugv)
    return MultiAgentVecEnv([factory] * n_copies, subprocess=subprocess, start_method=start_method)


def init_from(model: BaseAlgorithm, directory: Path) -> dict[str, Any]:
    """Load the weights of a saved model (e.g. ``training.imitation clone``) into ``model``'s policy.

    Returns:
        What was loaded: the directory and the weights' SHA-256 (kept in ``run.json``).

    Raises:
        ValueError: a model of another algorithm or architecture.
    """
    from training.model_format import algorithm_name, load_policy, policy_settings

    policy, settings = load_policy(directory)
    ours = (algorithm_name(model.policy), policy_settings(model.policy))
    if (settings["algorithm"], settings["policy"]) != ours:
        raise ValueError(
            f"--init-from {directory}: its policy ({settings['algorithm']}, {settings['policy']}) is not "
            f"this run's {ours}"
        )
    model.policy.load_state_dict(policy.state_dict())
    return {"directory": portable_path(directory), "sha256": settings["weights"]["sha256"]}


def fine_tuning_record(args: argparse.Namespace) -> dict[str, Any] | None:
    """``--value-warmup`` and ``--anchor-kl`` as :meth:`training.anchor.AnchorMixin.set_fine_tuning`'s
    arguments, or None when neither is set (plain PPO)."""
    if args.value_warmup == 0 and args.anchor_kl == 0.0:
        return None
    return {"value_warmup": args.value_warmup, "anchor_coef": args.anchor_kl}


def slots_of(configs: Sequence[Config], n_copies: int) -> int:
    """Vector-env slots of ``n_copies`` copies: copies x agents per copy."""
    return n_copies * (configs[0].n_uav + configs[0].n_ugv)


def make_vec_env(
    configs: Sequence[Config], n_copies: int, subprocess: bool = False, start_method: str | None = None
) -> MultiAgentVecEnv:
    """``n_copies`` env copies, copy k built from ``configs[k % len(configs)]``."""
    require_training_extra("training")
    from training.vec_env import MultiAgentVecEnv

    factories = [
        functools.partial(UrbanTrackingEnv, config=configs[k % len(configs)], observation="dict")
        for k in range(n_copies)
    ]
    return MultiAgentVecEnv(factories, subprocess=subprocess, start_method=start_method)


def make_model(
    algo: str,
    env: Any,
    seed: int,
    hyper: Hyperparameters,
    tensorboard_dir: Path | None = None,
    fine_tuning: bool = False,
    extractor: Mapping[str, int | float] | None = None,
) -> BaseAlgorithm:
    """A fresh PPO / MaskablePPO with the tracking feature extractor (CPU), whose updates resample
    each rollout's views once (:mod:`training.view_cache`); with ``fine_tuning`` its
    :func:`training.anchor.anchored` subclass (value warm-up and KL anchor). ``extractor``: the
    extractor's settings (:data:`training.extractor_settings.EXTRACTOR_SETTINGS`; its defaults
    where not given). Without ``tensorboard_dir`` the model logs nowhere: SB3's default logger
    would make an empty ``SB3-<time>`` folder in the system's temporary folder on every ``learn``."""
    if algo not in ALGORITHM_NAMES:
        raise ValueError(f"algo={algo!r} is not known: expected one of {sorted(ALGORITHM_NAMES)}")
    require_training_extra("training")
    from stable_baselines3.common.logger import Logger

    from training.anchor import anchored
    from training.features import TrackingExtractor
    from training.model_format import ALGORITHMS
    from training.view_cache import with_cached_views

    algorithm = with_cached_views(ALGORITHMS[algo][0])
    policy_kwargs: dict[str, Any] = {
        "features_extractor_class": TrackingExtractor,
        "net_arch": {"pi": [64, 64], "vf": [64, 64]},
    }
    if extractor:
        policy_kwargs["features_extractor_kwargs"] = dict(extractor)
    model = (anchored(algorithm) if fine_tuning else algorithm)(
        "MultiInputPolicy",
        env,
        policy_kwargs=policy_kwargs,
        tensorboard_log=None if tensorboard_dir is None else str(tensorboard_dir),
        seed=seed,
        device="cpu",
        verbose=0,
        **vars(hyper),
    )
    if tensorboard_dir is None:
        model.set_logger(Logger(folder=None, output_formats=[]))
    return model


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


def hyperparameters(args: argparse.Namespace) -> Hyperparameters:
    """The PPO settings of parsed CLI arguments."""
    return Hyperparameters(
        **{field.name: getattr(args, field.name) for field in dataclasses.fields(Hyperparameters)}
    )


def train(args: argparse.Namespace, argv: Sequence[str], staging: Path) -> dict[str, Any]:
    """Run one training as configured by the parsed CLI arguments, writing every output into
    ``staging`` (the staging directory of ``--out``, :class:`baselines.outputs.ResultsDir`, which
    the caller commits); returns the run record.

    Raises:
        ValueError: a bad option or config (before anything is built or written).
        training.extra.TrainingExtraMissingError: the ``training`` extra is not installed.
    """
    configs = run_configs(args)
    hyper = hyperparameters(args)
    hyper.check_batch(slots_of(configs, args.n_envs))
    require_training_extra("training")
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecMonitor

    from training.callbacks import (
        EvalMetricsCallback,
        ProgressCallback,
        ReturnRecorder,
        StepTimer,
        Timing,
        TimingCallback,
    )
    from training.features import TrackingExtractor
    from training.model_format import save_policy

    torch.set_num_threads(args.threads)
    record: dict[str, Any] = {
        "command": "python -m training.train " + shlex.join(portable_command(argv)),
        "algo": args.algo,
        "seed": args.seed,
        "timesteps": args.timesteps,
        "n_copies": args.n_envs,
        "scenarios": list(args.scenario) if args.scenario_distribution is None else [],
        "scenario_distribution": args.scenario_distribution,
        "init_from": None if args.init_from is None else portable_path(args.init_from),
        "fine_tuning": fine_tuning_record(args),
        "overrides": parse_overrides(args.overrides),
        "subprocess": args.subprocess,
        "start_method": args.start_method,
        "threads": args.threads,
        "hyperparameters": vars(hyper),
        "features_extractor": TrackingExtractor.__name__,
        "features_extractor_kwargs": settings_for_run(args.extractor, args.init_from),
        "eval": {"every": args.eval_every, "episodes": args.eval_episodes, "seed": args.eval_seed},
        "checkpoint_every": args.checkpoint_every,
        "configs": [c.to_dict() for c in configs],
        "versions": library_versions(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "finished": False,
    }
    (staging / "run.json").write_text(json.dumps(record, indent=2))
    if args.scenario_distribution is None:
        vec_env = make_vec_env(configs, args.n_envs, args.subprocess, args.start_method)
    else:
        vec_env = make_distribution_vec_env(
            args.scenario_distribution,
            parse_overrides(args.overrides),
            args.n_envs,
            args.subprocess,
            args.start_method,
        )
    timer = StepTimer(vec_env)
    env = VecMonitor(timer)
    try:
        model = make_model(
            args.algo,
            env,
            args.seed,
            hyper,
            staging / "tb",
            record["fine_tuning"] is not None,
            record["features_extractor_kwargs"],
        )
        if args.init_from is not None:
            record["init_from"] = init_from(model, args.init_from)
        if record["fine_tuning"] is not None:
            model.set_fine_tuning(**record["fine_tuning"])
        record["n_slots"] = vec_env.num_envs
        record["parameters"] = sum(p.numel() for p in model.policy.parameters())
        timing = Timing()
        returns = ReturnRecorder(vec_env.n_agents)
        evaluator = EvalMetricsCallback(
            configs[0], args.eval_every, args.eval_episodes, args.eval_seed, staging / "eval.csv", timing
        )
        callbacks = CallbackList(
            [
                TimingCallback(timing, timer),
                ProgressCallback(args.timesteps, disable=args.quiet),
                CheckpointCallback(
                    max(1, args.checkpoint_every // vec_env.num_envs),
                    str(staging / "checkpoints"),
                    name_prefix="model",
                ),
                returns,
                evaluator,
            ]
        )
        model.learn(total_timesteps=args.timesteps, callback=callbacks, tb_log_name=args.algo)
    finally:
        env.close()
    model.logger.close()  # TensorBoard's files are whole before the run's inventory is taken
    record["timesteps_trained"] = int(model.num_timesteps)
    model.save(staging / "sb3_resume.zip")
    save_policy(
        model.policy,
        staging,
        training={
            key: record[key]
            for key in (
                "command",
                "algo",
                "seed",
                "timesteps",
                "timesteps_trained",
                "scenarios",
                "scenario_distribution",
                "init_from",
                "fine_tuning",
                "overrides",
            )
        },
    )
    write_csv(staging / "returns.csv", ("timesteps", "team_return", "length"), returns.rows)
    plot_learning_curve(
        returns.rows,
        evaluator.rows,
        staging / "learning_curve.png",
        title=f"{args.algo}, {args.scenario_distribution or record['scenarios']}",
    )
    record.update(timing=timing.summary(), final_eval=evaluator.rows[-1], finished=True)
    (staging / "run.json").write_text(json.dumps(record, indent=2, default=float))
    return record


def _number(allowed: Range) -> Callable[[str], int | float]:
    """An argparse type: the text as an int or float inside ``allowed``, or an error naming both."""

    def parse(text: str) -> int | float:
        try:
            value: int | float = int(text) if allowed.integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not {'an integer' if allowed.integer else 'a number'}: allowed {allowed}"
            ) from None
        if value not in allowed:
            raise argparse.ArgumentTypeError(f"{value!r} is out of range: allowed {allowed}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser (every option's help gives its default and its allowed values)."""
    parser = argparse.ArgumentParser(
        prog="python -m training.train",
        description=__doc__.split("\n")[0],
        epilog="Outputs: policy.json + policy.safetensors (the model: --policy learned:OUT), sb3_resume.zip "
        "(SB3's zip to resume training; a pickle, load only your own), run.json, eval.csv, returns.csv, "
        "learning_curve.png, tb/, checkpoints/.",
    )

    def option(flag: str, text: str, allowed: Range | None = None, **kwargs: Any) -> None:
        if allowed is not None:
            kwargs["type"] = _number(allowed)
            text += f"; {allowed}"
        if kwargs.get("required"):
            text += " (required)"
        else:
            text += " (default: %(default)s)"
        parser.add_argument(flag, help=text, **kwargs)

    defaults = Hyperparameters()
    positive = Range(1, integer=True)
    option(
        "--backend",
        "sb3: stable-baselines3 in this process; rllib: Ray RLlib's PPO with masked logits "
        "(training.rllib; needs the 'rllib' extra)",
        choices=BACKENDS,
        default="sb3",
    )
    option(
        "--algo",
        "the algorithm (rllib: either is RLlib's masked PPO)",
        choices=ALGORITHM_NAMES,
        default="maskable_ppo",
    )
    option("--scenario", f"one or more of {sorted(SCENARIOS)}", nargs="+", default=["fig9"])
    option(
        "--scenario-distribution",
        f"train on a scenario distribution instead of --scenario, one of {sorted(DISTRIBUTIONS)}: every "
        "episode draws a new city, target, prior and starts; the team is fixed per run (--set n_uav=N, "
        "n_ugv=N; default 1 + 1); evaluations play one validation draw (seeded by --eval-seed)",
        choices=sorted(DISTRIBUTIONS),
        default=None,
    )
    option(
        "--init-from",
        "start from the weights of a saved model of the same algorithm and network (e.g. "
        "python -m training.imitation clone's output)",
        type=Path,
        default=None,
    )
    option(
        "--value-warmup",
        "with --init-from: env-agent steps during which PPO trains only the critic (the loaded actor "
        "and features frozen, so the policy acts as loaded while its value head learns; "
        "training.anchor)",
        Range(0, integer=True),
        default=0,
    )
    option(
        "--anchor-kl",
        "with --init-from: after each PPO update, one pass minimizing this coefficient x KL(loaded policy "
        "|| policy) over the rollout (a behaviour-cloning term towards the loaded model; 0: none)",
        Range(0.0),
        default=0.0,
    )
    option(
        "--extractor",
        "feature-extractor setting KEY=VALUE, repeatable, either backend (the extractor's default where "
        "not given; with --init-from the loaded model's, and settings that build another network are "
        "refused): " + extractor_help(),
        dest="extractor",
        action="append",
        default=[],
    )
    option(
        "--set",
        "config PATH=VALUE override of every scenario, repeatable (e.g. duration_s=300)",
        dest="overrides",
        action="append",
        default=[],
    )
    option(
        "--timesteps",
        "env-agent steps to train for, rounded up to a whole number of rollouts (a multiple of "
        "n-steps x slots, slots = n-envs x agents per env); the run reports the real count",
        positive,
        required=True,
    )
    option("--n-envs", "env copies (slots: copies x agents)", positive, default=8)
    option(
        "--seed",
        "seed of the network, the sampling and the env copies",
        Range(0, MAX_SEED, integer=True),
        default=0,
    )
    option(
        "--out",
        "output directory: missing, empty, or a previous run's (replaced); anything else is refused",
        type=Path,
        required=True,
    )
    option(
        "--overwrite",
        "move what is at --out aside whole (to OUT.old-<UTC time>) when it is not a previous run of ours; "
        "nothing is deleted",
        action="store_true",
    )
    option("--subprocess", "step each env copy in its own process", action="store_true")
    option(
        "--start-method",
        "multiprocessing start method with --subprocess (None: the platform's)",
        choices=multiprocessing.get_all_start_methods(),
        default=None,
    )
    option("--eval-every", "timesteps between evaluations", positive, default=50_000)
    option("--eval-episodes", "episodes per evaluation", positive, default=5)
    option("--eval-seed", "seed of the first evaluation episode", Range(0, integer=True), default=10_000)
    option("--checkpoint-every", "timesteps between checkpoints", positive, default=100_000)
    option("--threads", "torch intra-op threads", positive, default=1)
    option(
        "--num-env-runners",
        "rllib: Ray env-runner actors sampling in parallel, each with --n-envs copies (0: sample in this process)",
        Range(0, integer=True),
        default=1,
    )
    option(
        "--address",
        "rllib: the Ray cluster to join (ray://HOST:PORT or auto; None: $RAY_ADDRESS if set, else a local Ray)",
        default=None,
    )
    helps = {
        "n_steps": "rollout steps per slot",
        "batch_size": "mini-batch size in slot steps, at most n-steps x slots",
        "n_epochs": "passes over each rollout",
        "learning_rate": "Adam learning rate",
        "gamma": "discount factor per env step",
        "gae_lambda": "GAE lambda",
        "clip_range": "PPO clip range",
        "ent_coef": "entropy coefficient",
        "vf_coef": "value-loss coefficient",
        "max_grad_norm": "gradient-norm clip",
    }
    for name, text in helps.items():
        option("--" + name.replace("_", "-"), text, HYPER_RANGES[name], default=getattr(defaults, name))
    option("--quiet", "no progress bar", action="store_true")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI: check every option, the configs and ``--out``, then train. Exit codes: 0; 2 on a
    bad option or a refused ``--out``; 1 when the disk filled or the run could not be swapped in;
    130 on Ctrl-C and 143 on SIGTERM (each early end says one line)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        configs = run_configs(args)
        hyper = hyperparameters(args)
        copies = args.n_envs * max(1, args.num_env_runners) if args.backend == "rllib" else args.n_envs
        hyper.check_batch(slots_of(configs, copies))
        if args.init_from is None and (args.value_warmup > 0 or args.anchor_kl > 0):
            raise ValueError("--value-warmup and --anchor-kl fine-tune a loaded model: give --init-from")
        if args.init_from is not None and not (args.init_from / "policy.json").is_file():
            raise ValueError(
                f"--init-from {args.init_from}: no policy.json there (a model directory of ours)"
            )
        settings_for_run(args.extractor, args.init_from)
        if args.backend == "rllib":
            from training import rllib

            if args.init_from is not None or args.scenario_distribution is not None:
                raise ValueError(
                    "--init-from and --scenario-distribution are SB3-backend options (--backend sb3)"
                )
            rllib.check_rllib_args(args)
            rllib.require_rllib_extra()
        else:
            require_training_extra("training")
    except (ValueError, ConfigError) as err:
        parser.error(str(err))

    def work(results: ResultsDir) -> list[str]:
        try:
            if args.backend == "rllib":
                return [
                    rllib.summary_line(rllib.train_rllib(args, argv, configs, hyper, results.staging), args)
                ]
            return [summary_line(train(args, argv, results.staging), args)]
        except (ValueError, FileNotFoundError) as err:  # an --init-from model that does not fit
            parser.error(str(err))

    return run_command(
        parser, args.out, args.overwrite, ["python", "-m", "training.train", *argv], work, "run"
    )


def summary_line(record: Mapping[str, Any], args: argparse.Namespace) -> str:
    """What a finished SB3 run prints: steps, time, the final evaluation and where the model is."""
    final = record["final_eval"]
    timing = record["timing"]
    rollout = args.n_steps * record["n_slots"]
    return (
        f"trained {record['timesteps_trained']:,} steps (asked for {args.timesteps:,}, rounded up to whole "
        f"rollouts of {rollout:,}) in {timing['total_s']:.0f} s ({timing['steps_per_s']:.0f} steps/s); "
        f"final eval: observed {final['observed_percent']:.1f} %, mean joint P_D {final['mean_joint_pd']:.3f}; "
        f"model in {args.out}/ (policy.json, policy.safetensors)"
    )


if __name__ == "__main__":
    code = main()
    exit_quietly_on_signals("the training had ended")
    raise SystemExit(code)
