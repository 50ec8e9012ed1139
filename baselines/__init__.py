"""The paper's planners as policies, simple reference policies, and the Monte-Carlo evaluation.

>>> import tracking_env
>>> from baselines import AuctionPlanner
>>> env = tracking_env.parallel_env()
>>> observations, infos = env.reset(seed=0)
>>> planner = AuctionPlanner(env)
>>> observations, rewards, terminations, truncations, infos = env.step(planner.act(observations))
"""

from baselines.policies import (
    AuctionPlanner,
    BasePolicy,
    CentralizedPlanner,
    GreedyPolicy,
    IndependentPlanner,
    LookaheadPlanner,
    Policy,
    RandomPolicy,
    make_policy,
)

__all__ = [
    "AuctionPlanner",
    "BasePolicy",
    "CentralizedPlanner",
    "GreedyPolicy",
    "IndependentPlanner",
    "LookaheadPlanner",
    "Policy",
    "RandomPolicy",
    "make_policy",
]
