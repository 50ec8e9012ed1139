"""tracking_env: cooperative UAV/UGV target tracking among occluding buildings (PettingZoo).

Entry points, PettingZoo style::

    import tracking_env
    env = tracking_env.parallel_env()           # the paper's fig6 scenario, parallel API
    aec = tracking_env.env(scenario="fig12")    # the same through PettingZoo's AEC conversion
    vec = tracking_env.vector_env(num_envs=64)  # 64 worlds stepped at once, arrays (B, N, ...)

Both are also registered: ``pettingzoo.make("parallel", "tracking_env/urban_tracking_v0")``
(PettingZoo 1.27 and later; on 1.24-1.26, which have no registry, everything else works).
"""

from __future__ import annotations

from typing import Any

from pettingzoo import AECEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from tracking_env.config import SCENARIOS, Config, ConfigError, make_config
from tracking_env.env import UrbanTrackingEnv
from tracking_env.vector import VectorTrackingEnv

__all__ = [
    "SCENARIOS",
    "CheckedAEC",
    "Config",
    "ConfigError",
    "UrbanTrackingEnv",
    "VectorTrackingEnv",
    "env",
    "make_config",
    "parallel_env",
    "raw_env",
    "vector_env",
]

__version__ = "0.2.0"


def parallel_env(**kwargs: Any) -> UrbanTrackingEnv:
    """The parallel environment; keyword arguments as :class:`UrbanTrackingEnv`."""
    return UrbanTrackingEnv(**kwargs)


def vector_env(num_envs: int = 1, **kwargs: Any) -> VectorTrackingEnv:
    """``num_envs`` worlds stepped at once; keyword arguments as :class:`UrbanTrackingEnv`
    (see :class:`~tracking_env.vector.VectorTrackingEnv`)."""
    return VectorTrackingEnv(num_envs=num_envs, **kwargs)


class CheckedAEC(parallel_to_aec_wrapper):
    """PettingZoo's AEC conversion of :class:`UrbanTrackingEnv` that checks each action when it
    is given, before it is buffered for the joint step.

    PettingZoo's conversion buffers every agent's action and sends them all at the last agent's
    turn; a bad action would then fail there, and again at every later turn, until ``reset()``.
    Here a refused action raises the parallel env's ``ValueError`` at once and leaves the turn
    where it was: the same agent acts again. A done agent's action must be None (a
    ``ValueError`` too, not PettingZoo's bare assertion).
    """

    def __init__(self, parallel_env: UrbanTrackingEnv) -> None:
        super().__init__(parallel_env)
        self._parallel = parallel_env

    def step(self, action: Any) -> None:
        agent = getattr(self, "agent_selection", None)
        if agent is None:
            raise RuntimeError("call reset() before step()")
        if not (self.terminations[agent] or self.truncations[agent]):
            action = self._parallel.check_action(agent, action)
        elif action is not None:
            raise ValueError(f"agent {agent!r} is done: its only action is None, got {action!r}")
        super().step(action)


def raw_env(**kwargs: Any) -> AECEnv:
    """The AEC conversion of :class:`UrbanTrackingEnv` (:class:`CheckedAEC`), without wrappers."""
    return CheckedAEC(UrbanTrackingEnv(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """The AEC environment: :class:`CheckedAEC` under PettingZoo's order-enforcing wrapper, as
    PettingZoo's ``parallel_to_aec`` builds it."""
    return OrderEnforcingWrapper(CheckedAEC(UrbanTrackingEnv(**kwargs)))


try:
    from pettingzoo import register
except ImportError:  # PettingZoo < 1.27 has no registry
    pass
else:
    register("parallel", "tracking_env/urban_tracking_v0", entry_point="tracking_env:parallel_env")
    register("aec", "tracking_env/urban_tracking_v0", entry_point="tracking_env:env")
