"""Shared test settings: rendering runs headless, and what the tests cache or log goes into one
temporary folder per test process, removed when the process exits.

Visibility tables cache in ``TRACKING_ENV_CACHE_DIR`` and stable-baselines3's default logger
makes its folder in ``SB3_LOGDIR`` (else ``SB3-<time>`` in the system's temporary folder on every
``learn``); either variable set by the caller is kept. Under pytest-xdist the workers inherit the
controller's variables, so the whole run shares the controller's folder.
"""

import os
import tempfile

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

_UNSET = [name for name in ("TRACKING_ENV_CACHE_DIR", "SB3_LOGDIR") if name not in os.environ]
if _UNSET:
    _SESSION_FOLDER = tempfile.TemporaryDirectory(prefix="tracking_env_tests_", ignore_cleanup_errors=True)
    for _name, _sub in (("TRACKING_ENV_CACHE_DIR", "tables"), ("SB3_LOGDIR", "sb3")):
        if _name in _UNSET:
            os.environ[_name] = os.path.join(_SESSION_FOLDER.name, _sub)
