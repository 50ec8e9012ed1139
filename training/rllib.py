"""The RLlib backend of ``python -m training.train``: masked PPO on Ray, our encoder, our run directory.

Usage::

    python -m training.train --backend rllib --algo ppo --scenario fig9 fig12 --set duration_s=300 \\
        --timesteps 200000 --num-env-runners 2 --n-envs 1 --out runs/rllib_fig9

What runs (RLlib's new API stack):

- **Env**: :class:`training.rllib_env.RLlibTrackingEnv`, our ``MultiAgentEnv`` over the PettingZoo
  env, observations regrouped as ``{"observations": {"map", "vector"}, "action_mask"}``. Each of
  the ``--num-env-runners`` K env runners (Ray actors, one CPU each; K = 0 samples in this
  process) steps ``--n-envs`` copies; with several ``--scenario`` names the copies take them in
  turn.
- **Module**: :class:`training.rllib_module.TrackingRLModule`, the SB3 backend's network ported
  (agent-centred CNN views and the vector MLP of :class:`training.features.TrackingExtractor`,
  two 64-unit tanh heads) with illegal actions' logits set to -1e9.
- **Parameter sharing**: every agent maps to the one module ``"shared"``, UAVs and UGVs alike, as
  in the SB3 backend: the vector's ``is_uav`` entry tells the kinds apart and each kind's masks
  keep its actions legal; one network learns from every vehicle's experience.
- **Batches**: an iteration samples ``--n-steps`` env steps from each copy (``n_steps x n_envs x
  max(1, K)`` env steps, times the agents for env-agent steps, the ``--timesteps`` unit), then runs
  ``--n-epochs`` passes in mini-batches of ``--batch-size`` agent steps. Training stops after the
  first iteration that reaches ``--timesteps``; the run records the steps it really took.
- **Ray**: ``--address`` (or ``RAY_ADDRESS``) joins a running cluster (``ray://host:10001`` or
  ``auto``); otherwise a local Ray with this machine's CPUs is started and shut down at the end.

Outputs in ``--out`` (the output-directory rules of :mod:`baselines.outputs`: locked, staged in a
hidden sibling, renamed in at the end, never replacing what is not an output of ours):

- ``policy.json`` + ``policy.safetensors``: our safe copy of the trained module
  (:mod:`training.rllib_format`, format ``tracking-env-rllib-policy``), which
  ``--policy learned:OUT`` loads without Ray and without unpickling anything;
- ``checkpoints/final/``: Ray's own checkpoint (``Algorithm.from_checkpoint`` resumes from it; Ray
  restores it with pickle, so load only your own);
- ``run.json`` (command, configs, seed, hyperparameters, Ray settings, versions, timing),
  ``eval.csv`` (the paper's metrics of evaluation episodes, at the start, every ``--eval-every``
  timesteps and at the end), ``returns.csv`` (per iteration: timesteps, mean team return of the
  episodes finished in it, their mean length) and ``learning_curve.png``.

Needs the ``rllib`` extra, in its own venv (ray[rllib] pins its own gymnasium):
``pip install torch==2.13.0 && pip install -e ".[rllib]"``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import math
import os
import platform
import shlex
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from baselines.provenance import portable_command
from tracking_env.config import Config
from training.extra import TrainingExtraMissingError, library_versions
from training.extractor_settings import parse_extractor_settings

#: The modules of the ``rllib`` extra, by import name.
RLLIB_MODULES = ("ray", "ray.rllib", "torch", "safetensors", "stable_baselines3")
#: How to install the extra (in a venv of its own: ray[rllib] pins gymnasium).
RLLIB_INSTALL_HINT = 'pip install torch==2.13.0 && pip install -e ".[rllib]" (in a venv of its own)'
#: The environment variable naming a Ray cluster to join.
ADDRESS_ENV = "RAY_ADDRESS"


def require_rllib_extra(purpose: str = "the RLlib backend") -> None:
    """Import every module of the ``rllib`` extra, or raise ``TrainingExtraMissingError`` naming the missing one."""
    for name in RLLIB_MODULES:
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise TrainingExtraMissingError(
                f"{purpose} needs the 'rllib' extra (Ray RLlib, PyTorch, safetensors, stable-baselines3), "
                f"and {name!r} is not installed ({err}); install it with: {RLLIB_INSTALL_HINT}",
                name=name,
            ) from err


def check_rllib_args(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` for options the RLlib backend cannot use (before anything is built)."""
    if args.subprocess or args.start_method is not None:
        raise ValueError(
            "--subprocess and --start-method are options of the sb3 backend: with --backend rllib the "
            "env copies run in Ray's env runners (--num-env-runners)"
        )
    if args.address is not None and not args.address.strip():
        raise ValueError("--address is empty: expected ray://HOST:PORT, HOST:PORT or auto")


def ray_address(args: argparse.Namespace) -> str | None:
    """The cluster to join: ``--address``, else ``$RAY_ADDRESS``, else None (a local Ray)."""
    return args.address or os.environ.get(ADDRESS_ENV) or None


def algorithm_config(
    configs: Sequence[Config],
    hyper: Any,
    n_envs: int,
    num_env_runners: int,
    seed: int,
    model_config: dict[str, Any] | None = None,
) -> Any:
    """RLlib's ``PPOConfig`` of a run (see the module for the batch sizes)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from training.rllib_env import RLlibTrackingEnv
    from training.rllib_module import SHARED_MODULE, TrackingRLModule

    return (
        PPOConfig()
        .environment(
            RLlibTrackingEnv,
            env_config={"configs": [c.to_dict() for c in configs], "envs_per_runner": n_envs},
        )
        .multi_agent(policies={SHARED_MODULE}, policy_mapping_fn=_shared)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(
                rl_module_specs={
                    SHARED_MODULE: RLModuleSpec(
                        module_class=TrackingRLModule, model_config=model_config or {}
                    )
                }
            )
        )
        .env_runners(
            num_env_runners=num_env_runners,
            num_envs_per_env_runner=n_envs,
            rollout_fragment_length=hyper.n_steps,
            num_cpus_per_env_runner=1,
        )
        .training(
            train_batch_size_per_learner=hyper.n_steps * n_envs * max(1, num_env_runners),
            minibatch_size=hyper.batch_size,
            num_epochs=hyper.n_epochs,
            lr=hyper.learning_rate,
            gamma=hyper.gamma,
            lambda_=hyper.gae_lambda,
            clip_param=hyper.clip_range,
            entropy_coeff=hyper.ent_coef,
            vf_loss_coeff=hyper.vf_coef,
            grad_clip=hyper.max_grad_norm,
            grad_clip_by="global_norm",
        )
        .debugging(seed=seed, log_level="ERROR")
    )


def _shared(agent_id: str, episode: Any, **kwargs: Any) -> str:
    """The policy mapping: every agent to the one shared module."""
    from training.rllib_module import SHARED_MODULE

    return SHARED_MODULE


def trained_network(algo: Any) -> Any:
    """The learner's network (the weights being trained; RLlib's ``num_learners=0`` keeps the
    learner in this process, on a cluster too)."""
    from training.rllib_module import SHARED_MODULE

    group = algo.learner_group
    if not group.is_local:
        raise RuntimeError("the learner is not in this process (num_learners > 0): no network to save")
    return group._learner.module[SHARED_MODULE].net


def evaluate_network(
    net: Any, config: Config, episodes: int, seed: int, timesteps: int, start: float
) -> dict:
    """One ``eval.csv`` row: the paper's mean metrics of ``episodes`` deterministic episodes (seeds ``seed``…)."""
    from baselines.evaluate import run_episode
    from baselines.metrics import episode_metrics
    from tracking_env.env import UrbanTrackingEnv
    from training.rllib_policy import RLlibLearnedPolicy

    env = UrbanTrackingEnv(config=config, observation="dict")
    was_training = net.training
    net.eval()
    policy = RLlibLearnedPolicy(env, net, deterministic=True)
    metrics = [episode_metrics(run_episode(env, policy, seed + k)) for k in range(episodes)]
    net.train(was_training)
    env.close()
    detections = [m["first_detection_s"] for m in metrics if m["first_detection_s"] is not None]
    rho = float(np.mean([m["rho_percent"] for m in metrics]))
    after = [a for a in (m["rho_after_detection_percent"] for m in metrics) if not math.isnan(a)]
    return {
        "timesteps": timesteps,
        "wall_s": time.perf_counter() - start,
        "episodes": episodes,
        "detected_fraction": len(detections) / episodes,
        "first_detection_s": float(np.mean(detections)) if detections else math.nan,
        "rho_percent": rho,
        "rho_after_detection_percent": float(np.mean(after)) if after else math.nan,
        "observed_percent": 100.0 - rho,
        "mean_joint_pd": float(np.mean([m["mean_joint_pd"] for m in metrics])),
    }


def _metric(result: dict[str, Any], *path: str) -> float:
    node: Any = result
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return math.nan
        node = node[key]
    return float(node) if isinstance(node, int | float) else math.nan


def rllib_versions() -> dict[str, str]:
    """:func:`training.extra.library_versions` plus Ray's."""
    from importlib.metadata import PackageNotFoundError, version

    versions = library_versions()
    try:
        versions["ray"] = version("ray")
    except PackageNotFoundError:
        versions["ray"] = "not installed"
    return versions


def train_rllib(
    args: argparse.Namespace, argv: Sequence[str], configs: Sequence[Config], hyper: Any, staging: Path
) -> dict:
    """Train as the parsed CLI arguments say, writing every output into ``staging`` (the staging
    directory of ``--out``, which the caller commits); returns the run record (see the module).

    Raises:
        training.extra.TrainingExtraMissingError: the ``rllib`` extra is not installed.
    """
    require_rllib_extra()
    import ray
    import torch

    from baselines.runners import init_local_ray
    from training.callbacks import EVAL_FIELDS
    from training.model_format import describe_space
    from training.rllib_format import save_network
    from training.train import plot_learning_curve, write_csv

    torch.set_num_threads(args.threads)
    n_agents = configs[0].n_uav + configs[0].n_ugv
    per_iteration = args.n_steps * args.n_envs * max(1, args.num_env_runners) * n_agents
    address = ray_address(args)
    started_ray = False
    record: dict[str, Any] = {
        "command": "python -m training.train " + shlex.join(portable_command(argv)),
        "backend": "rllib",
        "algo": "ppo",
        "masked": True,
        "seed": args.seed,
        "timesteps": args.timesteps,
        "n_envs_per_env_runner": args.n_envs,
        "num_env_runners": args.num_env_runners,
        "ray_address": address or "local",
        "policy_mapping": "every agent -> 'shared' (one module for UAVs and UGVs)",
        "timesteps_per_iteration": per_iteration,
        "scenarios": list(args.scenario),
        "overrides": _overrides(args),
        "threads": args.threads,
        "hyperparameters": vars(hyper),
        "module": "training.rllib_module.TrackingRLModule",
        "features_extractor_kwargs": parse_extractor_settings(args.extractor),
        "eval": {"every": args.eval_every, "episodes": args.eval_episodes, "seed": args.eval_seed},
        "configs": [c.to_dict() for c in configs],
        "versions": rllib_versions(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "finished": False,
    }
    (staging / "run.json").write_text(json.dumps(record, indent=2))
    if not ray.is_initialized():
        if address is None:
            init_local_ray(os.cpu_count() or 1)
        else:
            ray.init(address=address, logging_level=logging.ERROR)
        started_ray = True
    try:
        start = time.perf_counter()
        algo = algorithm_config(
            configs,
            hyper,
            args.n_envs,
            args.num_env_runners,
            args.seed,
            record["features_extractor_kwargs"],
        ).build_algo()
        built = time.perf_counter()
        net = trained_network(algo)
        record["parameters"] = sum(p.numel() for p in net.parameters())
        evals = [evaluate_network(net, configs[0], args.eval_episodes, args.eval_seed, 0, start)]
        eval_s = time.perf_counter() - built
        returns: list[tuple[int, float, float]] = []
        trained, next_eval, iterations = 0, args.eval_every, 0
        train_s = 0.0
        while trained < args.timesteps:
            began = time.perf_counter()
            result = algo.train()
            train_s += time.perf_counter() - began
            iterations += 1
            env_steps = _metric(result, "env_runners", "num_env_steps_sampled_lifetime")
            trained = int(env_steps) * n_agents if math.isfinite(env_steps) else trained + per_iteration
            team_return = _metric(result, "env_runners", "episode_return_mean") / n_agents
            if math.isfinite(team_return):
                returns.append((trained, team_return, _metric(result, "env_runners", "episode_len_mean")))
            if trained >= next_eval and trained < args.timesteps:
                began = time.perf_counter()
                net = trained_network(algo)
                evals.append(
                    evaluate_network(net, configs[0], args.eval_episodes, args.eval_seed, trained, start)
                )
                eval_s += time.perf_counter() - began
                next_eval += args.eval_every * max(1, math.ceil((trained - next_eval + 1) / args.eval_every))
            if not args.quiet:
                print(f"iteration {iterations}: {trained:,} of {args.timesteps:,} steps", flush=True)
        began = time.perf_counter()
        net = trained_network(algo)
        evals.append(evaluate_network(net, configs[0], args.eval_episodes, args.eval_seed, trained, start))
        eval_s += time.perf_counter() - began
        algo.save_to_path(str((staging / "checkpoints" / "final").resolve()))
        record["timesteps_trained"] = trained
        training = {
            key: record[key] for key in ("command", "algo", "seed", "timesteps", "scenarios", "overrides")
        }
        probe = configs[0]
        from tracking_env.env import UrbanTrackingEnv

        env = UrbanTrackingEnv(config=probe, observation="dict")
        first = env.possible_agents[0]
        spaces = {
            "observation_space": describe_space(env.observation_space(first)),
            "action_space": describe_space(env.action_space(first)),
        }
        env.close()
        save_network(net, staging, spaces, record["versions"], {**training, "timesteps_trained": trained})
        algo.stop()
    finally:
        if started_ray:
            ray.shutdown()
    total = time.perf_counter() - start
    record["timing"] = {
        "total_s": total,
        "build_s": built - start,
        "train_s": train_s,
        "eval_s": eval_s,
        "iterations": iterations,
        "timesteps": trained,
        "steps_per_s": trained / train_s if train_s else math.nan,
    }
    write_csv(staging / "eval.csv", EVAL_FIELDS, [[row[k] for k in EVAL_FIELDS] for row in evals])
    write_csv(staging / "returns.csv", ("timesteps", "team_return", "length"), returns)
    plot_learning_curve(
        returns, evals, staging / "learning_curve.png", title=f"rllib ppo, {record['scenarios']}"
    )
    record.update(final_eval=evals[-1], finished=True)
    (staging / "run.json").write_text(json.dumps(record, indent=2, default=float))
    return record


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    from baselines.evaluate import parse_overrides

    return parse_overrides(args.overrides)


def summary_line(record: dict[str, Any], args: argparse.Namespace) -> str:
    """The line the CLI prints at the end of an RLlib run."""
    final, timing = record["final_eval"], record["timing"]
    return (
        f"trained {record['timesteps_trained']:,} steps (asked for {args.timesteps:,}, whole iterations of "
        f"{record['timesteps_per_iteration']:,}) in {timing['total_s']:.0f} s ({timing['steps_per_s']:.0f} "
        f"steps/s in training iterations; {record['num_env_runners']} env runners); final eval: observed "
        f"{final['observed_percent']:.1f} %, mean joint P_D {final['mean_joint_pd']:.3f}; model in "
        f"{args.out}/ (policy.json, policy.safetensors; Ray's checkpoint in {Path(args.out) / 'checkpoints' / 'final'})"
    )
