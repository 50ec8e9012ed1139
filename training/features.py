"""The feature extractor of the learned policies: a small CNN over agent-centred map views plus
an MLP over the vector.

:class:`TrackingExtractor` reads the tracking env's ``Dict`` observation (``map`` (8, 49, 49),
``vector`` (11,), ``action_mask`` (5,)) and returns ``features_dim`` features per agent:

1. **Agent-centred views.** The map (plus a ninth channel that is 1 inside the grid and 0
   outside) is resampled (``grid_sample``, bilinear, zeros outside the grid) into two square
   views centred on the agent's own position (the vector's normalized north and east):

   - a *local* view, ``view_px`` x ``view_px`` at ``local_radius_cells`` (default 12.5 cells,
     62.5 m: one cell per pixel): the agent's camera footprint and the next few moves;
   - a *global* view, ``view_px`` x ``view_px`` at ``global_radius`` grid half-extents
     (default 2: the whole grid from anywhere inside it), sampled from the map averaged down to
     ``view_px // 2`` cells per side so that no mass falls between samples.

   A UAV's views are turned to its heading (up is ahead, right is starboard), because its
   actions (roll angles) are relative to the heading; a UGV's stay north-up, because its moves
   (N, E, S, W) are absolute. "Belief mass ahead and to the left" then reads the same anywhere
   on the map, which a small network learns far more easily than absolute map positions.

2. **CNN.** Each view goes through its own two strided 3x3 convolutions (9 -> 16 -> 32
   channels, stride 2, ReLU); the two flattened outputs are joined by a linear layer to
   ``cnn_dim`` features.

3. **MLP.** The vector without its ``time`` entry (the elapsed fraction of the episode, left
   out so that a policy trained on short episodes acts the same on long ones; truncation is
   handled by bootstrapping from the terminal observation) and the action mask go through one
   linear layer to ``vector_dim`` features.

The output is the concatenation, ``features_dim = cnn_dim + vector_dim`` (default 128 + 64).
About 0.22 M parameters; on one CPU thread a batched forward pass costs about 0.13 ms per
agent (about 1.4 ms for a team of two, most of it fixed per-call overhead).
"""

from __future__ import annotations

import gymnasium
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn
from torch.nn import functional

from tracking_env.env import VECTOR_FIELDS
from training.extractor_settings import EXTRACTOR_DEFAULTS, check_extractor_settings

_NORTH, _EAST, _COS, _SIN, _IS_UAV, _TIME = (
    VECTOR_FIELDS.index(name) for name in ("north", "east", "cos_heading", "sin_heading", "is_uav", "time")
)


def _conv_stack(channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(channels, 16, kernel_size=3, stride=2),
        nn.ReLU(),
        nn.Conv2d(16, 32, kernel_size=3, stride=2),
        nn.ReLU(),
        nn.Flatten(),
    )


def egocentric_view(
    maps: torch.Tensor, vector: torch.Tensor, radius: float, size: int, rotate_uav: bool = True
) -> torch.Tensor:
    """Resample maps into square views centred on each agent.

    Args:
        maps: (B, C, H, W) map channels, rows northward, columns eastward, covering the grid
            [-1, 1] x [-1, 1] in normalized units (one grid half-extent = 1).
        vector: (B, 11) the observation vectors (normalized north and east, cos and sin of the
            heading, is_uav, …; see :data:`tracking_env.env.VECTOR_FIELDS`).
        radius: half the view's side, in grid half-extents.
        size: the view's side in pixels.
        rotate_uav: turn UAV views to the heading.

    Returns:
        (B, C, size, size): row ``size - 1`` is the far end ahead (north for north-up views),
        column ``size - 1`` the far end to the right (east); zeros outside the grid.
    """
    north, east = vector[:, _NORTH], vector[:, _EAST]
    if rotate_uav:
        uav = vector[:, _IS_UAV]
        cos = uav * vector[:, _COS] + (1.0 - uav)
        sin = uav * vector[:, _SIN]
    else:
        cos, sin = torch.ones_like(north), torch.zeros_like(north)
    # A view pixel at (right u, ahead v) samples the world point own + u * starboard + v * forward,
    # with forward = (cos, sin) and starboard = (-sin, cos) in (north, east); grid_sample's x is
    # east (columns) and y is north (rows).
    theta = torch.stack(
        (
            torch.stack((radius * cos, radius * sin, east), dim=1),
            torch.stack((-radius * sin, radius * cos, north), dim=1),
        ),
        dim=1,
    )
    grid = functional.affine_grid(theta, [maps.shape[0], maps.shape[1], size, size], align_corners=False)
    return functional.grid_sample(maps, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class TrackingExtractor(BaseFeaturesExtractor):
    """Agent-centred CNN + vector MLP features of the tracking env's observations (see the module).

    Args:
        observation_space: the env's ``Dict`` space with ``map`` (C, H, W), ``vector`` (11,) and
            optionally ``action_mask`` (A,).
        cnn_dim: features out of the CNN.
        vector_dim: features out of the vector MLP.
        view_px: side of each view (pixels).
        local_radius_cells: half-side of the local view (grid cells).
        global_radius: half-side of the global view (grid half-extents).

    Raises:
        ValueError: a setting outside :data:`training.extractor_settings.EXTRACTOR_SETTINGS`.
    """

    def __init__(
        self,
        observation_space: gymnasium.spaces.Dict,
        cnn_dim: int = int(EXTRACTOR_DEFAULTS["cnn_dim"]),
        vector_dim: int = int(EXTRACTOR_DEFAULTS["vector_dim"]),
        view_px: int = int(EXTRACTOR_DEFAULTS["view_px"]),
        local_radius_cells: float = EXTRACTOR_DEFAULTS["local_radius_cells"],
        global_radius: float = EXTRACTOR_DEFAULTS["global_radius"],
    ) -> None:
        check_extractor_settings(
            {
                "cnn_dim": cnn_dim,
                "vector_dim": vector_dim,
                "view_px": view_px,
                "local_radius_cells": local_radius_cells,
                "global_radius": global_radius,
            }
        )
        super().__init__(observation_space, features_dim=cnn_dim + vector_dim)
        channels, rows, _ = observation_space["map"].shape
        n_vector = observation_space["vector"].shape[0]
        if n_vector != len(VECTOR_FIELDS):
            raise ValueError(
                f"expected a vector of {len(VECTOR_FIELDS)} entries {VECTOR_FIELDS}, got {n_vector}"
            )
        self.has_mask = "action_mask" in observation_space.spaces
        n_mask = observation_space["action_mask"].shape[0] if self.has_mask else 0
        self.view_px = view_px
        self.local_radius = 2.0 * local_radius_cells / rows
        self.global_radius = global_radius
        self.coarse_cells = max(1, view_px // 2)
        self.local_cnn = _conv_stack(channels + 1)
        self.global_cnn = _conv_stack(channels + 1)
        with torch.no_grad():
            n_flat = self.local_cnn(torch.zeros(1, channels + 1, view_px, view_px)).shape[1]
        self.cnn_head = nn.Sequential(nn.Linear(2 * n_flat, cnn_dim), nn.ReLU())
        self.keep = [i for i in range(n_vector) if i != _TIME]
        self.vector_mlp = nn.Sequential(nn.Linear(len(self.keep) + n_mask, vector_dim), nn.ReLU())

    def views(self, observations: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The (B, C + 1, view_px, view_px) local and global views of a batch."""
        maps, vector = observations["map"], observations["vector"]
        inside = torch.ones_like(maps[:, :1])
        full = torch.cat((maps, inside), dim=1)
        local = egocentric_view(full, vector, self.local_radius, self.view_px)
        coarse = functional.adaptive_avg_pool2d(full, self.coarse_cells)
        return local, egocentric_view(coarse, vector, self.global_radius, self.view_px)

    def stacked_views(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """The (B, 2, C + 1, view_px, view_px) local and global views of a batch, stacked as
        :func:`training.view_cache.cache_views` stores them in a rollout buffer's ``map``."""
        return torch.stack(self.views(observations), dim=1)

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, features_dim) features of a batch of observations.

        ``observations["map"]`` is the (B, C, H, W) maps, or the (B, 2, C + 1, view_px,
        view_px) views :meth:`stacked_views` made of them (a rollout resampled once per update,
        :mod:`training.view_cache`).
        """
        maps = observations["map"]
        if maps.dim() == 5:
            local, wide = maps[:, 0], maps[:, 1]
        else:
            local, wide = self.views(observations)
        cnn = self.cnn_head(torch.cat((self.local_cnn(local), self.global_cnn(wide)), dim=1))
        parts = [observations["vector"][:, self.keep]]
        if self.has_mask:
            parts.append(observations["action_mask"].float())
        return torch.cat((cnn, self.vector_mlp(torch.cat(parts, dim=1))), dim=1)
