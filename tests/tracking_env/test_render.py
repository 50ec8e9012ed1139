"""The renderer: what a frame shows where, that it only reads the simulation, the window, videos."""

import sys
from dataclasses import replace

import imageio.v3 as iio
import numpy as np
import pytest

import tracking_env
from tracking_env.render import (
    BELIEF_DECADES,
    BUILDING_HIGH_COLOUR,
    STREET_COLOUR,
    TARGET_COLOUR,
    UAV_COLOURS,
    UGV_COLOURS,
    Renderer,
    height_ramp_top,
    record_episode,
    save_video,
)

SIZE = 640


def first_valid_actions(observations: dict) -> dict:
    """The lowest unmasked action of every agent (UAV: hardest left roll; UGV: stay)."""
    return {agent: int(np.flatnonzero(obs["action_mask"])[0]) for agent, obs in observations.items()}


def pixel(frame: np.ndarray, renderer: Renderer, north: float, east: float) -> tuple[int, ...]:
    x, y = np.floor(renderer.to_pixels(np.array([north, east]))).astype(int)
    return tuple(int(v) for v in frame[y, x])


def far_from_drawn_items(env, north: float, east: float, margin_m: float = 4.0) -> bool:
    """The point is clear of every vehicle marker, label, footprint outline and the target."""
    state, config = env.world_state, env.config
    point = np.array([north, east])
    for kind, vehicle in zip(env.world.kinds, state.vehicles, strict=True):
        offset = point - env.world.dynamics[kind].position(vehicle)
        if np.hypot(*offset) < 25.0:
            return False
        if kind == "uav" and abs(np.hypot(*offset) - config.uav.footprint_radius_m) < margin_m:
            return False
        if kind == "ugv" and abs(np.max(np.abs(offset)) - config.ugv.footprint_side_m / 2) < margin_m:
            return False
    return np.hypot(*(point - np.asarray(state.target.position))) > 10.0


def test_transform_puts_north_up_and_the_map_centred() -> None:
    env = tracking_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    renderer = Renderer(env.world, "rgb_array")
    # 245 m square grid under the header: the map is map_px wide, centred left to right.
    map_px = round(245.0 * renderer.px_per_m)
    assert renderer.px_per_m == pytest.approx((SIZE - renderer.header_px) / 245.0, rel=1e-2)
    centre = renderer.to_pixels(np.array([0.0, 0.0]))
    assert centre[0] == pytest.approx(SIZE / 2, abs=1.0)
    assert centre[1] == pytest.approx(renderer.header_px + (SIZE - renderer.header_px) / 2, abs=1.0)
    north_west = renderer.to_pixels(np.array([122.5, -122.5]))
    assert north_west == pytest.approx(
        [(SIZE - map_px) // 2, renderer.header_px + (SIZE - renderer.header_px - map_px) // 2]
    )
    moved = renderer.to_pixels(np.array([[10.0, 0.0], [0.0, 10.0]])) - centre
    assert moved[0] == pytest.approx([0.0, -10.0 * renderer.px_per_m], abs=0.05)  # north is up
    assert moved[1] == pytest.approx([10.0 * renderer.px_per_m, 0.0], abs=0.05)  # east is right


def test_frame_shape_and_static_layer() -> None:
    env = tracking_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (SIZE, SIZE, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 50
    renderer = Renderer(env.world, "rgb_array")
    renderer.reset(env.world_state, env.last_events)
    assert np.array_equal(renderer.render(env.world_state, env.last_events), frame)
    # The block centred at (18.75, 18.75) is a 40 m building of the default map.
    assert far_from_drawn_items(env, 18.75, 18.75)
    assert pixel(frame, renderer, 18.75, 18.75) == renderer.building_colour(40.0)
    # (93.75, 0) is on the street at east 0, where the point prior leaves only its uniform
    # share (1 % over 1501 cells), too little to tint the street.
    marginal = env.world_state.belief.sum(axis=0)
    assert marginal[env.world.city.grid.cell_of(93.75, 0.0)] < 1e-4 * marginal.max()
    assert far_from_drawn_items(env, 93.75, 0.0)
    assert pixel(frame, renderer, 93.75, 0.0) == STREET_COLOUR


def test_buildings_are_shaded_by_height_in_the_right_place() -> None:
    env = tracking_env.parallel_env(
        render_mode="rgb_array", city={"height_min_m": 5.0, "height_max_m": 100.0}
    )
    env.reset(seed=0)
    frame = env.render()
    renderer = Renderer(env.world, "rgb_array")
    low, mid, high = (sum(renderer.building_colour(h)) for h in (10.0, 40.0, 100.0))
    assert low > mid > high  # taller is darker
    checked = 0
    for building in env.world.city.buildings:
        north, east = building.footprint.centroid.coords[0]
        if far_from_drawn_items(env, north, east):
            assert pixel(frame, renderer, north, east) == renderer.building_colour(building.height_m)
            checked += 1
    heights = {round(b.height_m) for b in env.world.city.buildings}
    assert checked >= 25 and len(heights) > 20  # different heights: a flipped map would not match


def test_belief_overlay_colours_the_cell_that_holds_the_mass() -> None:
    env = tracking_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    renderer = Renderer(env.world, "rgb_array")
    cell_of = env.world.city.grid.cell_of
    belief = np.zeros_like(env.world_state.belief)
    belief[(0, *cell_of(93.75, 0.0))] = 1.0
    belief[(3, *cell_of(-112.5, -75.0))] = 10.0 ** (
        -BELIEF_DECADES - 1
    )  # further below the peak than the span
    state = replace(env.world_state, belief=belief)
    renderer.reset(state, env.last_events)
    frame = renderer.render(state, env.last_events)
    # The peak colour (255, 196, 40) at alpha 170 of 255 over the street.
    expected = [(p * 170 + s * 85) / 255 for p, s in zip((255, 196, 40), STREET_COLOUR, strict=True)]
    assert np.allclose(pixel(frame, renderer, 93.75, 0.0), expected, atol=2)
    assert pixel(frame, renderer, -112.5, -75.0) == STREET_COLOUR
    assert np.array_equal(state.belief, belief)


def test_line_of_sight_is_drawn_only_when_observed() -> None:
    env = tracking_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    renderer = Renderer(env.world, "rgb_array")
    state, events = env.world_state, env.last_events
    uav = env.world.dynamics["uav"].position(state.vehicles[0])
    middle = (uav + np.asarray(state.target.position)) / 2
    x, y = (round(float(v)) for v in renderer.to_pixels(middle))

    def uav_colour_near_middle(observed: np.ndarray) -> bool:
        frame = renderer.render(state, replace(events, observed=observed))
        patch = frame[y - 1 : y + 2, x - 1 : x + 2].reshape(-1, 3)
        return bool((patch == UAV_COLOURS[0]).all(axis=1).any())

    assert uav_colour_near_middle(np.array([True, False]))
    assert not uav_colour_near_middle(np.array([False, False]))


def test_a_vehicle_outside_the_view_is_drawn_at_its_edge() -> None:
    env = tracking_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    renderer = Renderer(env.world, "rgb_array")
    far_uav = env.world_state.vehicles[0].copy()
    far_uav[:2] = (1000.0, 0.0)
    state = replace(env.world_state, vehicles=(far_uav, *env.world_state.vehicles[1:]))
    renderer.reset(state, env.last_events)
    frame = renderer.render(state, env.last_events)
    band = frame[renderer.header_px : renderer.header_px + 40, SIZE // 2 - 20 : SIZE // 2 + 20]
    assert (band.reshape(-1, 3) == UAV_COLOURS[0]).all(axis=1).sum() > 20


def test_frame_changes_where_the_target_moves() -> None:
    env = tracking_env.parallel_env(observation="dict", render_mode="rgb_array")
    observations, _ = env.reset(seed=0)
    renderer = Renderer(env.world, "rgb_array")
    before = env.render()
    start = np.asarray(env.world_state.target.position, dtype=float)
    for _ in range(5):
        observations, *_ = env.step(first_valid_actions(observations))
    after = env.render()
    end = np.asarray(env.world_state.target.position, dtype=float)
    assert np.hypot(*(end - start)) == pytest.approx(5 * 2.0 * 6.0, abs=1e-6)  # 6 m/s for 10 s
    x, y = (round(float(v)) for v in renderer.to_pixels(end))
    assert not np.array_equal(before[y - 8 : y + 9, x - 8 : x + 9], after[y - 8 : y + 9, x - 8 : x + 9])
    assert tuple(after[y, x]) == TARGET_COLOUR
    x0, y0 = (round(float(v)) for v in renderer.to_pixels(start))
    assert tuple(before[y0, x0]) == TARGET_COLOUR and tuple(after[y0, x0]) != TARGET_COLOUR


def test_rendering_does_not_change_the_simulation() -> None:
    rendered = tracking_env.parallel_env(observation="dict", render_mode="rgb_array")
    plain = tracking_env.parallel_env(observation="dict")
    obs_a, _ = rendered.reset(seed=3)
    obs_b, _ = plain.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(50):
        state = rendered.world_state
        belief, vehicles = state.belief.copy(), [v.copy() for v in state.vehicles]
        assert rendered.render() is not None
        assert np.array_equal(state.belief, belief)
        assert all(np.array_equal(v, w) for v, w in zip(state.vehicles, vehicles, strict=True))
        actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs_a.items()}
        obs_a, rew_a, term_a, trunc_a, _ = rendered.step(actions)
        obs_b, rew_b, term_b, trunc_b, _ = plain.step(actions)
        assert rew_a == rew_b and term_a == term_b and trunc_a == trunc_b
        for agent in obs_a:
            for key in obs_a[agent]:
                assert np.array_equal(obs_a[agent][key], obs_b[agent][key])
    assert np.array_equal(rendered.state(), plain.state())


def test_trails_cover_the_episode_when_rendering_only_at_its_end() -> None:
    # A frame drawn once after 20 steps equals the one of an env that drew every step, and its
    # trails differ from a renderer that only saw the last state.
    every, once = (tracking_env.parallel_env(observation="dict", render_mode="rgb_array") for _ in range(2))
    obs, _ = every.reset(seed=5)
    once.reset(seed=5)
    rng = np.random.default_rng(5)
    for _ in range(20):
        every.render()
        actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        obs, *_ = every.step(actions)
        once.step(actions)
    frame = once.render()
    assert np.array_equal(frame, every.render())
    once.close()  # a new renderer starts its trails at the current state
    assert not np.array_equal(once.render(), frame)


def test_human_mode_runs_headless_and_closes_twice() -> None:
    env = tracking_env.parallel_env(observation="dict", render_mode="human", render={"fps": 240})
    observations, _ = env.reset(seed=0)
    for _ in range(3):
        observations, *_ = env.step(first_valid_actions(observations))
    assert env.render() is None
    env.close()
    env.close()
    renderer = Renderer(env.world, "human")
    renderer.close()
    with pytest.raises(ValueError, match="render_mode"):
        Renderer(env.world, "ansi")


def test_save_video_writes_a_gif_with_every_frame(tmp_path) -> None:
    frames = [np.full((32, 48, 3), 40 * k, dtype=np.uint8) for k in range(5)]
    out = save_video(frames, tmp_path / "clip.gif", fps=10)
    back = iio.imread(out, index=None)
    assert back.shape[:3] == (5, 32, 48)
    assert [int(v) for v in back[:, 0, 0, 0]] == [0, 40, 80, 120, 160]
    assert iio.immeta(out, index=0)["duration"] == 100  # ms per frame at 10 fps


def test_save_video_rejects_bad_input(tmp_path, monkeypatch) -> None:
    frame = np.zeros((8, 8, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match="suffix"):
        save_video([frame], tmp_path / "clip.avi", fps=10)
    with pytest.raises(ValueError, match="at least one frame"):
        save_video([], tmp_path / "clip.gif", fps=10)
    with pytest.raises(ValueError, match="uint8"):
        save_video([frame.astype(float)], tmp_path / "clip.gif", fps=10)
    with pytest.raises(ValueError, match="frame 1"):
        save_video([frame, np.zeros((8, 9, 3), dtype=np.uint8)], tmp_path / "clip.gif", fps=10)
    with pytest.raises(ValueError, match="fps"):
        save_video([frame], tmp_path / "clip.gif", fps=0)
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(ImportError, match="pip install imageio-ffmpeg"):
        save_video([frame], tmp_path / "clip.mp4", fps=10)


def test_save_video_writes_an_mp4_with_imageio_ffmpeg(tmp_path) -> None:
    pytest.importorskip("imageio_ffmpeg")
    frames = [np.full((64, 64, 3), 20 * k, dtype=np.uint8) for k in range(6)]
    out = save_video(frames, tmp_path / "clip.mp4", fps=5)
    back = iio.imread(out, plugin="FFMPEG", index=None)
    assert back.shape == (6, 64, 64, 3)
    assert iio.immeta(out, plugin="FFMPEG")["fps"] == 5.0


def test_record_episode_saves_every_frame(tmp_path) -> None:
    env = tracking_env.parallel_env(observation="dict", render_mode="rgb_array")
    n = record_episode(env, first_valid_actions, tmp_path / "episode.gif", max_steps=4, seed=0)
    assert n == 5  # the reset frame and one per step
    back = iio.imread(tmp_path / "episode.gif", index=None)
    assert back.shape[:3] == (5, SIZE, SIZE)
    short = tracking_env.parallel_env(observation="dict", render_mode="rgb_array", max_cycles=3)
    assert record_episode(short, first_valid_actions, tmp_path / "short.gif") == 4  # ends by truncation
    with pytest.raises(ValueError, match="rgb_array"):
        record_episode(
            tracking_env.parallel_env(observation="dict"), first_valid_actions, tmp_path / "none.gif"
        )


def test_a_map_without_buildings_renders() -> None:
    env = tracking_env.parallel_env(
        scenario="fig13", city={"height_min_m": 0.0, "height_max_m": 0.0}, render_mode="rgb_array"
    )
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (640, 640, 3) and len(np.unique(frame.reshape(-1, 3), axis=0)) > 10
    env.close()


# --------------------------------------------------------------------------- legend and key


def rows_holding(image: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    """Indices of the rows of ``image`` that hold at least one pixel of exactly ``colour``."""
    return np.flatnonzero((image == colour).all(axis=-1).any(axis=1))


def test_height_ramp_tops_at_the_tallest_building_rounded_up_to_10_m() -> None:
    assert [height_ramp_top(h) for h in (40.0, 37.5, 100.0, 100.5, 3.0, 0.0)] == [
        40.0,
        40.0,
        100.0,
        110.0,
        10.0,
        10.0,
    ]
    env = tracking_env.parallel_env(render_mode="rgb_array")  # the paper's map: 36 buildings of 40 m
    env.reset(seed=0)
    renderer = Renderer(env.world, "rgb_array")
    assert renderer.height_ramp_top_m == 40.0  # was the UAV's 120 m altitude
    assert renderer.building_colour(40.0) == BUILDING_HIGH_COLOUR
    frame = env.render()
    assert far_from_drawn_items(env, 18.75, 18.75)
    assert pixel(frame, renderer, 18.75, 18.75) == BUILDING_HIGH_COLOUR  # a 40 m block, darkest shade
    # The colour bar's dark end is in the header: the ramp ends at the tallest building.
    assert rows_holding(frame[: renderer.header_px], BUILDING_HIGH_COLOUR).size > 0
    tall = tracking_env.parallel_env(
        render_mode="rgb_array", city={"height_min_m": 5.0, "height_max_m": 100.0}
    )
    tall.reset(seed=0)
    top = max(b.height_m for b in tall.world.city.buildings)
    assert Renderer(tall.world, "rgb_array").height_ramp_top_m == height_ramp_top(top)


@pytest.mark.parametrize("size", [640, 480, 360])
def test_header_key_shows_the_symbols_below_the_status_text(size: int) -> None:
    env = tracking_env.parallel_env(
        observation="dict", render_mode="rgb_array", n_uav=0, render={"size_px": size}
    )
    observations, _ = env.reset(seed=0)
    renderer = Renderer(env.world, "rgb_array")
    before = env.render()
    for _ in range(3):
        observations, *_ = env.step(first_valid_actions(observations))
    after = env.render()
    header = after[: renderer.header_px]
    # The key draws the UAV (no UAV in this team), the UGV, the target, a reported cell's white
    # outline: each in the colour the map uses, on the key's row below the two text lines.
    key_rows = [
        rows_holding(header, colour)
        for colour in (UAV_COLOURS[0], UGV_COLOURS[0], TARGET_COLOUR, (255, 255, 255))
    ]
    assert all(rows.size > 0 for rows in key_rows)
    key_top = min(int(rows.min()) for rows in key_rows)
    assert key_top > renderer.header_px // 2
    # The status text changes from frame to frame, never on the key's rows.
    changed = np.flatnonzero((before[: renderer.header_px] != header).any(axis=(1, 2)))
    assert changed.size > 0 and changed.max() < key_top


# --------------------------------------------------------------------------- smaller videos


def test_gif_frames_share_one_palette(tmp_path) -> None:
    # A fixed background of 256 greys under a dot that moves: 257 colours, 12 frames.
    background = np.repeat(np.arange(256, dtype=np.uint8)[None, :, None], 16, axis=0).repeat(3, axis=2)
    frames = []
    for k in range(12):
        frame = background.copy()
        frame[8, 20 * k : 20 * k + 3] = TARGET_COLOUR
        frames.append(frame)
    out = save_video(frames, tmp_path / "clip.gif", fps=10, gif_colours=16)
    back = iio.imread(out, index=None)[..., :3]
    assert back.shape == (12, 16, 256, 3)
    assert len(np.unique(back.reshape(-1, 3), axis=0)) <= 16  # one palette of 16 for the whole clip
    # What does not move is stored once: the background rows are the same in every frame.
    assert all(np.array_equal(back[k, :8], back[0, :8]) for k in range(12))
    with pytest.raises(ValueError, match="gif_colours"):
        save_video(frames, tmp_path / "bad.gif", fps=10, gif_colours=1)


def test_record_episode_keeps_every_kth_step_and_the_last(tmp_path) -> None:
    env = tracking_env.parallel_env(observation="dict", render_mode="rgb_array", render={"size_px": 160})
    # 5 steps, every 2nd: the reset, steps 2 and 4, and the last step 5.
    assert record_episode(env, first_valid_actions, tmp_path / "a.gif", max_steps=5, frame_step=2) == 4
    # 6 steps, every 3rd: the reset, steps 3 and 6 (the last).
    assert record_episode(env, first_valid_actions, tmp_path / "b.gif", max_steps=6, frame_step=3) == 3
    assert iio.imread(tmp_path / "b.gif", index=None).shape[0] == 3
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="frame_step"):
            record_episode(env, first_valid_actions, tmp_path / "c.gif", max_steps=2, frame_step=bad)


def test_episode_gif_shows_the_first_seed_detected_in_the_window(tmp_path) -> None:
    from baselines.evaluate import build_policy, run_episode
    from baselines.plots import episode_gif
    from tracking_env.config import make_config

    config = make_config("fig6", duration_s=40.0)  # 20 steps
    env = tracking_env.UrbanTrackingEnv(config=config)
    policy = build_policy("auction", env)
    firsts = [run_episode(env, policy, seed).first_detection_s for seed in range(6)]
    # The window holds one seed's time and not seed 0's: the first seed with that time is shown.
    pick = next(k for k, t in enumerate(firsts) if t is not None and t != firsts[0])
    shown = episode_gif(
        config, "auction", 0, tmp_path / "e.gif", size_px=160, showcase_s=(firsts[pick], firsts[pick])
    )
    assert (shown.seed, shown.first_detection_s, shown.frames) == (pick, firsts[pick], 21)
    assert iio.imread(tmp_path / "e.gif", index=None).shape[0] == 21
    # No seed in the window: the given seed itself; at most 6 frames: every 4th of 20 steps.
    fallback = episode_gif(
        config,
        "auction",
        3,
        tmp_path / "f.gif",
        size_px=160,
        max_frames=6,
        showcase_s=(500.0, 600.0),
        showcase_tries=2,
    )
    assert (fallback.seed, fallback.first_detection_s, fallback.frames) == (3, firsts[3], 6)


def test_render_takes_its_own_mode_positionally() -> None:
    # RLlib's ParallelPettingZooEnv calls render(self.render_mode).
    env = tracking_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    assert np.array_equal(env.render("rgb_array"), env.render())
    with pytest.raises(ValueError, match=r"render\(mode='human'\) is not allowed"):
        env.render("human")


def test_import_works_without_pettingzoos_registry() -> None:
    # PettingZoo 1.24-1.26 have no `register`: the package must import there too.
    import subprocess
    import sys

    code = (
        "import pettingzoo\n"
        "del pettingzoo.register\n"
        "import tracking_env\n"
        "env = tracking_env.parallel_env()\n"
        "env.reset(seed=0)\n"
        "print('ok')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().endswith("ok")
