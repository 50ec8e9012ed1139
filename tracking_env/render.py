"""Drawing the world: rgb frames, a live window, and episode videos.

:class:`Renderer` draws one :class:`~tracking_env.world.WorldState` as a square frame, north
up and east right, below a two-line header:

- the ground, the streets (light bands along the street network) and the buildings, shaded
  by height on one colour ramp (light to dark green, from 0 m to :func:`height_ramp_top`, the
  tallest building rounded up to a multiple of 10 m);
- the belief marginal (the sum over the 8 direction layers) as a semi-transparent heat map
  over the free cells, on a log scale relative to its peak over :data:`BELIEF_DECADES`
  decades (cells further below the peak are not drawn);
- every vehicle (UAV: a triangle pointing along its heading; UGV: a square with a heading
  tick; one outside the view is drawn at the nearest edge), its name, its camera footprint (UAV: a circle of ``uav.footprint_radius_m``; UGV:
  a square of side ``ugv.footprint_side_m``), a line of sight to the target when it observes
  the target, and the outline of the cell it reports when it detects it;
- the true target (a red star) and the trails of the last ``render.trail_steps`` positions
  of every vehicle and of the target;
- under a limited ``comms.model``, the live radio links of the step (a line between two
  vehicles that hear each other, a thin one where only one direction works), and as the belief
  the mean of the vehicles' own marginals;
- the header: time (s), step, joint P_D, first-detection time, and which vehicles observe
  and detect the target this step; at its right the colour bars of building height and
  belief; below, a key of every symbol (UAV, UGV, camera footprints, target, line of sight,
  reported cell, trails).

What never changes (ground, streets, buildings, legend) is drawn once into a cached
background; a frame blits it, blits the belief overlay (a colour map computed in numpy and
scaled to the map area) and draws the moving items. The renderer only reads the state and
the events. The environment drives it: ``reset`` at the start of an episode, ``record``
after every step (the trails), ``render`` when asked.

:func:`save_video` writes frames to a GIF or an MP4 file; :func:`record_episode` runs one
episode of an ``rgb_array`` environment under a policy and saves it::

    env = tracking_env.parallel_env(render_mode="rgb_array")
    record_episode(env, lambda obs: {agent: 2 for agent in obs}, "episode.gif", max_steps=50)
"""

from __future__ import annotations

import itertools
import math
import os
import sys
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import imageio.v3 as iio
import numpy as np
import shapely
from PIL import Image

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame

if TYPE_CHECKING:
    from tracking_env.env import UrbanTrackingEnv
    from tracking_env.world import StepEvents, World, WorldState

Colour = tuple[int, int, int]

#: Render modes a :class:`Renderer` accepts.
RENDER_MODES: tuple[str, ...] = ("rgb_array", "human")
#: Decades below the belief's peak that the heat map spans; lower cells are not drawn.
BELIEF_DECADES = 3.0
#: Ground of the grid area.
GROUND_COLOUR: Colour = (218, 212, 196)
#: Street bands.
STREET_COLOUR: Colour = (246, 245, 240)
#: Outside the grid area (the UAVs may fly there).
MARGIN_COLOUR: Colour = (178, 178, 172)
#: Header background and text.
HEADER_COLOUR: Colour = (34, 38, 46)
TEXT_COLOUR: Colour = (236, 236, 236)
#: Building colour ramp: a building of height 0 m and one at the top of the ramp.
BUILDING_LOW_COLOUR: Colour = (184, 216, 164)
BUILDING_HIGH_COLOUR: Colour = (18, 74, 38)
#: Fill of the true target's star.
TARGET_COLOUR: Colour = (222, 24, 32)
#: Marker colours of the UAVs and the UGVs, by index within their type (cycled).
UAV_COLOURS: tuple[Colour, ...] = ((28, 104, 232), (0, 168, 204), (104, 72, 224), (26, 56, 150))
UGV_COLOURS: tuple[Colour, ...] = ((232, 128, 0), (196, 72, 0), (238, 184, 0), (150, 94, 36))
#: Belief colour ramp stops (fraction of the log scale, RGB) and its alpha at 0 and 1.
_BELIEF_STOPS: tuple[tuple[float, Colour], ...] = (
    (0.0, (72, 32, 150)),
    (0.5, (204, 52, 128)),
    (1.0, (255, 196, 40)),
)
_BELIEF_ALPHA = (40.0, 170.0)
#: Shades a trail fades through, oldest to newest.
TRAIL_SHADES = 8
#: The building colour ramp's top is the tallest building rounded up to a multiple of this (m).
HEIGHT_RAMP_STEP_M = 10.0
#: Colours of a GIF's shared palette (see :func:`save_video`).
GIF_COLOURS = 128
#: Frames sampled, evenly over a clip, to build a GIF's palette.
GIF_PALETTE_SAMPLES = 16
#: Labels of the header's key, in the order drawn.
KEY_LABELS: tuple[str, ...] = ("UAV", "UGV", "cameras", "target", "line of sight", "reported cell", "trails")
#: The key's last entry under a limited ``comms.model``.
LINK_LABEL = "radio link"
#: Radio links between vehicles (a limited ``comms.model``).
LINK_COLOUR: Colour = (214, 40, 170)
_OUTLINE: Colour = (16, 16, 16)
_WHITE: Colour = (255, 255, 255)


def _blend(a: Colour, b: Colour, t: float) -> Colour:
    """The colour a fraction ``t`` of the way from ``a`` to ``b``."""
    return (
        round(a[0] + (b[0] - a[0]) * t),
        round(a[1] + (b[1] - a[1]) * t),
        round(a[2] + (b[2] - a[2]) * t),
    )


def height_ramp_top(tallest_m: float) -> float:
    """The building height (m) drawn with the darkest shade, for a map whose tallest building is
    ``tallest_m`` metres: ``tallest_m`` rounded up to a multiple of :data:`HEIGHT_RAMP_STEP_M`, at
    least one step (a map without buildings still has a ramp)."""
    return max(1.0, math.ceil(tallest_m / HEIGHT_RAMP_STEP_M - 1e-9)) * HEIGHT_RAMP_STEP_M


def _belief_lut() -> np.ndarray:
    """(256, 4) uint8 RGBA of the belief heat map by level index; index 0 is transparent."""
    level = np.linspace(0.0, 1.0, 256)
    stops = np.array([s for s, _ in _BELIEF_STOPS])
    colours = np.array([c for _, c in _BELIEF_STOPS], dtype=float)
    lut = np.empty((256, 4))
    for channel in range(3):
        lut[:, channel] = np.interp(level, stops, colours[:, channel])
    lut[:, 3] = _BELIEF_ALPHA[0] + (_BELIEF_ALPHA[1] - _BELIEF_ALPHA[0]) * level
    lut[0, 3] = 0.0
    return np.round(lut).astype(np.uint8)


class Renderer:
    """Draws world states as (size_px, size_px, 3) uint8 frames or into a window.

    Args:
        world: the world whose states are drawn (its config's ``render`` section sets the
            frame size, the window's frame rate and the trail length).
        render_mode: ``"rgb_array"`` (:meth:`render` returns the frame) or ``"human"``
            (:meth:`render` shows it in a window, opened at the first call, and returns None).

    Closing the window ends the display for this renderer: later ``render`` calls in human
    mode draw nothing.

    Attributes:
        size_px: frame width and height (px).
        header_px: height of the header at the top of the frame: two lines of text and the
            colour bars, then the key of the symbols (px).
        px_per_m: map scale (px per metre); the map is centred below the header.
        height_ramp_top_m: building height drawn with the darkest shade (m).
    """

    def __init__(self, world: World, render_mode: str) -> None:
        if render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode={render_mode!r} is not allowed: expected one of {list(RENDER_MODES)}"
            )
        self.world = world
        self.render_mode = render_mode
        config = world.config
        self.size_px = config.render.size_px
        self.fps = config.render.fps
        if not pygame.font.get_init():
            pygame.font.init()
        unit = self.size_px / 640.0
        self._unit = unit
        self._font = pygame.font.Font(None, max(10, round(20 * unit)))
        self._small_font = pygame.font.Font(None, max(9, round(16 * unit)))
        self._pad = max(2, round(6 * unit))
        line = self._font.get_linesize()
        self._key_px = max(self._small_font.get_linesize(), round(18 * unit))
        self.header_px = 2 * line + self._key_px + 2 * self._pad
        self._layout()
        self._heading_index = [world.dynamics[kind].STATE_FIELDS.index("heading") for kind in world.kinds]
        self._colours = self._vehicle_colours()
        self._labels = [self._small_font.render(name, True, _OUTLINE) for name in world.agents]
        self.height_ramp_top_m = height_ramp_top(max((b.height_m for b in world.city.buildings), default=0.0))
        self._lut = _belief_lut()
        self._lut_bgra = np.ascontiguousarray(self._lut[:, [2, 1, 0, 3]])
        #: A trail's bands (shade, first segment, end segment), oldest first, by (colour, segments).
        self._trail_bands: dict[tuple[Colour, int], list[tuple[Colour, int, int]]] = {}
        self._free_image = np.ascontiguousarray(world.city.free[::-1])
        rows, cols = world.city.grid.shape
        self._bgra = np.zeros((rows, cols, 4), dtype=np.uint8)
        self._cells = pygame.image.frombuffer(self._bgra, (cols, rows), "BGRA")
        self._overlay = pygame.Surface(
            self._map_rect.size, pygame.SRCALPHA, 32, masks=self._cells.get_masks()
        )
        self._frame = pygame.Surface((self.size_px, self.size_px))
        rgb_masks = (0xFF, 0xFF00, 0xFF0000, 0) if sys.byteorder == "little" else (0xFF0000, 0xFF00, 0xFF, 0)
        self._rgb = pygame.Surface((self.size_px, self.size_px), 0, 24, masks=rgb_masks)
        self._background, legend_x = self._draw_background()
        self._text_rect = pygame.Rect(
            0, 0, max(0, legend_x - self._pad), self.header_px - self._key_px - self._pad
        )
        trail = config.render.trail_steps
        self._vehicle_trails: list[deque[tuple[float, float]]] = [deque(maxlen=trail) for _ in world.agents]
        self._target_trail: deque[tuple[float, float]] = deque(maxlen=trail)
        self._window: pygame.Surface | None = None
        self._clock: pygame.time.Clock | None = None
        self._window_closed = False

    # ------------------------------------------------------------------ geometry
    def _layout(self) -> None:
        grid = self.world.city.grid
        self._half_n, self._half_e = grid.half_extent_m
        height_m, width_m = 2.0 * self._half_n, 2.0 * self._half_e
        view_h = self.size_px - self.header_px
        px_per_m = min(self.size_px / width_m, view_h / height_m)
        map_w, map_h = max(1, round(width_m * px_per_m)), max(1, round(height_m * px_per_m))
        x0 = (self.size_px - map_w) // 2
        y0 = self.header_px + (view_h - map_h) // 2
        self._map_rect = pygame.Rect(x0, y0, map_w, map_h)
        self._view_rect = pygame.Rect(0, self.header_px, self.size_px, view_h)
        self._scale = np.array([map_w / width_m, map_h / height_m])
        self.px_per_m = float(min(self._scale))

    def to_pixels(self, points: np.ndarray) -> np.ndarray:
        """Frame pixel coordinates (x right, y down) of (..., 2) (north, east) points in metres.

        Returns a float array of the same shape holding (x, y): the point lies in the pixel
        ``frame[floor(y), floor(x)]``.
        """
        pts = np.asarray(points, dtype=float)
        x = self._map_rect.x + (pts[..., 1] + self._half_e) * self._scale[0]
        y = self._map_rect.y + (self._half_n - pts[..., 0]) * self._scale[1]
        return np.stack([x, y], axis=-1)

    def _point(self, north: float, east: float) -> tuple[float, float]:
        x, y = self.to_pixels(np.array([north, east]))
        return float(x), float(y)

    # ------------------------------------------------------------------ static layer
    def building_colour(self, height_m: float) -> Colour:
        """Fill colour of a building ``height_m`` metres tall: darker and greener when taller."""
        return _blend(
            BUILDING_LOW_COLOUR, BUILDING_HIGH_COLOUR, min(max(height_m / self.height_ramp_top_m, 0.0), 1.0)
        )

    def _vehicle_colours(self) -> list[Colour]:
        colours = []
        counts = {"uav": 0, "ugv": 0}
        for kind in self.world.kinds:
            palette = UAV_COLOURS if kind == "uav" else UGV_COLOURS
            colours.append(palette[counts[kind] % len(palette)])
            counts[kind] += 1
        return colours

    def _draw_background(self) -> tuple[pygame.Surface, int]:
        """The static layer, and the x (px) where the header's legend begins."""
        surface = pygame.Surface((self.size_px, self.size_px))
        surface.fill(MARGIN_COLOUR)
        surface.fill(HEADER_COLOUR, pygame.Rect(0, 0, self.size_px, self.header_px))
        surface.fill(GROUND_COLOUR, self._map_rect)
        city = self.world.city
        width = max(1, round(self.world.config.city.street_width_m * self.px_per_m))
        nodes = self.to_pixels(city.streets.nodes)
        for a, neighbours in enumerate(city.streets.neighbours):
            for b in neighbours:
                if a < b:
                    pygame.draw.line(surface, STREET_COLOUR, nodes[a], nodes[b], width)
        for node in nodes:
            pygame.draw.circle(surface, STREET_COLOUR, node, width / 2.0)
        for building in city.buildings:
            colour = self.building_colour(building.height_m)
            edge = _blend(colour, _OUTLINE, 0.45)
            footprint = building.footprint
            ring = self.to_pixels(shapely.get_coordinates(footprint.exterior))
            pygame.draw.polygon(surface, colour, ring)
            pygame.draw.polygon(surface, edge, ring, 1)
            for hole in footprint.interiors:
                inner = self.to_pixels(shapely.get_coordinates(hole))
                pygame.draw.polygon(surface, GROUND_COLOUR, inner)
                pygame.draw.polygon(surface, edge, inner, 1)
        pygame.draw.rect(surface, _blend(GROUND_COLOUR, _OUTLINE, 0.5), self._map_rect, 1)
        legend_x = self._draw_legend(surface)
        self._draw_key(surface)
        return surface, legend_x

    def _draw_legend(self, surface: pygame.Surface) -> int:
        """Draw the colour bars of building height (0 m to :attr:`height_ramp_top_m`) and of the
        belief (:data:`BELIEF_DECADES` decades below its peak to the peak), right-aligned in the
        header's two text lines.

        Returns the x (px) of the legend's left edge.
        """
        line = self._font.get_linesize()
        bar_w, bar_h = round(80 * self._unit), max(3, round(line * 0.6))
        building_ramp = [self.building_colour(self.height_ramp_top_m * t / (bar_w - 1)) for t in range(bar_w)]
        belief_ramp = []
        for t in range(bar_w):
            r, g, b, a = self._lut[1 + round(254 * t / (bar_w - 1))]
            belief_ramp.append(_blend(GROUND_COLOUR, (int(r), int(g), int(b)), a / 255.0))
        rows = (
            ("building 0 m", building_ramp, f"{self.height_ramp_top_m:.0f} m"),
            (f"belief 1e-{BELIEF_DECADES:.0f}", belief_ramp, "peak"),
        )
        widest_left = max(self._small_font.size(left)[0] for left, _, _ in rows)
        widest_right = max(self._small_font.size(right)[0] for _, _, right in rows)
        right_x = self.size_px - self._pad - widest_right
        bar_x = right_x - self._pad - bar_w
        for k, (left, ramp, right) in enumerate(rows):
            y = self._pad + k * line
            for t, colour in enumerate(ramp):
                pygame.draw.line(
                    surface,
                    colour,
                    (bar_x + t, y + (line - bar_h) // 2),
                    (bar_x + t, y + (line + bar_h) // 2),
                )
            left_text = self._small_font.render(left, True, TEXT_COLOUR, HEADER_COLOUR)
            right_text = self._small_font.render(right, True, TEXT_COLOUR, HEADER_COLOUR)
            centre = y + line // 2
            surface.blit(left_text, left_text.get_rect(midright=(bar_x - self._pad, centre)))
            surface.blit(right_text, right_text.get_rect(midleft=(right_x, centre)))
        return bar_x - self._pad - widest_left

    def _draw_key(self, surface: pygame.Surface) -> None:
        """Draw the key of the symbols (:data:`KEY_LABELS`) on the header's last row, left to right,
        each a small copy of what the map draws, in the first UAV's and first UGV's colours."""
        uav, ugv = UAV_COLOURS[0], UGV_COLOURS[0]
        unit, pad = self._unit, self._pad
        line_w = max(1, round(2 * unit))
        box = self._key_px
        y = self.header_px - pad - box
        centre_y = y + box / 2.0
        ground = pygame.Rect(0, 0, box, box)

        def uav_symbol(c: tuple[float, float]) -> None:
            self._draw_vehicle("uav", c, math.pi / 2, uav, surface, 0.55)

        def ugv_symbol(c: tuple[float, float]) -> None:
            self._draw_vehicle("ugv", c, math.pi / 2, ugv, surface, 0.55)

        def camera_symbol(c: tuple[float, float]) -> None:
            r = 0.28 * box
            pygame.draw.circle(surface, uav, (c[0] - 0.3 * box, c[1]), r, max(1, line_w // 2))
            square = pygame.Rect(0, 0, round(2 * r), round(2 * r))
            square.center = (round(c[0] + 0.3 * box), round(c[1]))
            pygame.draw.rect(surface, ugv, square, max(1, line_w // 2))

        def target_symbol(c: tuple[float, float]) -> None:
            self._draw_target(c, surface, 0.6)

        def sight_symbol(c: tuple[float, float]) -> None:
            pygame.draw.line(
                surface,
                uav,
                (c[0] - 0.5 * box, c[1] + 0.3 * box),
                (c[0] + 0.5 * box, c[1] - 0.3 * box),
                line_w,
            )

        def report_symbol(c: tuple[float, float]) -> None:
            cell = pygame.Rect(0, 0, round(0.5 * box), round(0.5 * box))
            cell.center = (round(c[0]), round(c[1]))
            pygame.draw.rect(surface, _WHITE, cell.inflate(2 * line_w, 2 * line_w), line_w)
            pygame.draw.rect(surface, uav, cell, line_w)

        def trail_symbol(c: tuple[float, float]) -> None:
            for k in range(TRAIL_SHADES):
                x0 = c[0] - 0.6 * box + 1.2 * box * k / TRAIL_SHADES
                shade = _blend(GROUND_COLOUR, uav, 0.25 + 0.75 * (k + 1) / TRAIL_SHADES)
                pygame.draw.line(
                    surface, shade, (x0, centre_y), (x0 + 1.2 * box / TRAIL_SHADES, centre_y), line_w
                )

        def link_symbol(c: tuple[float, float]) -> None:
            pygame.draw.line(surface, LINK_COLOUR, (c[0] - 0.5 * box, c[1]), (c[0] + 0.5 * box, c[1]), line_w)

        symbols = [
            uav_symbol,
            ugv_symbol,
            camera_symbol,
            target_symbol,
            sight_symbol,
            report_symbol,
            trail_symbol,
        ]
        widths = [1.0, 1.0, 1.6, 1.0, 1.2, 1.0, 1.4]
        labels = list(KEY_LABELS)
        if self.world.links is not None:
            symbols.append(link_symbol)
            widths.append(1.2)
            labels.append(LINK_LABEL)
        x = float(pad)
        for symbol, width, label in zip(symbols, widths, labels, strict=True):
            ground.size = (round(width * box), box)
            ground.topleft = (round(x), y)
            surface.fill(GROUND_COLOUR, ground)
            symbol((ground.centerx, centre_y))
            text = self._small_font.render(label, True, TEXT_COLOUR, HEADER_COLOUR)
            surface.blit(text, text.get_rect(midleft=(ground.right + pad / 2, centre_y)))
            x = ground.right + pad / 2 + text.get_width() + 1.5 * pad

    # ------------------------------------------------------------------ episode
    def reset(self, state: WorldState, events: StepEvents) -> None:
        """Start a new episode at ``state``: clear the trails and record its positions."""
        for trail in self._vehicle_trails:
            trail.clear()
        self._target_trail.clear()
        self.record(state, events)

    def record(self, state: WorldState, events: StepEvents) -> None:
        """Append the positions of ``state`` (after a step) to the trails."""
        world = self.world
        for trail, kind, vehicle in zip(self._vehicle_trails, world.kinds, state.vehicles, strict=True):
            north, east = world.dynamics[kind].position(vehicle)
            trail.append((float(north), float(east)))
        north, east = state.target.position
        self._target_trail.append((float(north), float(east)))

    def render(self, state: WorldState, events: StepEvents) -> np.ndarray | None:
        """The frame of ``state``: (size_px, size_px, 3) uint8 in rgb_array mode, else None."""
        frame = self._draw(state, events)
        if self.render_mode == "rgb_array":
            self._rgb.blit(frame, (0, 0))
            rows = np.frombuffer(self._rgb.get_buffer(), np.uint8).reshape(
                self.size_px, self._rgb.get_pitch()
            )
            return rows[:, : 3 * self.size_px].reshape(self.size_px, self.size_px, 3).copy()
        self._show(frame)
        return None

    def close(self) -> None:
        """Close the window, if one is open; harmless to call again."""
        if self._window is not None:
            pygame.display.quit()
            self._window = None
            self._clock = None

    # ------------------------------------------------------------------ drawing
    def _draw(self, state: WorldState, events: StepEvents) -> pygame.Surface:
        frame = self._frame
        frame.blit(self._background, (0, 0))
        frame.set_clip(self._view_rect)
        self._draw_belief(state.belief)
        world = self.world
        positions = [
            self._point(*world.dynamics[kind].position(vehicle))
            for kind, vehicle in zip(world.kinds, state.vehicles, strict=True)
        ]
        target = self._point(*state.target.position)
        self._draw_trail(self._target_trail, TARGET_COLOUR)
        for trail, colour in zip(self._vehicle_trails, self._colours, strict=True):
            self._draw_trail(trail, colour)
        line_w = max(1, round(2 * self._unit))
        if events.links is not None:
            self._draw_links(events.links, positions, line_w)
        config = world.config
        for kind, centre, colour in zip(world.kinds, positions, self._colours, strict=True):
            if kind == "uav":
                radius = config.uav.footprint_radius_m * self.px_per_m
                pygame.draw.circle(frame, colour, centre, radius, line_w)
            else:
                side = config.ugv.footprint_side_m * self.px_per_m
                rect = pygame.Rect(0, 0, round(side), round(side))
                rect.center = (round(centre[0]), round(centre[1]))
                pygame.draw.rect(frame, colour, rect, line_w)
        cell_px = world.city.grid.cell_size_m * self.px_per_m
        for report, colour in zip(events.reports, self._colours, strict=True):
            if report is not None:
                north, east = world.city.grid.centre_of(*report)
                cx, cy = self._point(float(north), float(east))
                rect = pygame.Rect(
                    round(cx - cell_px / 2), round(cy - cell_px / 2), round(cell_px), round(cell_px)
                )
                pygame.draw.rect(frame, _WHITE, rect.inflate(2 * line_w, 2 * line_w), line_w)
                pygame.draw.rect(frame, colour, rect, line_w)
        for seen, centre, colour in zip(events.observed, positions, self._colours, strict=True):
            if seen:
                pygame.draw.line(frame, colour, centre, target, line_w)
        self._draw_target(target)
        inner = self._view_rect.inflate(-24 * self._unit, -24 * self._unit)
        for i, (kind, vehicle, position) in enumerate(
            zip(world.kinds, state.vehicles, positions, strict=True)
        ):
            centre = (
                min(max(position[0], inner.left), inner.right),
                min(max(position[1], inner.top), inner.bottom),
            )
            self._draw_vehicle(kind, centre, float(vehicle[self._heading_index[i]]), self._colours[i])
            label = self._labels[i]
            where = label.get_rect(bottomleft=(centre[0] + 9 * self._unit, centre[1] - 9 * self._unit))
            frame.blit(label, where.clamp(self._view_rect))
        frame.set_clip(None)
        self._draw_header(state, events)
        return frame

    def _draw_links(self, links: np.ndarray, positions: Sequence[tuple[float, float]], width: int) -> None:
        """A line between every two vehicles that hear each other over ``links`` ((N, N) bool
        ``[receiver, sender]``), a thin one where only one direction works."""
        for i, j in zip(*np.nonzero(np.triu(links | links.T, 1)), strict=True):
            both = bool(links[i, j] and links[j, i])
            pygame.draw.line(self._frame, LINK_COLOUR, positions[i], positions[j], width if both else 1)

    def _draw_belief(self, belief: np.ndarray) -> None:
        marginal = self.world.belief.marginal(belief)
        if marginal.ndim == 3:  # one belief per vehicle: their mean
            marginal = marginal.mean(axis=0)
        marginal = marginal[::-1]
        peak = float(marginal.max())
        if not peak > 0.0:
            return
        with np.errstate(divide="ignore"):
            level = 1.0 + np.log10(marginal / peak) / BELIEF_DECADES
        index = np.clip(level * 255.0, 0.0, 255.0).astype(np.uint8)
        index[~self._free_image] = 0
        np.take(self._lut_bgra, index, axis=0, out=self._bgra)
        pygame.transform.scale(self._cells, self._map_rect.size, self._overlay)
        self._frame.blit(self._overlay, self._map_rect.topleft)

    def _draw_trail(self, trail: deque[tuple[float, float]], colour: Colour) -> None:
        """The trail as a polyline fading from the ground colour (oldest) to ``colour`` (newest),
        in at most :data:`TRAIL_SHADES` bands of one shade each: one draw call per band."""
        if len(trail) < 2:
            return
        points = self.to_pixels(np.array(trail)).tolist()
        n = len(points) - 1
        bands = self._trail_bands.get((colour, n))
        if bands is None:
            count = min(n, TRAIL_SHADES)
            edges = [round(k * n / count) for k in range(count + 1)]
            bands = [
                (_blend(GROUND_COLOUR, colour, 0.25 + 0.75 * end / n), start, end)
                for start, end in itertools.pairwise(edges)
            ]
            self._trail_bands[colour, n] = bands
        width = max(1, round(2 * self._unit))
        for shade, start, end in bands:
            pygame.draw.lines(self._frame, shade, False, points[start : end + 1], width)

    def _draw_target(
        self, centre: tuple[float, float], surface: pygame.Surface | None = None, scale: float = 1.0
    ) -> None:
        """The target's star at ``centre`` (px), on the frame unless ``surface`` is given, its size
        times ``scale``."""
        surface = self._frame if surface is None else surface
        radius = 10.0 * self._unit * scale
        angles = -math.pi / 2 + np.arange(10) * math.pi / 5
        radii = np.where(np.arange(10) % 2 == 0, radius, 0.45 * radius)
        star = np.stack([centre[0] + radii * np.cos(angles), centre[1] + radii * np.sin(angles)], axis=-1)
        pygame.draw.polygon(surface, TARGET_COLOUR, star)
        pygame.draw.polygon(surface, _OUTLINE, star, 1)

    def _draw_vehicle(
        self,
        kind: str,
        centre: tuple[float, float],
        heading: float,
        colour: Colour,
        surface: pygame.Surface | None = None,
        scale: float = 1.0,
    ) -> None:
        """UAV: a triangle pointing along ``heading`` (rad from north, clockwise); UGV: a square and
        tick. Drawn at ``centre`` (px) on the frame unless ``surface`` is given, its size times ``scale``."""
        surface = self._frame if surface is None else surface
        size = 8.0 * self._unit * scale
        forward = np.array([math.sin(heading), -math.cos(heading)])
        side = np.array([math.cos(heading), math.sin(heading)])
        c = np.array(centre)
        if kind == "uav":
            triangle = [
                c + 1.5 * size * forward,
                c - size * forward + size * side,
                c - size * forward - size * side,
            ]
            pygame.draw.polygon(surface, colour, triangle)
            pygame.draw.polygon(surface, _OUTLINE, triangle, 1)
            return
        rect = pygame.Rect(0, 0, round(1.6 * size), round(1.6 * size))
        rect.center = (round(centre[0]), round(centre[1]))
        pygame.draw.rect(surface, colour, rect)
        pygame.draw.rect(surface, _OUTLINE, rect, 1)
        pygame.draw.line(
            surface, _OUTLINE, c, c + 1.6 * size * forward, max(1, round(2 * self._unit * scale))
        )

    def _draw_header(self, state: WorldState, events: StepEvents) -> None:
        dt = self.world.config.dt_s
        agents = self.world.agents
        first = state.first_detection_step
        first_text = f"{first * dt:.1f} s" if first >= 0 else "none yet"
        observed = [a for a, seen in zip(agents, events.observed, strict=True) if seen]
        detected = [a for a, hit in zip(agents, events.detected, strict=True) if hit]
        second = f"observed: {', '.join(observed) or 'no'}   detected: {', '.join(detected) or 'no'}"
        if events.links is not None:
            second += f"   messages: {events.messages}"
        lines = (
            f"t = {state.step * dt:.1f} s  (step {state.step})   joint P_D {events.joint_pd:.3f}   "
            f"first detection: {first_text}",
            second,
        )
        line = self._font.get_linesize()
        self._frame.set_clip(self._text_rect)
        for k, text in enumerate(lines):
            surface = self._font.render(text, True, TEXT_COLOUR, HEADER_COLOUR)
            self._frame.blit(surface, (self._pad, self._pad + k * line))
        self._frame.set_clip(None)

    def _show(self, frame: pygame.Surface) -> None:
        if self._window_closed:
            return
        if self._window is None:
            pygame.display.init()
            self._window = pygame.display.set_mode((self.size_px, self.size_px))
            pygame.display.set_caption("tracking_env: urban tracking")
            self._clock = pygame.time.Clock()
        if any(event.type == pygame.QUIT for event in pygame.event.get()):
            self.close()
            self._window_closed = True
            return
        self._window.blit(frame, (0, 0))
        pygame.display.flip()
        if self._clock is not None:
            self._clock.tick(self.fps)


def save_video(
    frames: Sequence[np.ndarray], path: str | os.PathLike[str], fps: float, gif_colours: int = GIF_COLOURS
) -> Path:
    """Write ``frames`` ((H, W, 3) uint8 each) to a video at ``path``, ``fps`` frames a second.

    The suffix chooses the format: ``.gif`` or ``.mp4`` (H.264 through ffmpeg; needs the
    ``imageio-ffmpeg`` package). A GIF's frames share one palette of at most ``gif_colours``
    colours (2 to 256; Pillow's fast octree over up to :data:`GIF_PALETTE_SAMPLES` frames spread
    over the clip, every frame mapped to it without dithering), so what does not move keeps the
    same palette index from frame to frame and Pillow stores only what changed; a clip of at most
    ``gif_colours`` distinct colours is stored exactly. Each GIF frame lasts ``1000 / fps`` ms,
    rounded down to the GIF's 10 ms steps, and the encoder merges consecutive identical frames
    into one longer frame. Returns the path written.

    Raises:
        ValueError: no frames, frames of different or wrong shapes or dtypes, ``fps`` not
            positive, ``gif_colours`` outside [2, 256], or an unsupported suffix.
        ImportError: an ``.mp4`` is asked for and imageio-ffmpeg is not installed.
    """
    out = Path(path)
    if not frames:
        raise ValueError("save_video needs at least one frame")
    first = np.asarray(frames[0])
    if first.ndim != 3 or first.shape[2] != 3 or first.dtype != np.uint8:
        raise ValueError(f"frames must be (H, W, 3) uint8 arrays, got {first.shape} {first.dtype}")
    for k, frame in enumerate(frames):
        arr = np.asarray(frame)
        if arr.shape != first.shape or arr.dtype != np.uint8:
            raise ValueError(f"frame {k} is {arr.shape} {arr.dtype}, frame 0 is {first.shape} uint8")
    if not (isinstance(fps, (int, float)) and fps > 0):
        raise ValueError(f"fps={fps!r} must be a positive number")
    if isinstance(gif_colours, bool) or not isinstance(gif_colours, int) or not 2 <= gif_colours <= 256:
        raise ValueError(f"gif_colours={gif_colours!r} must be an integer in [2, 256]")
    suffix = out.suffix.lower()
    if suffix == ".gif":
        _save_gif(frames, out, 1000.0 / fps, gif_colours)
    elif suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as err:
            raise ImportError(
                "writing .mp4 needs the imageio-ffmpeg package: pip install imageio-ffmpeg (or save a .gif)"
            ) from err
        iio.imwrite(out, np.stack([np.asarray(f) for f in frames]), plugin="FFMPEG", fps=fps)
    else:
        raise ValueError(f"cannot write {out.name!r}: the video suffix must be '.gif' or '.mp4'")
    return out


def _save_gif(frames: Sequence[np.ndarray], out: Path, duration_ms: float, colours: int) -> None:
    """Write (H, W, 3) uint8 ``frames`` as a looping GIF with one shared palette of ``colours``."""
    picks = np.unique(
        np.linspace(0, len(frames) - 1, min(len(frames), GIF_PALETTE_SAMPLES)).round().astype(int)
    )
    sample = Image.fromarray(np.concatenate([np.asarray(frames[k]) for k in picks], axis=0))
    palette = sample.quantize(colours, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    images = [
        Image.fromarray(np.asarray(f)).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames
    ]
    images[0].save(
        out,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=duration_ms,
        loop=0,
        optimize=True,
    )


def record_episode(
    env: UrbanTrackingEnv,
    policy_fn: Callable[[Mapping[str, Any]], Mapping[str, Any]],
    path: str | os.PathLike[str],
    max_steps: int | None = None,
    seed: int | None = None,
    frame_step: int = 1,
) -> int:
    """Run one episode of ``env`` under ``policy_fn`` and save its frames as a video at ``path``.

    ``env`` must have been made with ``render_mode="rgb_array"``. It is reset with ``seed``,
    then stepped with ``policy_fn(observations) -> actions`` until the episode ends or
    ``max_steps`` steps have been taken. A frame is drawn at the reset, after every
    ``frame_step``-th step and after the last step (the trails still cover every step). The
    video runs at the config's ``render.fps`` (see :func:`save_video`), so with ``frame_step``
    k it plays the episode k times faster. The env is left open. Returns the number of frames
    drawn (steps + 1 when ``frame_step`` is 1).
    """
    if env.render_mode != "rgb_array":
        raise ValueError(
            f"record_episode needs an env made with render_mode='rgb_array', not {env.render_mode!r}"
        )
    if max_steps is not None and (
        isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 0
    ):
        raise ValueError(f"max_steps={max_steps!r} must be None or an integer >= 0")
    if isinstance(frame_step, bool) or not isinstance(frame_step, int) or frame_step < 1:
        raise ValueError(f"frame_step={frame_step!r} must be an integer >= 1")
    observations, _ = env.reset(seed=seed)
    frames = [env.render()]
    steps = 0
    while env.agents and (max_steps is None or steps < max_steps):
        observations, *_ = env.step(policy_fn(observations))
        steps += 1
        last = not env.agents or steps == max_steps
        if steps % frame_step == 0 or last:
            frames.append(env.render())
    save_video(frames, path, env.config.render.fps)
    return len(frames)
