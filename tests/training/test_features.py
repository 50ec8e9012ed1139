"""The feature extractor: agent-centred views land where the geometry says, the output shape."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import tracking_env
from tracking_env.env import VECTOR_FIELDS
from training.features import TrackingExtractor, egocentric_view

# A 25-pixel view of half-side 12.5 cells has one cell per pixel; the agent is pixel (12, 12).
LOCAL = 12.5 / 24.5
CENTRE = 12


def vector(north: float = 0.0, east: float = 0.0, heading_deg: float = 0.0, uav: bool = True) -> torch.Tensor:
    v = torch.zeros(1, len(VECTOR_FIELDS))
    v[0, VECTOR_FIELDS.index("north")] = north
    v[0, VECTOR_FIELDS.index("east")] = east
    v[0, VECTOR_FIELDS.index("cos_heading")] = float(np.cos(np.radians(heading_deg)))
    v[0, VECTOR_FIELDS.index("sin_heading")] = float(np.sin(np.radians(heading_deg)))
    v[0, VECTOR_FIELDS.index("is_uav" if uav else "is_ugv")] = 1.0
    return v


def hot(row: int, col: int) -> torch.Tensor:
    maps = torch.zeros(1, 1, 49, 49)
    maps[0, 0, row, col] = 1.0
    return maps


def peak(view: torch.Tensor) -> tuple[int, int]:
    r, c = np.unravel_index(int(view[0, 0].argmax()), view.shape[-2:])
    return int(r), int(c)


@pytest.mark.parametrize(
    ("heading_deg", "uav", "expected"),
    [
        (0.0, True, (CENTRE + 5, CENTRE)),  # heading north: the cell is straight ahead
        (90.0, True, (CENTRE, CENTRE - 5)),  # heading east: north is to port (left)
        (180.0, True, (CENTRE - 5, CENTRE)),  # heading south: north is behind
        (90.0, False, (CENTRE + 5, CENTRE)),  # a UGV's view stays north-up whatever its heading
    ],
)
def test_a_cell_five_north_of_the_agent_lands_where_the_heading_puts_it(
    heading_deg: float, uav: bool, expected: tuple[int, int]
) -> None:
    # The agent at the centre cell (24, 24) = the origin; the hot cell 5 cells (25 m) north.
    view = egocentric_view(hot(29, 24), vector(heading_deg=heading_deg, uav=uav), LOCAL, 25)
    assert peak(view) == expected
    assert float(view[0, 0].max()) == pytest.approx(1.0, abs=1e-5)


def test_views_follow_the_agent_position() -> None:
    # The agent at north 10 cells, east -6 cells (normalized by the 24.5-cell half-extent);
    # the hot cell at its own position shows in the centre pixel.
    north, east = 10.0 / 24.5, -6.0 / 24.5
    view = egocentric_view(hot(24 + 10, 24 - 6), vector(north, east), LOCAL, 25)
    assert peak(view) == (CENTRE, CENTRE)
    # Outside the grid the view is zero: an agent at the south-west corner sees nothing
    # south or west of it.
    corner = egocentric_view(torch.ones(1, 1, 49, 49), vector(-1.0, -1.0), LOCAL, 25)
    assert float(corner[0, 0, : CENTRE - 1].sum()) == 0.0
    assert float(corner[0, 0, CENTRE + 1 :, CENTRE + 1 :].min()) == pytest.approx(1.0)


def test_extractor_output_and_the_ignored_time_entry() -> None:
    env = tracking_env.parallel_env(observation="dict", scenario="fig9")
    obs, _ = env.reset(seed=0)
    space = env.observation_space("uav_0")
    extractor = TrackingExtractor(space)
    assert extractor.features_dim == 192
    batch = {k: torch.as_tensor(np.stack([obs[a][k] for a in env.agents])).float() for k in space.spaces}
    features = extractor(batch)
    assert features.shape == (2, 192)
    later = {k: v.clone() for k, v in batch.items()}
    later["vector"][:, VECTOR_FIELDS.index("time")] = 0.7
    torch.testing.assert_close(extractor(later), features)
    moved = {k: v.clone() for k, v in batch.items()}
    moved["vector"][:, VECTOR_FIELDS.index("north")] += 0.3
    assert not torch.allclose(extractor(moved), features)
