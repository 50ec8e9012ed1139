"""How the heights the paper does not give change who sees what: the target point's height
(``sensor.target_height_m``, ours 0.5 m) and the UGV camera's (``ugv.camera_height_m``, ours 1 m).

For each building height of the sweeps and each alternative height, it counts the (sensor cell,
target cell) pairs with P_D > 0 (inside the footprint, line of sight clear) under our value and
under the alternative, and the pairs whose visibility differs; UAV sensors over every cell, UGV
sensors over the road cells only (where a UGV can be). A height that changes no pair changes
no episode. Writes a JSON file and prints a table (docs/readings.md).

Usage: python docs/readings_visibility.py --out docs/results/readings/visibility.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from baselines.evaluate import scenario_config
from tracking_env.city import build_city
from tracking_env.config import Config
from tracking_env.roads import road_graph
from tracking_env.sensors import SensorModel

BUILDING_HEIGHTS_M = (20.0, 40.0, 60.0, 80.0, 100.0)
TARGET_HEIGHTS_M = (0.0, 1.5)
UGV_CAMERA_HEIGHTS_M = (0.5, 2.0)


def seen_pairs(config: Config, kind: str) -> np.ndarray:
    """(cells, S, S) bool: P_D > 0 for a ``kind`` camera at each cell centre (UGV: road cells only)."""
    city = build_city(config)
    sensors = SensorModel(config, city)
    seen = sensors.pd_table(kind) > 0.0
    if kind == "ugv":
        seen = seen & road_graph(config, city).cells.reshape(-1)[:, None, None]
    return seen


def compare(base: Config, kind: str, field: str, values: tuple[float, ...]) -> list[dict]:
    """Rows of pairs seen under ``base`` and under each value of ``sensor.``/``ugv.`` ``field``."""
    ours = seen_pairs(base, kind)
    section, name = field.split(".")
    rows = []
    for value in values:
        other = seen_pairs(base.replace(**{section: {name: value}}), kind)
        rows.append(
            {
                "camera": kind,
                "field": field,
                "ours": getattr(getattr(base, section), name),
                "value": value,
                "pairs_seen_ours": int(ours.sum()),
                "pairs_seen_value": int(other.sum()),
                "pairs_differing": int((ours != other).sum()),
            }
        )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rows = []
    for height in BUILDING_HEIGHTS_M:
        base = scenario_config("fig13", {"city.height_min_m": height, "city.height_max_m": height})
        found = compare(base, "uav", "sensor.target_height_m", TARGET_HEIGHTS_M)
        found += compare(base, "ugv", "sensor.target_height_m", TARGET_HEIGHTS_M)
        found += compare(base, "ugv", "ugv.camera_height_m", UGV_CAMERA_HEIGHTS_M)
        rows += [{"building_height_m": height, **row} for row in found]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=2) + "\n")
    print("buildings m | camera | field | ours -> value | pairs seen (ours, value) | differing")
    for row in rows:
        print(
            f"{row['building_height_m']:g} | {row['camera']} | {row['field']} | {row['ours']:g} -> {row['value']:g} | "
            f"{row['pairs_seen_ours']}, {row['pairs_seen_value']} | {row['pairs_differing']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
