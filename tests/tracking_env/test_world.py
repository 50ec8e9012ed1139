"""The batch-first core: the fused vehicle kernel, batches of worlds and their B = 1 views."""

from __future__ import annotations

import math

import numpy as np

from tracking_env.config import make_config
from tracking_env.world import Streams, World, merge


def _world(**overrides: object) -> World:
    """A fig12 world with the stock free-space UGV, the one the fused team kernel moves."""
    return World.from_config(make_config("fig12", ugv={"motion": "free"}, **overrides))


def test_team_kernel_moves_as_each_dynamics_advance() -> None:
    world = _world(n_uav=2, n_ugv=2)
    rng = np.random.default_rng(0)
    streams = Streams.from_seed(1)
    vehicles = np.zeros((6, 4, 6))
    for b in range(6):
        for i, kind in enumerate(world.kinds):
            row = world.dynamics[kind].sample_start(streams.starts, world.city)
            vehicles[b, i, : row.size] = row
    actions = rng.integers(0, 5, size=(6, 4))
    team = world._team
    assert team is not None
    masks = team.masks(vehicles)
    moved, blocked = team.advance(vehicles, actions, masks)
    for b in range(6):
        for i, kind in enumerate(world.kinds):
            dynamics = world.dynamics[kind]
            width = len(dynamics.STATE_FIELDS)
            state = vehicles[b, i, :width].copy()
            assert masks[b, i, : dynamics.n_actions].tolist() == dynamics.action_mask(state).tolist()
            expected, masked = dynamics.advance(state, int(actions[b, i]), world.config.dt_s)
            np.testing.assert_allclose(moved[b, i, :width], expected, rtol=0, atol=1e-9)
            assert blocked[b, i] == masked
            assert not moved[b, i, width:].any()


def test_other_dynamics_go_kind_by_kind_to_the_same_states() -> None:
    fused, by_kind = _world(n_uav=1, n_ugv=2), _world(n_uav=1, n_ugv=2)
    object.__setattr__(by_kind, "_team", None)
    a, _ = fused.reset_batch([Streams.from_seed(s) for s in (3, 4)])
    b, _ = by_kind.reset_batch([Streams.from_seed(s) for s in (3, 4)])
    np.testing.assert_array_equal(a.vehicles, b.vehicles)
    np.testing.assert_array_equal(fused.legal_moves(a.vehicles), by_kind.legal_moves(b.vehicles))
    actions = np.array([[0, 1, 2], [4, 3, 0]])
    moved_a, blocked_a = fused._team.advance(a.vehicles, actions, fused.legal_moves(a.vehicles))  # type: ignore[union-attr]
    moved_b, blocked_b = by_kind._advance_by_kind(b.vehicles, actions, None)
    np.testing.assert_allclose(moved_a, moved_b, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(blocked_a, blocked_b)


def test_world_step_is_world_b_of_the_batch() -> None:
    world = _world(n_uav=1, n_ugv=1)
    seeds = (7, 8, 9)
    singles = []
    for s in seeds:
        streams = Streams.from_seed(s)
        singles.append((world.reset(streams), streams))
    batch_streams = [Streams.from_seed(s) for s in seeds]
    batch, events = world.reset_batch(batch_streams)
    actions = np.array([[1, 2], [3, 4], [0, 0]])
    for _ in range(3):
        batch, events = world.step_batch(batch, actions, batch_streams)
        for b, ((state, _), streams) in enumerate(singles):
            state, step_events = world.step(state, actions[b].tolist(), streams)
            singles[b] = ((state, step_events), streams)
            view, view_events = world.view(batch, events, b)
            assert view.step == state.step
            np.testing.assert_array_equal(view.belief, state.belief)
            for x, y in zip(view.vehicles, state.vehicles, strict=True):
                np.testing.assert_array_equal(x, y)
            assert view.target == state.target
            assert view_events.joint_pd == step_events.joint_pd
            np.testing.assert_array_equal(view_events.pd_maps, step_events.pd_maps)


def test_take_and_merge_rebuild_the_batch() -> None:
    world = _world()
    batch, events = world.reset_batch([Streams.from_seed(s) for s in range(5)])
    odd, even = np.array([1, 3]), np.array([0, 2, 4])
    parts = [(odd, batch.take(odd), events.take(odd)), (even, batch.take(even), events.take(even))]
    whole, whole_events = merge(5, parts)
    for name in batch.__dataclass_fields__:
        x, y = getattr(batch, name), getattr(whole, name)
        if name == "target":
            assert whole.targets == batch.targets
            for field in x.__dataclass_fields__:
                np.testing.assert_array_equal(getattr(x, field), getattr(y, field))
        else:
            assert np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y
    assert whole_events.reports == events.reports
    np.testing.assert_array_equal(whole_events.pd_maps, events.pd_maps)


def test_captured_measures_every_ugv_against_its_own_target() -> None:
    world = _world(n_uav=1, n_ugv=2, capture_radius_m=5.0)
    batch, _ = world.reset_batch([Streams.from_seed(s) for s in (0, 1)])
    vehicles = batch.vehicles.copy()
    vehicles[0, 2, :2] = batch.target_position[0] + (3.0, 4.0)  # exactly 5 m: captured
    vehicles[1, 1, :2] = batch.target_position[1] + (3.0, 4.0 + 1e-6)
    vehicles[1, 2, :2] = batch.target_position[1] + (30.0, 0.0)
    vehicles[1, 0, :2] = batch.target_position[1]  # a UAV does not capture
    moved = type(batch)(
        **{**{k: getattr(batch, k) for k in batch.__dataclass_fields__}, "vehicles": vehicles}
    )
    assert world.captured(moved).tolist() == [True, False]
    assert math.hypot(3.0, 4.0) == 5.0
