"""The agent-centred views of a rollout, resampled once per update instead of in every pass.

:class:`training.features.TrackingExtractor` resamples each observation's map into its two
agent-centred views (a bilinear ``grid_sample`` and an average pooling) on every forward pass.
PPO's update runs ``n_epochs`` forward and backward passes over the whole rollout (and the KL
anchor of :mod:`training.anchor` two more), so every stored map was resampled ``n_epochs`` to
``n_epochs + 2`` times per update, and the resampling was about half of each pass. The views are
a fixed function of the observation (no weights), so :class:`CachedViewsMixin` resamples the
rollout once, before the update, and stores the views in place of the maps: the buffer's
``map`` entry becomes ``(n_steps, n_envs, 2, C + 1, px, px)`` (local and global view), which
``TrackingExtractor`` reads as views instead of resampling (a 5-D ``map`` batch). The buffer is
reallocated with maps at the next rollout. The mini-batches, the gradients and the trained
weights are those of resampling in every pass; only the time changes.
"""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import DictRolloutBuffer

#: Observations resampled per call when the views are cached (bounds the scratch memory).
CHUNK_ROWS = 256


def cache_views(buffer: DictRolloutBuffer, extractor: torch.nn.Module) -> bool:
    """Replace the filled ``buffer``'s maps by ``extractor.stacked_views`` of them, in place.

    Args:
        buffer: a full dict rollout buffer not yet flattened by ``get``, its ``map`` entry
            ``(n_steps, n_envs, C, H, W)`` float32 and ``vector`` ``(n_steps, n_envs, 11)``.
        extractor: a :class:`training.features.TrackingExtractor`.

    Returns:
        Whether the views were cached: False (and the buffer left as it was) when the buffer
        is already flattened, already holds views, or the extractor has no ``stacked_views``.
    """
    maps = buffer.observations.get("map")
    if buffer.generator_ready or maps is None or maps.ndim != 5 or not hasattr(extractor, "stacked_views"):
        return False
    n_steps, n_envs = maps.shape[:2]
    flat_maps = maps.reshape(n_steps * n_envs, *maps.shape[2:])
    flat_vectors = buffer.observations["vector"].reshape(n_steps * n_envs, -1)
    views = None
    with torch.no_grad():
        for start in range(0, len(flat_maps), CHUNK_ROWS):
            rows = slice(start, start + CHUNK_ROWS)
            chunk = extractor.stacked_views(
                {"map": torch.from_numpy(flat_maps[rows]), "vector": torch.from_numpy(flat_vectors[rows])}
            ).numpy()
            if views is None:
                views = np.empty((len(flat_maps), *chunk.shape[1:]), dtype=np.float32)
            views[rows] = chunk
    buffer.observations["map"] = views.reshape(n_steps, n_envs, *views.shape[1:])
    return True


class CachedViewsMixin:
    """PPO's ``train`` on a rollout whose maps were resampled into views once (see the module)."""

    def train(self) -> None:
        cache_views(self.rollout_buffer, self.policy.features_extractor)
        super().train()


def with_cached_views(algorithm: type[BaseAlgorithm]) -> type[BaseAlgorithm]:
    """The subclass of ``algorithm`` (SB3's PPO or sb3-contrib's MaskablePPO) with :class:`CachedViewsMixin`."""
    return type(f"CachedViews{algorithm.__name__}", (CachedViewsMixin, algorithm), {})
