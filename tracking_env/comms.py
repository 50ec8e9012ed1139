"""Radio links between the vehicles, and the messages that travel over them (``config.comms``).

The paper assumes that every vehicle hears every other (Section II). Under ``comms.model``
``"range"`` or ``"los"`` the links of a step are those the geometry allows at the vehicles'
new poses (:class:`LinkModel`: antennas closer than ``range_m``, so none at 0, and for ``"los"`` the straight path
between them clear of every building, tested by the cameras' own kernel,
:func:`tracking_env.visibility._blocked`), less the directions that ``loss`` drops this step
(:func:`deliver`, one uniform draw per ordered pair of vehicles and step from the episode's
comms stream, whatever the geometry, so that the stream's use does not depend on the range).
With ``relay`` a message reaches every vehicle joined to its sender by a path of working
directions (flooding within the connected group, :func:`reach`), else the sender's direct
neighbours only.

Every matrix over vehicles is indexed ``[receiver, sender]``: ``delivered[b, i, j]`` says that
vehicle i receives directly what j sends in world b, ``heard[b, i, j]`` that j's message of the
step reaches i (relayed or not; ``heard[b, i, i]`` is always True).

Messages and bytes. A message is sent once by its sender as a broadcast; with relay a vehicle
that passes it on to vehicles that did not have it yet sends it once more. The vehicles that
send are those of a breadth-first broadcast tree from the sender over the working directions
(the sender and every vehicle with a child in it, children taken in agent order): the least
sends of a flooding that follows the tree (:func:`sends`). Sizes on the wire (bytes), from a
5-byte header (sender index, uint8; step, uint32):

- a measurement (the env, every vehicle each step): the header, the sender's pose (north, east,
  height, float32) and its report (row, col, int16; -1, -1 for no detection): 21 bytes
  (:data:`MEASUREMENT_BYTES`);
- a bid of the auction: the header, the round (uint8) and the value (float64): 14 bytes
  (:data:`BID_BYTES`);
- a plan of the auction: the header, the round and the sender's kind (uint8 each), and the
  (north, east) of each of its path's n + 1 poses (float32 pairs): 7 + 8 (n + 1) bytes
  (:func:`plan_bytes`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tracking_env._jit import jit
from tracking_env.city import City
from tracking_env.config import Config, ConfigError
from tracking_env.visibility import Occluders, _blocked

#: Bytes of a message's header: the sender's index (uint8) and the step (uint32).
HEADER_BYTES = 5
#: Bytes of a measurement: the header, the sender's pose (3 float32) and its report (2 int16).
MEASUREMENT_BYTES = HEADER_BYTES + 12 + 4
#: Bytes of an auction bid: the header, the round (uint8) and the value (float64).
BID_BYTES = HEADER_BYTES + 1 + 8


def plan_bytes(horizon: int) -> int:
    """Bytes of an auction plan of ``horizon`` steps: the header, the round and the kind (uint8
    each) and the horizon + 1 poses (north, east) as float32 pairs."""
    return HEADER_BYTES + 2 + 8 * (horizon + 1)


class LinkModel:
    """Which vehicles the geometry links, for one config and its city (built once).

    Args:
        config: the world's config (its ``comms`` section, the UAVs' altitude).
        city: the world's city (the buildings that block ``"los"`` links).
        kinds: "uav" or "ugv" per vehicle, in agent order.

    Raises:
        ConfigError: under ``"los"``, a UAV antenna at or below the tallest roof (it would fly
            inside buildings), naming the field, the value and the allowed range.
    """

    def __init__(self, config: Config, city: City, kinds: Sequence[str]) -> None:
        comms = config.comms
        if not comms.limited:
            raise ValueError("a LinkModel is for comms.model 'range' or 'los'; 'full' links everyone")
        self.model = comms.model
        self.range_m = float(comms.range_m)
        self.loss = float(comms.loss)
        self.relay = bool(comms.relay)
        #: (N,) bool, the vehicle is a UAV.
        self.is_uav = np.array([kind == "uav" for kind in kinds], dtype=np.bool_)
        #: (N,) float64 antenna height above the ground of a UGV (its own), or above its flight
        #: altitude for a UAV.
        self.antenna_m = np.where(self.is_uav, comms.uav_antenna_offset_m, comms.ugv_antenna_height_m)
        self._occluders = Occluders.from_city(city)
        tallest = max((b.height_m for b in city.buildings), default=0.0)
        uav_antenna = config.uav.altitude_m + comms.uav_antenna_offset_m
        if self.model == "los" and self.is_uav.any() and uav_antenna <= tallest:
            raise ConfigError(
                f"comms.uav_antenna_offset_m={comms.uav_antenna_offset_m} is not allowed: expected a "
                f"number > {tallest - config.uav.altitude_m:g} (the tallest building, {tallest:g} m, less "
                f"uav.altitude_m={config.uav.altitude_m:g}): a UAV's antenna would be inside the "
                "buildings it flies over"
            )

    def antennas(self, vehicles: np.ndarray) -> np.ndarray:
        """(B, N, 3) float64 (north, east, height) metres of every antenna of (B, N, 6) ``vehicles``
        (a UAV row's third column is its altitude)."""
        out = np.empty((*vehicles.shape[:2], 3))
        out[..., :2] = vehicles[..., :2]
        out[..., 2] = np.where(self.is_uav, vehicles[..., 2], 0.0) + self.antenna_m
        return out

    def links(self, vehicles: np.ndarray) -> np.ndarray:
        """(B, N, N) bool symmetric links that the geometry allows between the vehicles of (B, N,
        6) ``vehicles``, before loss (the diagonal False)."""
        antennas = self.antennas(vehicles)
        size, n = antennas.shape[:2]
        out = np.zeros((size, n, n), dtype=np.bool_)
        occ = self._occluders
        _links(
            antennas,
            self.range_m,
            self.model == "los",
            occ.edges,
            occ.edge_offsets,
            occ.heights,
            occ.bboxes,
            np.empty(2 * occ.max_edges + 2),
            out,
        )
        return out


@jit
def _links(
    antennas: np.ndarray,
    range_m: float,
    los: bool,
    edges: np.ndarray,
    offsets: np.ndarray,
    heights: np.ndarray,
    bboxes: np.ndarray,
    breaks: np.ndarray,
    out: np.ndarray,
) -> None:
    """Fill ``out`` (B, N, N) bool: antennas (B, N, 3) closer than ``range_m`` (3D), and with ``los`` the
    segment between them through no building's interior (the occluder arrays of
    :class:`~tracking_env.visibility.Occluders`; ``breaks`` its scratch)."""
    reach2 = range_m * range_m
    for b in range(antennas.shape[0]):
        for i in range(antennas.shape[1]):
            for j in range(i + 1, antennas.shape[1]):
                dn = antennas[b, j, 0] - antennas[b, i, 0]
                de = antennas[b, j, 1] - antennas[b, i, 1]
                dz = antennas[b, j, 2] - antennas[b, i, 2]
                linked = dn * dn + de * de + dz * dz < reach2
                if linked and los:
                    linked = not _blocked(
                        antennas[b, i, 0],
                        antennas[b, i, 1],
                        antennas[b, i, 2],
                        antennas[b, j, 0],
                        antennas[b, j, 1],
                        antennas[b, j, 2],
                        edges,
                        offsets,
                        heights,
                        bboxes,
                        breaks,
                    )
                out[b, i, j] = linked
                out[b, j, i] = linked


def deliver(links: np.ndarray, loss: float, streams: Sequence[np.random.Generator]) -> np.ndarray:
    """(B, N, N) bool ``[receiver, sender]``: the directions of ``links`` (B, N, N) that carry this
    step's messages. With ``loss`` > 0 each world draws one uniform (N, N) from its own stream
    (``streams[b]``) every step, and a direction whose draw is below ``loss`` is dropped; with no
    loss nothing is drawn."""
    if loss <= 0.0:
        return links.copy()
    size, n = links.shape[:2]
    draws = np.stack([stream.random((n, n)) for stream in streams]) if size else np.zeros((0, n, n))
    return links & (draws >= loss)


@jit
def _closure(delivered: np.ndarray, out: np.ndarray) -> None:
    """``out`` (B, N, N) bool: i reaches j's messages through a path of working directions
    (Warshall's transitive closure of ``delivered`` with the diagonal set)."""
    n = delivered.shape[1]
    for b in range(delivered.shape[0]):
        for i in range(n):
            for j in range(n):
                out[b, i, j] = delivered[b, i, j] or i == j
        for k in range(n):
            for i in range(n):
                if out[b, i, k]:
                    for j in range(n):
                        if out[b, k, j]:
                            out[b, i, j] = True


def reach(delivered: np.ndarray, relay: bool) -> np.ndarray:
    """(B, N, N) bool ``heard[b, i, j]``: j's message of the step reaches i, over several hops
    with ``relay``, else directly; the diagonal True (a vehicle has its own message)."""
    if relay:
        out = np.empty_like(delivered)
        _closure(delivered, out)
        return out
    out = delivered.copy()
    idx = np.arange(delivered.shape[1])
    out[:, idx, idx] = True
    return out


@jit
def _sends(delivered: np.ndarray, relay: bool, out: np.ndarray) -> None:
    """``out`` (B, N) int64: the sends that deliver each vehicle's message (see :func:`sends`)."""
    n = delivered.shape[1]
    queue = np.empty(n, dtype=np.int64)
    seen = np.empty(n, dtype=np.bool_)
    for b in range(delivered.shape[0]):
        for origin in range(n):
            if not relay:
                out[b, origin] = 1
                continue
            seen[:] = False
            seen[origin] = True
            queue[0] = origin
            head, tail, count = 0, 1, 0
            while head < tail:
                node = queue[head]
                head += 1
                parent = False
                for child in range(n):
                    if not seen[child] and delivered[b, child, node]:
                        seen[child] = True
                        queue[tail] = child
                        tail += 1
                        parent = True
                if parent or node == origin:
                    count += 1
            out[b, origin] = count


def sends(delivered: np.ndarray, relay: bool) -> np.ndarray:
    """(B, N) int64: how many broadcasts deliver each vehicle's message of the step to every
    vehicle it reaches: 1 without relay; with relay, the sender and every vehicle with a child in
    the breadth-first broadcast tree over the working directions (children in agent order)."""
    out = np.empty(delivered.shape[:2], dtype=np.int64)
    _sends(delivered, relay, out)
    return out


def groups(delivered: np.ndarray) -> np.ndarray:
    """(B, N) int64: each vehicle's connected group, labelled by its smallest agent index (the
    components of the links that work in either direction)."""
    either = delivered | np.swapaxes(delivered, 1, 2)
    closed = np.empty_like(either)
    _closure(either, closed)
    return np.argmax(closed, axis=2).astype(np.int64)


@dataclass(frozen=True)
class Bid:
    """An auction bid: ``sender``'s best value J(Θ_i | Θ_K) in ``round`` (units of J)."""

    sender: int
    round: int
    value: float

    @property
    def size_bytes(self) -> int:
        return BID_BYTES


@dataclass(frozen=True)
class Plan:
    """An auction award: ``sender`` won ``round`` and fixes its path, whose poses it sends.

    Attributes:
        sender: the winner's agent index.
        round: the auction round it won.
        kind: "uav" or "ugv" (the camera whose P_D the receivers apply along the path).
        positions: (n+1, 2) float64 (north, east) metres of the path's poses, depth 0 to n.
    """

    sender: int
    round: int
    kind: str
    positions: np.ndarray

    @property
    def size_bytes(self) -> int:
        return plan_bytes(len(self.positions) - 1)


Message = Bid | Plan


class Network:
    """The links of one decision, as the planners' messages travel over them.

    A message goes from its sender to the vehicles that hear it this step (``heard[:, sender]``);
    the network counts the sends and bytes of each (see the module docstring).

    Args:
        heard: (N, N) bool ``[receiver, sender]`` (:func:`reach`).
        delivered: (N, N) bool ``[receiver, sender]``, the working directions (:func:`deliver`).
        relay: whether messages hop (the count of sends).
    """

    def __init__(self, heard: np.ndarray, delivered: np.ndarray, relay: bool) -> None:
        self.heard = np.asarray(heard, dtype=bool)
        self.relay = bool(relay)
        #: (N,) int64 broadcasts one message of each sender takes.
        self.sends_per_message = sends(np.asarray(delivered, dtype=bool)[None], relay)[0]
        #: Messages (sends) and bytes counted since construction.
        self.messages = 0
        self.bytes = 0

    @classmethod
    def full(cls, n: int) -> Network:
        """Every vehicle hears every other directly (``comms.model="full"``)."""
        everyone = np.ones((n, n), dtype=bool)
        return cls(everyone, everyone, relay=False)

    def broadcast(self, message: Message) -> tuple[int, ...]:
        """Send ``message`` from its sender; the receivers (other than the sender), in agent order."""
        sender = message.sender
        count = int(self.sends_per_message[sender])
        self.messages += count
        self.bytes += count * message.size_bytes
        return tuple(int(i) for i in np.flatnonzero(self.heard[:, sender]) if i != sender)
