"""No chapter types a number that its cells compute: every one reaches the
prose through myst-nb's glue or through Markdown a cell generates (see
``tests/prose_numbers.py`` for the two rules). And the chapters that report
experiments read as lessons: short paragraphs, numbers in tables.

The check cannot pass vacuously: each chapter must paste glued numbers into its
prose, every pasted key must have a glued value in the executed notebook, and
typing any of those values back into the prose in place of its key must be
caught.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import nbformat
import pytest
from prose_numbers import (
    NUMBER,
    SKIPPED,
    dense_paragraphs,
    flagged,
    generated_markdown,
    settings,
    unexplained,
    written_markdown,
)

REPO = Path(__file__).resolve().parents[1]
# Every chapter: each one computes numbers, from live runs or committed ones.
LIVE = sorted(p.stem for p in (REPO / "notebooks").glob("[0-9][0-9]_*.ipynb"))
# The chapters that report the experiments, once read as audits.
LESSONS = [
    "08_identical_agents",
    "09_heterogeneous_students",
    "10_what_the_teacher_shows",
    "11_weighing_surprises",
]
PASTE = re.compile(r"\{glue:text\}`([\w-]+)(?::[^`]*)?`")
SOLUTION = SKIPPED[0]  # a folded solution, which the rules leave out


def glued(nb: nbformat.NotebookNode) -> dict[str, str]:
    """Every glued value of an executed notebook, as the book shows it."""
    values = {}
    for cell in nb.cells:
        for output in cell.get("outputs", []) if cell.cell_type == "code" else []:
            book = output.get("metadata", {}).get("scrapbook", {})
            if "name" in book:
                name = book["name"]
                text = output["data"][book.get("mime_prefix", "") + "text/plain"]
                try:
                    values[name] = str(ast.literal_eval(text))
                except (SyntaxError, ValueError):
                    values[name] = text
    return values


def pasted(nb: nbformat.NotebookNode, solutions: bool = True) -> list[str]:
    """The glued keys the Markdown pastes; ``solutions=False``: outside the folded
    solutions of the exercises, which the rules do not read."""
    sources = [c.source for c in nb.cells if c.cell_type == "markdown"]
    if not solutions:
        sources = [SOLUTION.sub("", source) for source in sources]
    return [key for source in sources for key in PASTE.findall(source)]


def typed_back(nb: nbformat.NotebookNode, key: str, value: str) -> nbformat.NotebookNode:
    """A copy of ``nb`` with the first paste of ``key`` replaced by ``value``."""
    copy = nbformat.from_dict(nb)
    for cell in copy.cells:
        if cell.cell_type == "markdown" and key in cell.source:
            cell.source = re.sub(r"\{glue:text\}`" + re.escape(key) + r"(?::[^`]*)?`",
                                 value, cell.source, count=1)  # fmt: skip
            return copy
    raise AssertionError(f"{key} is not pasted")


@pytest.mark.parametrize("chapter", LIVE)
def test_committed_prose_types_only_settings_and_listed_constants(chapter: str) -> None:
    nb = nbformat.read(REPO / "notebooks" / f"{chapter}.ipynb", as_version=4)
    found = unexplained(nb)
    assert not found, "typed numbers that are neither settings nor listed constants:\n" + "\n".join(
        map(str, found)
    )


@pytest.mark.book
@pytest.mark.parametrize("chapter", LIVE)
def test_executed_prose_pastes_what_the_cells_compute(book_src: Path, chapter: str) -> None:
    nb = nbformat.read(book_src / "notebooks" / f"{chapter}.ipynb", as_version=4)
    values, keys = glued(nb), pasted(nb)
    assert len(set(keys)) >= 3, f"{chapter} pastes {len(set(keys))} glued values"
    missing = sorted(set(keys) - set(values))
    assert not missing, f"pasted but never glued: {missing}"
    found = flagged(nb)
    assert not found, "typed numbers that the cells print:\n" + "\n".join(map(str, found))
    # Typing a glued number back in is caught, by both rules.
    fixed = settings(nb)
    numeric = {}
    # Keys pasted in the rules' prose: one pasted only into a folded solution
    # reports the reader's own exercise, which the rules do not read.
    for key in dict.fromkeys(pasted(nb, solutions=False)):
        match = NUMBER.fullmatch(values[key].strip())
        if match and match.group(0) and float(values[key].replace(",", "")) not in fixed:
            number = float(values[key].replace(",", ""))
            if number >= 10 or "." in values[key]:
                numeric[key] = values[key]
    assert numeric, f"{chapter} pastes no number that the rules could check"
    for key, value in numeric.items():
        mutated = typed_back(nb, key, value)
        assert unexplained(mutated), f"typing {key} = {value} back in is not caught"
        assert flagged(mutated), f"typing {key} = {value} back in is not matched to the outputs"


def test_every_chapter_is_checked() -> None:
    assert len(LIVE) >= 13 and "05_exploring_by_surprise" in LIVE


@pytest.mark.parametrize("chapter", LESSONS)
def test_written_paragraphs_are_short(chapter: str) -> None:
    nb = nbformat.read(REPO / "notebooks" / f"{chapter}.ipynb", as_version=4)
    found = dense_paragraphs(written_markdown(nb))
    assert not found, "paragraphs too long or too full of numbers:\n" + "\n".join(map(str, found))


@pytest.mark.book
@pytest.mark.parametrize("chapter", LESSONS)
def test_generated_paragraphs_are_short(book_src: Path, chapter: str) -> None:
    nb = nbformat.read(book_src / "notebooks" / f"{chapter}.ipynb", as_version=4)
    generated = generated_markdown(nb)
    assert generated, f"{chapter} generates no Markdown"
    found = dense_paragraphs(generated)
    assert not found, "paragraphs too long or too full of numbers:\n" + "\n".join(map(str, found))


def test_a_dense_paragraph_is_caught() -> None:
    numbers = "Seeds 0, 3 and 7 reached 91.2, 88.0 and 75.5 in epochs 12, 40 and 51."
    assert dense_paragraphs([(0, numbers)])
    assert dense_paragraphs([(0, "word " * 150)])
    short = "The balancing Teacher keeps the flag on most seeds; the table says which."
    assert not dense_paragraphs([(0, short + "\n\n" + short)])
    # Code, display maths and tables are not paragraphs.
    assert not dense_paragraphs([(0, "```python\n" + numbers + "\n```\n\n| " + numbers)])


def test_a_number_after_a_directive_is_still_prose() -> None:
    """A directive's closing fence is not inline code: the prose after it, up
    to the next backtick, is checked like any other."""
    from prose_numbers import typed_numbers

    source = "```{admonition} In this chapter\n:class: tip\nIt needs 114 weights.\n```\n\n"
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell(source + "Now 2017, `x`.")])
    assert [t.text for t in typed_numbers(nb)] == ["114", "2017"]
