"""Convert a stable-baselines3 PPO / MaskablePPO zip you trust into our model format.

Usage::

    python -m training.convert --trust runs/old/model.zip runs/old

SB3 loads its zips by unpickling, which runs any code a crafted file carries: ``--trust`` says
that you would run this file as a program (you trained it, or its source is yours). The model
directory receives ``policy.json`` and ``policy.safetensors`` (:mod:`training.model_format`;
the training record comes from a ``run.json`` beside the zip, when there is one);
from then on ``--policy learned:DIR`` loads it without running code. The directory may hold
other files (the zip itself, say): they are left alone. An entry of either name is never
overwritten, also one that appears while the conversion runs: the two files are written into a
hidden folder inside the directory and then hard-linked in under their names, which fails rather
than replace anything.

The conversion checks itself: the converted policy must give bit-identical action
probabilities to the SB3 one on a seeded batch of observations drawn from the observation
space (all actions legal), else nothing is kept (nor a directory it created).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from baselines.outputs import NO_SPACE
from baselines.signals import exit_code, exit_quietly_on_signals, signal_name, sigterm_as_interrupt
from tracking_env.safe_files import read_json_file
from training.extra import require_training_extra
from training.policy import SETTINGS_FILE, WEIGHTS_FILE

#: Largest ``run.json`` read beside the zip (a run's record is tens of kB).
MAX_RUN_RECORD_BYTES = 16 << 20


def action_probabilities(policy: Any, observations: dict[str, np.ndarray]) -> Any:
    """(B, A) float32 action probabilities of an SB3 policy for a batch (masks from ``action_mask``)."""
    import torch
    from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

    with torch.no_grad():
        obs_tensor, _ = policy.obs_to_tensor(observations)
        if isinstance(policy, MaskableActorCriticPolicy):
            masks = observations["action_mask"].astype(bool)
            return policy.get_distribution(obs_tensor, action_masks=masks).distribution.probs
        return policy.get_distribution(obs_tensor).distribution.probs


def sample_batch(space: Any, size: int, seed: int) -> dict[str, np.ndarray]:
    """``size`` observations drawn from a ``Dict`` space (seeded), every action legal."""
    space.seed(seed)
    samples = [space.sample() for _ in range(size)]
    batch = {key: np.stack([s[key] for s in samples]) for key in space.spaces}
    if "action_mask" in batch:
        batch["action_mask"] = np.ones_like(batch["action_mask"])
    return batch


def convert(zip_path: Path, directory: Path, batch: int = 64, seed: int = 0) -> dict[str, Any]:
    """Convert a trusted SB3 zip into ``directory`` and check it; returns the check's figures.

    Raises:
        FileExistsError: ``directory`` holds (or comes to hold while this runs) an entry named
            ``policy.json`` or ``policy.safetensors``; nothing of it is touched.
        ValueError: the converted policy's probabilities differ (nothing is kept).
    """
    from training import model_format

    names = (WEIGHTS_FILE, SETTINGS_FILE)
    taken = [name for name in names if os.path.lexists(directory / name)]
    if taken:
        raise FileExistsError(f"{directory} already holds {taken}: choose another directory")
    model = model_format.load_trusted_sb3_zip(zip_path)
    training = {
        "converted_from": zip_path.name,
        "timesteps_trained": int(model.num_timesteps),
        "seed": model.seed,
    }
    run_json = zip_path.parent / "run.json"
    if run_json.is_file():
        run = read_json_file(run_json, MAX_RUN_RECORD_BYTES, "run record")
        keep = ("command", "algo", "seed", "timesteps", "scenarios", "overrides")
        training.update({key: run[key] for key in keep if isinstance(run, dict) and key in run})
    created = [p for p in (directory, *directory.parents) if not p.exists()]
    directory.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".tracking-env-convert-", dir=directory))
    placed: list[tuple[Path, os.stat_result]] = []
    try:
        model_format.save_policy(model.policy, staging, training=training)
        loaded, _ = model_format.load_policy(staging)
        observations = sample_batch(model.observation_space, batch, seed)
        before = action_probabilities(model.policy, observations)
        after = action_probabilities(loaded, observations)
        if not bool((before == after).all()):
            raise ValueError(
                f"the converted policy's action probabilities differ from {zip_path}'s: nothing kept"
            )
        for name in names:
            placed.append((directory / name, _link_new(staging / name, directory / name)))
    except BaseException:
        for path, made in placed:
            with contextlib.suppress(OSError):
                if os.path.samestat(os.stat(path, follow_symlinks=False), made):
                    path.unlink()
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if len(placed) < len(names):
            for path in created:  # innermost first; only while empty
                try:
                    path.rmdir()
                except OSError:
                    break
    return {"observations": batch, "actions": int(before.shape[1])}


def _link_new(source: Path, target: Path) -> os.stat_result:
    """Give ``source`` the second name ``target``, which must not exist (never replaced); returns
    the new file's status (to recognise it later).

    Raises:
        FileExistsError: something is at ``target``.
    """
    try:
        os.link(source, target)
        return os.stat(target, follow_symlinks=False)
    except FileExistsError:
        raise FileExistsError(
            f"{target} appeared during the conversion: it is left as it is, and nothing was kept"
        ) from None
    except OSError:  # a file system without hard links: an exclusive create and a copy
        try:
            with source.open("rb") as src, target.open("xb") as dst:
                shutil.copyfileobj(src, dst)
                return os.fstat(dst.fileno())
        except FileExistsError:
            raise FileExistsError(
                f"{target} appeared during the conversion: it is left as it is, and nothing was kept"
            ) from None


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI: 0; 2 on a bad argument or a refused file; 1 when the disk filled; 130 on Ctrl-C,
    143 on SIGTERM (nothing kept in each case, one line said)."""
    parser = argparse.ArgumentParser(prog="python -m training.convert", description=__doc__.split("\n")[0])
    parser.add_argument("zip", type=Path, help="the stable-baselines3 .zip")
    parser.add_argument("directory", type=Path, help="the model directory to write (created if missing)")
    parser.add_argument(
        "--trust",
        action="store_true",
        help="required: the zip is yours or from a source you trust (SB3 unpickles it, which runs its code)",
    )
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if not args.trust:
        parser.error(
            f"{args.zip} would be unpickled, which runs any code it carries: pass --trust only if you would "
            "run it as a program"
        )
    if not args.zip.is_file():
        parser.error(f"no file at {args.zip}")
    try:
        with sigterm_as_interrupt():
            require_training_extra("converting a model")
            figures = convert(args.zip, args.directory)
    except KeyboardInterrupt as interrupt:
        print(f"stopped by {signal_name(interrupt)}: nothing kept in {args.directory}", file=sys.stderr)
        return exit_code(interrupt)
    except OSError as err:
        if err.errno in NO_SPACE:
            print(
                f"no space left on the device writing {err.filename or args.directory}: nothing kept",
                file=sys.stderr,
            )
            return 1
        parser.error(str(err))
    except ValueError as err:
        parser.error(str(err))
    print(
        f"converted {args.zip} into {args.directory}/ ({SETTINGS_FILE}, {WEIGHTS_FILE}); action probabilities "
        f"bit-identical on {figures['observations']} observations"
    )
    return 0


if __name__ == "__main__":
    code = main()
    exit_quietly_on_signals("the conversion had ended")
    raise SystemExit(code)
