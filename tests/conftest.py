"""Shared test settings: rendering runs headless, and visibility tables cache in a temporary folder."""

import os
import tempfile

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("TRACKING_ENV_CACHE_DIR", tempfile.mkdtemp(prefix="tracking_env_cache_"))
