"""ruff finds nothing to fix: lint rules and formatting (settings in pyproject.toml)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def ruff() -> list[str]:
    beside = Path(sys.executable).parent / "ruff"
    if beside.exists():
        return [str(beside)]
    if shutil.which("ruff"):
        return ["ruff"]
    return [sys.executable, "-m", "ruff"]


@pytest.mark.parametrize(
    "args", [["check", "."], ["format", "--check", "."]], ids=["check", "format"]
)
def test_ruff(args: list[str]) -> None:
    result = subprocess.run(
        [*ruff(), args[0], "--no-cache", *args[1:]], cwd=REPO, capture_output=True, text=True
    )
    assert result.returncode == 0, f"ruff {' '.join(args)} found problems:\n" + (
        result.stdout + result.stderr
    )
