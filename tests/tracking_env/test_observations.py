"""The observation kernels' helpers against numpy."""

import numpy as np
import pytest

from tracking_env.observations import _peak


def test_peak_is_numpys_max_of_non_negative_values() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        values = rng.random(int(rng.integers(1, 3000))) ** 3
        values[rng.random(values.size) < 0.3] = 0.0
        assert _peak(values) == values.max()


@pytest.mark.parametrize(
    "values", [[0.0], [0.0, 0.0], [np.inf, 1.0], [5e-324, 0.0], [0.0, 1e308, 2.0], [1.0, np.nan, np.inf]]
)
def test_peak_keeps_the_edge_cases_of_numpys_max(values: list[float]) -> None:
    arr = np.array(values)
    got, want = _peak(arr), arr.max()
    assert got == want or (np.isnan(got) and np.isnan(want))
