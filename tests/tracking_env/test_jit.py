"""Where numba's kernel cache goes, what happens when it is damaged, and installs without one.

The subprocess tests start fresh interpreters, since the cache folder is decided at import.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import stat
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numba
import pytest
from numba.core.caching import _CacheLocator

import tracking_env
from tracking_env import visibility
from tracking_env._jit import KERNEL_CACHE_DIR, choose_cache_dir, is_private_dir, jit

PACKAGE_DIR = Path(tracking_env.__file__).resolve().parent
ROOT = PACKAGE_DIR.parent
# Compiles one small kernel and reports where numba cached it and whether it was a cache hit.
SMALL_KERNEL = """
import json, numpy as np
from tracking_env import visibility
values = np.array([3.0, 1.0, 2.0])
visibility._sort_prefix(values, 3)
assert values.tolist() == [1.0, 2.0, 3.0]
stats = visibility._sort_prefix.stats
print(json.dumps({"dir": stats.cache_path, "hits": sum(stats.cache_hits.values()),
                  "misses": sum(stats.cache_misses.values())}))
"""


def _run(code: str, env: dict[str, str], cwd: Path = ROOT, user: list[str] | None = None) -> dict:
    result = subprocess.run(
        [*(user or []), sys.executable, "-c", code],
        env=env,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return {**json.loads(result.stdout.strip().splitlines()[-1]), "stderr": result.stderr}


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "TRACKING_ENV_"))}
    env.pop("XDG_CACHE_HOME", None)
    return {**env, "PYTHONPATH": str(ROOT), "PYTHONDONTWRITEBYTECODE": "1", **extra}


@pytest.fixture
def numba_dir(tmp_path: Path) -> tuple[dict[str, str], Path]:
    """An environment with NUMBA_CACHE_DIR in tmp_path, and the folder numba uses inside it."""
    subpath = _CacheLocator.get_suitable_cache_subpath(str(PACKAGE_DIR / "visibility.py"))
    return _clean_env(NUMBA_CACHE_DIR=str(tmp_path / "numba")), tmp_path / "numba" / subpath


def test_the_first_private_writable_candidate_is_chosen(tmp_path: Path) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    group_writable = tmp_path / "group"
    group_writable.mkdir()
    group_writable.chmod(0o770)
    fresh = tmp_path / "new" / "kernels"
    assert choose_cache_dir([a_file, a_file / "below", shared, group_writable, fresh]) == fresh
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o700
    assert stat.S_IMODE(shared.stat().st_mode) == 0o777  # never changed
    assert choose_cache_dir([a_file, shared]) is None
    assert is_private_dir(fresh) and not is_private_dir(shared) and not is_private_dir(a_file)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="chown needs root")
def test_a_folder_owned_by_someone_else_is_not_used(tmp_path: Path) -> None:
    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o700)
    os.chown(theirs, 65534, 65534)
    assert not is_private_dir(theirs)
    assert choose_cache_dir([theirs]) is None


def test_this_checkout_caches_beside_the_sources() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        pytest.skip("NUMBA_CACHE_DIR is set")
    if is_private_dir(PACKAGE_DIR / "__pycache__"):
        assert KERNEL_CACHE_DIR == PACKAGE_DIR / "__pycache__"
        assert visibility._sort_prefix.stats.cache_path == str(KERNEL_CACHE_DIR)


@pytest.mark.parametrize("xdg", ["", "relative/cache"])
def test_an_empty_or_relative_xdg_cache_home_never_gives_a_relative_cache(
    xdg: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from tracking_env import _numba_cache
    from tracking_env._jit import candidate_cache_dirs

    monkeypatch.setenv("XDG_CACHE_HOME", xdg)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert _numba_cache.user_cache_root() == tmp_path / ".cache" / "numba"
    monkeypatch.setattr(numba.config, "CACHE_DIR", "relative/numba")
    candidates = candidate_cache_dirs(PACKAGE_DIR)
    assert candidates and all(path.is_absolute() for path in candidates)
    assert candidates[-1].parent == tmp_path / ".cache" / "numba"


def test_jit_owns_the_cache_option() -> None:
    with pytest.raises(TypeError, match="drop the cache option"):
        jit(cache=True)
    double = jit(lambda x: 2 * x)
    assert double(21) == 42


def test_corrupt_kernel_cache_files_are_recompiled_and_replaced(numba_dir: tuple[dict, Path]) -> None:
    env, folder = numba_dir
    first = _run(SMALL_KERNEL, env)
    assert (first["dir"], first["hits"], first["misses"]) == (str(folder), 0, 1)
    (index,) = folder.glob("visibility._sort_prefix-*.nbi")
    (data,) = folder.glob("visibility._sort_prefix-*.nbc")
    # A truncated index (numba raises EOFError), then garbage in the index and in the data
    # file (UnpicklingError): each run recompiles and replaces them, and the last run hits.
    for target, damage in [(index, b""), (index, b"\x80\x04garbage"), (data, b"\x80\x04garbage")]:
        target.write_bytes(damage)
        run = _run(SMALL_KERNEL, env)
        assert (run["hits"], run["misses"]) == (0, 1), run["stderr"]
        assert "unreadable" in run["stderr"]
    again = _run(SMALL_KERNEL, env)
    assert (again["hits"], again["misses"]) == (1, 0), again["stderr"]
    assert "unreadable" not in again["stderr"]


# Runs every belief kernel on the paper's map, on a spread belief and on a peaked one whose
# tails the floor lifts, and an episode of the env, and reports digests of the results and
# whether the kernels came from the cache.
BELIEF_KERNELS = """
import hashlib, json, numpy as np
import tracking_env
from tracking_env import belief
from tracking_env.city import build_city
from tracking_env.config import make_config
config = make_config("fig9")
filt = belief.BeliefFilter.from_config(config, build_city(config))
rng = np.random.default_rng(0)
digest = lambda x: hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest()
out = {}
for name, power in (("spread", 1), ("peaked", 60)):
    b = rng.random(filt.shape) ** power * filt.free[None]
    b /= b.sum()
    likelihood = rng.random(filt.shape[1:])
    out.update({f"{name} predict": digest(filt.predict(b, 2)), f"{name} many": digest(filt.predict_many(b, 3)),
                f"{name} update": digest(filt.update(b, likelihood)[0]),
                f"{name} predict_update": digest(filt.predict_update(b, likelihood)[0])})
env = tracking_env.parallel_env(scenario="fig6", duration_s=40)
env.reset(seed=1)
rewards, beliefs = [], []
while env.agents:
    _, reward, _, _, _ = env.step({a: 2 if a.startswith("uav") else 0 for a in env.agents})
    rewards.append(list(reward.values()))
    beliefs.append(digest(env.team_knowledge().belief))
out["episode"] = [digest(np.array(rewards)), digest(np.array(beliefs))]
print(json.dumps({**out, "hits": sum(belief._predict_update_worlds.stats.cache_hits.values())}))
"""


def test_cold_compiled_and_cached_kernels_compute_the_same_numbers(tmp_path: Path) -> None:
    # Fused multiply-adds, and sums the compiler was free to reorder, came out differently when
    # numba compiled the kernels in-process (inlining one into another) and when it loaded each
    # from its cache: the same seed gave different beliefs, a unit in the last place apart, and so
    # different episodes, in a process that compiled the kernels and one that loaded them. A
    # cache holding only some of them (the filter's inner kernels, not the step's) is the third case.
    env = _clean_env(NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    cold = _run(BELIEF_KERNELS, env)
    warm = _run(BELIEF_KERNELS, env)
    for entry in (tmp_path / "numba").rglob("belief.*"):
        entry.unlink()
    mixed = _run(BELIEF_KERNELS, env)
    assert (cold.pop("hits"), warm.pop("hits"), mixed.pop("hits")) == (0, 1, 0)
    for run in (cold, warm, mixed):
        run.pop("stderr")
    assert cold == warm == mixed


class _Payload:
    """Unpickling this creates a file: what a planted cache file could do."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple:
        return (open, (self.marker, "w"))


def test_a_kernel_cache_folder_others_can_write_is_never_read(
    numba_dir: tuple[dict, Path], tmp_path: Path
) -> None:
    env, folder = numba_dir
    assert _run(SMALL_KERNEL, env)["dir"] == str(folder)
    marker = tmp_path / "payload_ran"
    for index in folder.glob("*.nbi"):
        index.write_bytes(pickle.dumps(numba.__version__) + pickle.dumps(_Payload(marker)))
    folder.chmod(0o777)
    run = _run(SMALL_KERNEL, env)
    assert not marker.exists()
    assert run["dir"] != str(folder)


@pytest.fixture
def read_only_copy() -> Iterator[Path]:
    """The package copied to a folder everyone can read and no one can write."""
    base = Path(tempfile.mkdtemp(prefix="tracking_env_ro_"))
    shutil.copytree(PACKAGE_DIR, base / "tracking_env", ignore=shutil.ignore_patterns("__pycache__"))
    for path in [base, *base.rglob("*")]:
        path.chmod(0o555 if path.is_dir() else 0o444)
    yield base
    for path in [base, *base.rglob("*")]:
        path.chmod(0o755)
    shutil.rmtree(base)


def test_a_read_only_install_without_a_home_imports_and_runs(read_only_copy: Path, tmp_path: Path) -> None:
    """Read-only sources, no home, an empty ``XDG_CACHE_HOME``: no cache anywhere, and nothing
    written into the (writable) folder the process starts in."""
    user: list[str] = []
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            pytest.skip("running as root without setpriv to drop to an unprivileged user")
        user = [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups", "--"]
        probe = subprocess.run(
            [*user, sys.executable, "-c", "import numba, pettingzoo, shapely"],
            env=_clean_env(HOME="/nonexistent"),
            cwd="/",
            capture_output=True,
            timeout=120,
        )
        if probe.returncode != 0:
            pytest.skip(
                "this Python environment is not readable by the unprivileged user (a private venv folder)"
            )
    code = """
import json, warnings
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as caught:
    import tracking_env, tracking_env._jit
    env = tracking_env.parallel_env()
    env.reset(seed=0)
    for _ in range(3):
        env.step({agent: 0 for agent in env.agents})
print(json.dumps({"kernels": str(tracking_env._jit.KERNEL_CACHE_DIR),
                  "file": tracking_env.__file__,
                  "warnings": [str(w.message) for w in caught]}))
"""
    env = _clean_env(HOME="/nonexistent", PYTHONPATH=str(read_only_copy), XDG_CACHE_HOME="")
    start_in = tmp_path / "anywhere"
    start_in.mkdir(mode=0o777)
    start_in.chmod(0o777)
    run = _run(code, env, cwd=start_in, user=user)
    assert run["file"].startswith(str(read_only_copy))
    assert run["kernels"] == "None"
    assert not (read_only_copy / "tracking_env" / "__pycache__").exists()
    assert list(start_in.iterdir()) == []
    (message,) = [m for m in run["warnings"] if "line-of-sight" in m]
    assert "/nonexistent/.cache/tracking_env" in message and "TRACKING_ENV_CACHE_DIR" in message


def test_a_numba_without_the_expected_cache_internals_runs_uncached(tmp_path: Path) -> None:
    # A numba release that moves its caching internals must not break the import: the package
    # warns once and compiles its kernels afresh.
    code = (
        "import json, warnings\n"
        "import numba.core.caching\n"
        "del numba.core.caching._SourceFileBackedLocatorMixin\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    import tracking_env, tracking_env._jit\n"
        + SMALL_KERNEL.replace(
            "print(json.dumps({",
            "print(json.dumps({'kernels': str(tracking_env._jit.KERNEL_CACHE_DIR), "
            "'warned': [str(w.message) for w in caught], ",
        )
    )
    report = _run(code, _clean_env(TRACKING_ENV_CACHE_DIR=str(tmp_path / "tables")))
    assert report["kernels"] == "None"
    assert report["hits"] == 0 and report["dir"] is None
    assert any("cache internals are not the expected ones" in message for message in report["warned"])
