"""The training run's SB3 callbacks: wall-time accounting, the progress bar, the training
episodes' returns and the periodic evaluation with the paper's metrics.

Needs the ``training`` extra (imported by :func:`training.train.train` once it is known to be there).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn
from tqdm import tqdm

from baselines.evaluate import run_episode
from baselines.metrics import episode_metrics
from tracking_env.config import Config
from tracking_env.env import UrbanTrackingEnv
from training.policy import LearnedPolicy
from training.train import write_csv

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
        self._env = UrbanTrackingEnv(config=self.config, observation="dict")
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
        policy = LearnedPolicy(self._env, self.model.policy, deterministic=True)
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
