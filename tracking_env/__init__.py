"""tracking_env: cooperative UAV/UGV target tracking among occluding buildings (PettingZoo).

Entry points, PettingZoo style::

    import tracking_env
    env = tracking_env.parallel_env()           # the paper's fig6 scenario, parallel API
    aec = tracking_env.env(scenario="fig12")    # the same through PettingZoo's AEC conversion

Both are also registered: ``pettingzoo.make("parallel", "tracking_env/urban_tracking_v0")``.
"""

from __future__ import annotations

from typing import Any

from pettingzoo import AECEnv, register
from pettingzoo.utils.conversions import parallel_to_aec, parallel_to_aec_wrapper

from tracking_env.config import SCENARIOS, Config, ConfigError, make_config
from tracking_env.env import UrbanTrackingEnv

__all__ = [
    "SCENARIOS",
    "Config",
    "ConfigError",
    "UrbanTrackingEnv",
    "env",
    "make_config",
    "parallel_env",
    "raw_env",
]

__version__ = "0.1.0"


def parallel_env(**kwargs: Any) -> UrbanTrackingEnv:
    """The parallel environment; keyword arguments as :class:`UrbanTrackingEnv`."""
    return UrbanTrackingEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv:
    """The AEC conversion of :class:`UrbanTrackingEnv`, without wrappers."""
    return parallel_to_aec_wrapper(UrbanTrackingEnv(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """The AEC environment: PettingZoo's ``parallel_to_aec`` with its order-enforcing wrapper."""
    return parallel_to_aec(UrbanTrackingEnv(**kwargs))


register("parallel", "tracking_env/urban_tracking_v0", entry_point="tracking_env:parallel_env")
register("aec", "tracking_env/urban_tracking_v0", entry_point="tracking_env:env")
