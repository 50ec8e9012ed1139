"""The example collector itself: what it runs, what it compares, which pages it refuses."""

from __future__ import annotations

from pathlib import Path

import markdown_examples
import pytest
from markdown_examples import PageError, examples, matches

PAGE = """# A page

Some text.

```python
print(6 * 7)
```

```text
42
```

<!-- example: skip needs the torchrl extra -->
```python
import torchrl
```

- a list item with an indented example:

  ```python
  x = 1
  ```

<!-- example: continued -->
```python
print(x + 1)
```

```text
2
```

```bash
echo not python
```
"""


@pytest.fixture
def page(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(markdown_examples, "ROOT", tmp_path)

    def write(text: str) -> Path:
        path = tmp_path / "page.md"
        path.write_text(text)
        return path

    return write


def test_examples_their_outputs_skips_and_continuations(page) -> None:
    found = examples(page(PAGE))
    assert [(e.line, e.code, e.expected, e.skip_reason) for e in found] == [
        (5, "print(6 * 7)", "42", None),
        (14, "import torchrl", None, "needs the torchrl extra"),
        (20, "x = 1", "", None),
        (25, "print(x + 1)", "2", None),
    ]
    assert found[3].setup == ["x = 1"] and found[0].name == "page.md:5"


def test_a_changed_number_does_not_match() -> None:
    assert matches("42.0 True", "42.0 True\n")
    assert not matches("36.0 True", "42.0 True\n")
    assert not matches("(64, 2)", "(64, 2)\nmore\n")
    assert matches("first ... last", "first 1 2 3 last")
    assert not matches("first ... last", "first 1 2 3 least")
    assert matches("a  \n\n", "a")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<!-- example: skip -->\n```python\nx\n```\n", "needs a reason"),
        ("<!-- example: skip slow -->\n```python\nprint(1)\n```\n\n```text\n1\n```\n", "nothing checks"),
        ("<!-- example: later -->\n```python\nx\n```\n", "unknown example directive"),
        ("<!-- example: continued -->\n```python\nx\n```\n", "follows no example"),
        ("<!-- example: skip why -->\n```bash\nls\n```\n", "before a 'bash' block"),
        ("```python\nx = 1\n", "never closed"),
    ],
)
def test_a_page_that_breaks_the_rules_is_refused(page, text: str, message: str) -> None:
    with pytest.raises(PageError, match=message):
        examples(page(text))


def test_a_text_block_after_prose_is_not_output(page) -> None:
    found = examples(page("```python\npass\n```\n\nThe layout:\n\n```text\ntracking_env/\n```\n"))
    assert [e.expected for e in found] == [""]


def test_a_longer_fence_holds_a_shorter_one(page) -> None:
    found = examples(page("````markdown\n```python\nprint(1)\n```\n````\n"))
    assert found == []
