"""The training tests run torch on one thread: small batches gain nothing from more on a
2-core machine, and several threads per test worker oversubscribe the cores. The fixture
``no_unpickling`` proves that a load unpickles nothing."""

import contextlib
import pickle
from collections.abc import Callable, Iterator
from typing import Any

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


class _RefusingUnpickler(pickle.Unpickler):
    """An unpickler that refuses to load: a class still, since torch subclasses
    ``pickle.Unpickler`` when it first imports its compiler (which a model built on the meta
    device may do inside the check)."""

    def load(self) -> Any:
        raise AssertionError("something unpickled")


def _refuse(*args: Any, **kwargs: Any) -> None:
    raise AssertionError("something unpickled")


@pytest.fixture
def no_unpickling(monkeypatch: pytest.MonkeyPatch) -> Callable[[], contextlib.AbstractContextManager[None]]:
    """A context manager inside which ``pickle.load``, ``pickle.loads``, ``pickle.Unpickler(...).load``
    and ``torch.load`` raise ``AssertionError("something unpickled")``."""

    @contextlib.contextmanager
    def refused() -> Iterator[None]:
        with monkeypatch.context() as patch:
            patch.setattr(pickle, "loads", _refuse)
            patch.setattr(pickle, "load", _refuse)
            patch.setattr(pickle, "Unpickler", _RefusingUnpickler)
            patch.setattr(torch, "load", _refuse)
            yield

    return refused
