"""The chapters whose prose reads live runs type none of the numbers those runs
compute: every one reaches the prose through myst-nb's glue (see
``tests/prose_numbers.py`` for the two rules).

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
from prose_numbers import NUMBER, flagged, settings, unexplained

REPO = Path(__file__).resolve().parents[1]
# The chapters whose prose reads their own live runs.
LIVE = ["05_exploring_by_surprise", "06_behaviour_cloning", "07_balancing_teacher"]
PASTE = re.compile(r"\{glue:text\}`([\w-]+)(?::[^`]*)?`")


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


def pasted(nb: nbformat.NotebookNode) -> list[str]:
    return [key for c in nb.cells if c.cell_type == "markdown" for key in PASTE.findall(c.source)]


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
    for key in dict.fromkeys(keys):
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
