"""The README is the front door: short, in the order a PettingZoo user reads, its test command the
one CI runs, and every link of it leading somewhere (the docs site checks its own links with
``mkdocs build --strict``; the README is not part of the site)."""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
_LINK = re.compile(r"\]\((?P<target>[^)\s]+)\)")
_HEADING = re.compile(r"^#{1,6}\s+(?P<text>.+?)\s*#*\s*$", re.MULTILINE)


def slug(heading: str) -> str:
    """A heading's anchor as the docs' table of contents makes it (Python-Markdown's slugify)."""
    text = unicodedata.normalize("NFKD", heading).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors(page: Path) -> set[str]:
    """The anchors of a Markdown page's headings (outside code blocks)."""
    text = re.sub(
        r"^(`{3,}|~{3,}).*?^\1", "", page.read_text(encoding="utf-8"), flags=re.MULTILINE | re.DOTALL
    )
    return {slug(m["text"]) for m in _HEADING.finditer(text)}


def test_the_readme_fits_in_15000_bytes() -> None:
    assert len(README.read_bytes()) <= 15_000


def test_the_readme_reads_in_the_order_a_pettingzoo_user_expects() -> None:
    headings = re.findall(r"^## (.+)$", README.read_text(encoding="utf-8"), flags=re.MULTILINE)
    assert headings == [
        "Install",
        "Quick start",
        "The main job",
        "Tests",
        "Environment card",
        "What is in the box",
        "Results",
        "Citation",
        "Documentation",
    ]


def test_the_readme_test_command_is_the_first_command_ci_runs() -> None:
    ci = [
        line for line in (ROOT / ".ci" / "run").read_text().splitlines() if line and not line.startswith("#")
    ]
    first = next(line for line in ci if "pytest" in line).removesuffix(" || exit $?")
    assert first.startswith("python3 -m venv .venv && ")
    assert f"```bash\n{first}\n```" in README.read_text(encoding="utf-8")


def test_every_relative_link_of_the_readme_resolves() -> None:
    broken = []
    for match in _LINK.finditer(README.read_text(encoding="utf-8")):
        target = match["target"]
        if re.match(r"^[a-z]+://", target):
            continue
        path, _, anchor = target.partition("#")
        file = (ROOT / path) if path else README
        if not file.exists() or (anchor and (file.suffix != ".md" or anchor not in anchors(file))):
            broken.append(target)
    assert broken == []


def test_slugs_are_the_tables_of_contents() -> None:
    assert slug("What happens to `--out`, and when") == "what-happens-to-out-and-when"
    assert (
        slug("Figs. 13 and 14: building height and density") == "figs-13-and-14-building-height-and-density"
    )
    assert slug("The network's view of the belief") == "the-networks-view-of-the-belief"
