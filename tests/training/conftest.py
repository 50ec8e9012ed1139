"""The training tests run torch on one thread: small batches gain nothing from more on a
2-core machine, and several threads per test worker oversubscribe the cores."""

import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def dataset(tmp_path_factory):
    """Two recorded episodes of the auction on the first test city, shortened to 40 s (20 steps)."""
    from training.imitation import record

    out = tmp_path_factory.mktemp("data") / "auction"
    record(steps=41, seed=3, out=out, heldout="heldout:cities", gamma=0.9, overrides={"duration_s": 40.0})
    return out
