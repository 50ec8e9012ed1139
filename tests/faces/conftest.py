"""The library recipes of docs/libraries.md, read from the page so that the tests run them as written."""

from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import pytest

LIBRARIES_PAGE = Path(__file__).resolve().parents[2] / "docs" / "libraries.md"


def recipe_blocks(heading: str) -> list[str]:
    """The ```python blocks of the section of docs/libraries.md titled ``heading`` (a ``##`` or
    ``###`` line, given without its hashes), in order, up to the next heading of its level or above
    (lines inside code blocks are not headings).

    Raises:
        ValueError: no such heading, or a section without a Python block.
    """
    lines = LIBRARIES_PAGE.read_text(encoding="utf-8").splitlines()
    level, blocks, block, fenced = None, [], None, False
    for line in lines:
        if line.startswith("```"):
            fenced = not fenced
            if level is not None:
                if fenced and line == "```python":
                    block = []
                elif not fenced and block is not None:
                    blocks.append("\n".join(block) + "\n")
                    block = None
            continue
        if fenced:
            if block is not None:
                block.append(line)
            continue
        hashes = len(line) - len(line.lstrip("#"))
        if hashes and line[hashes : hashes + 1] == " ":
            if level is not None and hashes <= level:
                break
            if level is None and line[hashes + 1 :] == heading:
                level = hashes
    if level is None:
        raise ValueError(f"docs/libraries.md has no section {heading!r}")
    if not blocks:
        raise ValueError(f"section {heading!r} of docs/libraries.md has no python block")
    return blocks


def recipe_namespace(heading: str) -> dict:
    """A fresh module's namespace to run a recipe in, registered in ``sys.modules`` (as a script's
    ``__main__`` is) so that what pickles classes by reference, as BenchMARL does, finds them."""
    words = re.sub(r"\W+", "_", heading).strip("_").lower()
    module = types.ModuleType(f"recipe_{words}")
    sys.modules[module.__name__] = module
    return module.__dict__


def run_recipe(heading: str) -> dict:
    """Run the Python blocks of the section ``heading`` one after another in one namespace
    (:func:`recipe_namespace`); return it."""
    namespace = recipe_namespace(heading)
    for k, block in enumerate(recipe_blocks(heading)):
        exec(compile(block, f"docs/libraries.md ({heading}, block {k + 1})", "exec"), namespace)
    return namespace


@pytest.fixture
def recipe():
    """:func:`run_recipe`: ``recipe(heading)`` runs that section's blocks and returns their namespace."""
    return run_recipe


@pytest.fixture
def namespace_for():
    """:func:`recipe_namespace`."""
    return recipe_namespace


@pytest.fixture
def recipe_blocks_of():
    """:func:`recipe_blocks`: ``recipe_blocks_of(heading)`` gives that section's blocks."""
    return recipe_blocks


@pytest.fixture
def one_torch_thread():
    """torch on one thread for the test (the machine's two cores are shared with the other tests)."""
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
