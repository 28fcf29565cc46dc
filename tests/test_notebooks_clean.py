"""Committed notebooks carry no outputs: the book and nbmake produce them."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import nbformat
import pytest

REPO = Path(__file__).resolve().parents[1]


def committed_notebooks() -> list[Path]:
    """The notebooks git tracks under notebooks/ and book/ (the chapters and the
    Fidelity notes; all on disk outside a git checkout)."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "--", "notebooks/*.ipynb", "book/*.ipynb"],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        return sorted((REPO / "notebooks").glob("*.ipynb")) + sorted(
            (REPO / "book").glob("*.ipynb")
        )
    return sorted(REPO / name for name in listed if (REPO / name).exists())


@pytest.mark.parametrize("path", committed_notebooks(), ids=lambda p: p.name)
def test_notebook_is_stripped(path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    dirty = [
        f"cell {i}: {len(cell.outputs)} output(s), execution count {cell.execution_count}"
        for i, cell in enumerate(nb.cells)
        if cell.cell_type == "code" and (cell.outputs or cell.execution_count is not None)
    ]
    assert not dirty, f"{path.name} has outputs; clear them before committing:\n" + "\n".join(dirty)
    assert "widgets" not in nb.metadata, f"{path.name} stores widget state; clear it"
    # nbformat.read fills in a missing cell id with a warning, and a later
    # nbformat refuses the notebook: the file itself must carry them.
    cells = json.loads(path.read_text(encoding="utf8"))["cells"]
    missing = [i for i, cell in enumerate(cells) if "id" not in cell]
    assert not missing, f"{path.name}: cells {missing} have no id"
    ids = [cell["id"] for cell in cells]
    assert len(set(ids)) == len(ids), f"{path.name}: cell ids repeat"


# The book shows code in a column about 88 characters wide; notebooks/ruff.toml
# formats the chapters at that width and no cell opts out of the formatter.
CODE_WIDTH = 88
NEVER_SHOWN = {"remove-cell", "remove-input"}


@pytest.mark.parametrize("path", committed_notebooks(), ids=lambda p: p.name)
def test_code_fits_the_page(path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    problems = []
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        for n, line in enumerate(cell.source.splitlines(), start=1):
            if "fmt: skip" in line or "fmt: off" in line:
                problems.append(f"cell {i} line {n} opts out of the formatter: {line.strip()}")
            shown = not NEVER_SHOWN & set(cell.metadata.get("tags", []))
            if shown and len(line) > CODE_WIDTH:
                problems.append(f"cell {i} line {n} has {len(line)} characters: {line.strip()}")
    assert not problems, f"{path.name}:\n" + "\n".join(problems)
