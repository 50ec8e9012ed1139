"""Speed of the world core: belief predict and update, P_D lookups, line-of-sight tables.

Run: ``python benchmarks/core.py``. Prints one figure per line; nothing is asserted.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._timing import per_call_us, row
from tracking_env.belief import BeliefFilter
from tracking_env.city import build_city
from tracking_env.config import make_config
from tracking_env.grid import multiply_window
from tracking_env.sensors import SensorModel
from tracking_env.vehicles import UGVDynamics
from tracking_env.visibility import (
    build_clear_table,
    clear_memory_cache,
    load_clear_table,
    window_radius_cells,
)


def main() -> None:
    config = make_config("fig9")
    city = build_city(config)
    sensors = SensorModel(config, city, disk_cache=False)
    belief_filter = BeliefFilter.from_config(config, city)
    belief = belief_filter.uniform()
    uav, ugv = (-40.0, 12.0), (0.0, 20.0)
    miss = np.ones(city.grid.shape)

    def two_sensor_likelihood() -> np.ndarray:
        like = miss.copy()
        for kind, (north, east) in (("uav", uav), ("ugv", ugv)):
            multiply_window(like, *sensors.miss_likelihood(sensors.pd_window(kind, north, east)))
        return like

    likelihood = two_sensor_likelihood()
    predict = per_call_us(lambda: belief_filter.predict(belief))
    update = per_call_us(lambda: belief_filter.update(belief, likelihood))
    print(
        f"paper map, grid {city.grid.rows}x{city.grid.cols}, belief (8, 49, 49), {config.belief_moves_per_step:g} cell moves per step"
    )
    print(row("belief predict, one env step", predict, "µs"))
    print(row("belief update, two sensors' likelihood", update, "µs"))
    print(row("belief predict + update", predict + update, "µs"))
    fused = per_call_us(lambda: belief_filter.predict_update(belief, likelihood))
    print(row("belief predict_update (the env's step, one pass)", fused, "µs"))
    config32 = make_config("fig9", belief={"precision": "float32"})
    filter32 = BeliefFilter.from_config(config32, city)
    belief32 = filter32.uniform()
    fused32 = per_call_us(lambda: filter32.predict_update(belief32, likelihood))
    print(row("belief predict_update, float32 belief", fused32, "µs"))
    print(row("P_D window lookup, UAV", per_call_us(lambda: sensors.pd_window("uav", *uav)), "µs"))
    print(row("P_D window lookup, UGV", per_call_us(lambda: sensors.pd_window("ugv", *ugv)), "µs"))
    print(row("two sensors' miss likelihood", per_call_us(two_sensor_likelihood), "µs"))
    for kind, height, reach in (
        ("UAV", config.uav.altitude_m, config.uav.footprint_radius_m),
        ("UGV", config.ugv.camera_height_m, config.ugv.footprint_side_m / 2),
    ):
        radius = window_radius_cells(reach, config.grid.cell_size_m)
        start = time.perf_counter()
        build_clear_table(city, height, config.sensor.target_height_m, radius)
        millis = 1e3 * (time.perf_counter() - start)
        print(row(f"line-of-sight table build, {kind} (window radius {radius} cells)", millis, "ms"))
    with tempfile.TemporaryDirectory() as cache:
        clear_memory_cache()  # so that the first load builds the table and writes it to disk
        load_clear_table(city, config.uav.altitude_m, config.sensor.target_height_m, 9, cache_dir=cache)
        clear_memory_cache()
        start = time.perf_counter()
        load_clear_table(city, config.uav.altitude_m, config.sensor.target_height_m, 9, cache_dir=cache)
        millis = 1e3 * (time.perf_counter() - start)
        print(row("line-of-sight table load from the disk cache, UAV", millis, "ms"))
    ugv_dynamics = UGVDynamics(config, city)
    starts = np.array([ugv_dynamics.sample_start(np.random.default_rng(k))[:2] for k in range(200)])
    masks = iter(range(10**9))

    def fresh_mask() -> None:
        # A new position each call, so the cache never answers.
        k = next(masks)
        ugv_dynamics.action_mask(np.array([*(starts[k % 200] + (0.0, 1e-3 * (k // 200 + 1))), 0.0, 0.0]))

    print(row("UGV move mask at a new position (uncached)", per_call_us(fresh_mask), "µs"))


if __name__ == "__main__":
    main()
