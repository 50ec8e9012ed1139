"""The model shipped in training/models/ loads into the harness and clearly beats random."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import tracking_env
from baselines.evaluate import build_policy, run_episode

SHIPPED = Path(__file__).resolve().parents[2] / "training" / "models" / "mppo_fig9_fig12" / "model.zip"


def test_shipped_model_beats_random_on_short_fig9_episodes() -> None:
    env = tracking_env.parallel_env(scenario="fig9", duration_s=300.0)
    learned = build_policy(f"learned:{SHIPPED}", env)
    random = build_policy("random", env)
    seeds = range(500, 504)
    learned_pd = np.mean([run_episode(env, learned, s).joint_pd.mean() for s in seeds])
    random_pd = np.mean([run_episode(env, random, s).joint_pd.mean() for s in seeds])
    # Over 300 s fig9 episodes random moves average a joint P_D of about 0.015 and the auction
    # planner about 0.07; the trained policy must be far above random and above 0.08.
    assert learned_pd > 5 * random_pd
    assert learned_pd > 0.08
