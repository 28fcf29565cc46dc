"""Running the cells of a chapter that the tests compare with the library.

A chapter that writes a simplified version of a library function by hand
tags those cells ``simplified``; the agreement tests run only those cells and
check that what they define agrees with ``surprise_lib``.
"""

from __future__ import annotations

import math
from pathlib import Path

import nbformat
import numpy as np
import torch

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def simplified(notebook: str, **namespace) -> dict:
    """Run the notebook's cells tagged ``simplified`` and return what they define.

    ``namespace`` adds names the cells expect to be defined by earlier,
    untagged cells (``math``, ``np`` and ``torch`` are always there).
    """
    nb = nbformat.read(NOTEBOOKS / notebook, as_version=4)
    scope = {"math": math, "np": np, "torch": torch, **namespace}
    cells = [c for c in nb.cells if "simplified" in c.metadata.get("tags", [])]
    assert cells, f"{notebook} has no cell tagged 'simplified'"
    for cell in cells:
        exec(compile(cell.source, f"{notebook}:simplified", "exec"), scope)
    return scope
