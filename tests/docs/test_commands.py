"""Every command line of the pages' shell blocks names options that exist.

The shell blocks of README.md and docs/ do not run here (they train and evaluate for minutes to
hours), but each ``python -m baselines.evaluate``, ``training.train`` or ``training.imitation``
line in them is parsed by that program's own parser, and the evaluation's scenarios, policies and
``--set`` fields are checked as the program checks them before its first episode: a renamed
option or field fails here. A line with a shell variable (``$K``) is left out.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import re
import shlex
from collections.abc import Callable

import pytest
from markdown_examples import PAGES, ROOT, blocks

from baselines import evaluate
from training import imitation, train, value

SHELL = {"bash", "sh", "shell", "console"}


def _check_evaluate(argv: list[str]) -> None:
    parser = evaluate._parser()
    args = parser.parse_args(argv)
    if args.backend == "ray" and importlib.util.find_spec("ray") is None:
        args.backend = "processes"  # Ray lives in a venv of its own; the rest is checked here
    evaluate._groups_from_args(parser, args)


PROGRAMS: dict[str, Callable[[list[str]], object]] = {
    "baselines.evaluate": _check_evaluate,
    "training.train": lambda argv: train.build_parser().parse_args(argv),
    "training.imitation": lambda argv: imitation.build_parser().parse_args(argv),
    "training.value": lambda argv: value.build_parser().parse_args(argv),
}


def commands() -> list[tuple[str, str, list[str]]]:
    """(where, program, arguments) of every documented command line of the programs above."""
    found = []
    for page in PAGES:
        for block in blocks(page.read_text(encoding="utf-8")):
            if block.language not in SHELL:
                continue
            text = block.body.replace("\\\n", " ")
            for line in text.splitlines():
                for part in re.split(r"&&|\|\||;", line.split(" #", 1)[0]):
                    words = shlex.split(part.strip()) if part.strip() else []
                    documented = len(words) >= 3 and words[0].startswith("python") and words[1] == "-m"
                    if documented and words[2] in PROGRAMS and "$" not in part:
                        where = f"{page.relative_to(ROOT).as_posix()}:{block.start}"
                        found.append((where, words[2], words[3:]))
    return found


ALL = commands()


@pytest.mark.parametrize(("where", "program", "argv"), ALL, ids=[f"{w} {p}" for w, p, _ in ALL])
def test_a_documented_command_parses(where: str, program: str, argv: list[str]) -> None:
    errors = io.StringIO()
    try:
        with contextlib.redirect_stderr(errors):
            PROGRAMS[program](argv)
    except SystemExit as exit_:
        pytest.fail(
            f"{where}: python -m {program} {shlex.join(argv)} is refused:\n{errors.getvalue()} ({exit_})"
        )


def test_the_pages_document_the_evaluation_and_training() -> None:
    assert {"baselines.evaluate", "training.train"} <= {program for _, program, _ in ALL}


def test_a_renamed_option_is_refused() -> None:
    parser = evaluate._parser()
    with contextlib.redirect_stderr(io.StringIO()), pytest.raises(SystemExit):
        parser.parse_args(["--scenario", "fig9", "--episodes-per-group", "3", "--out", "x"])
