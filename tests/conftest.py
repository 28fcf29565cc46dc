"""Shared fixtures: one build of the book per test session.

`make test` copies the book sources (``_config.yml``, ``book/``, ``notebooks/``)
into ``build/book-src``, lets nbmake execute the copied notebooks in place
(``--overwrite``) and then runs these tests with ``BOOK_SRC`` pointing at the
copy. Without ``BOOK_SRC`` (``pytest tests`` alone) the fixture makes its own
copy in a temporary folder and executes its notebooks with nbmake first.

Either way the book is then built from the executed copy with execution off,
with warnings as errors, and the built site is shared by the book and browser
tests.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent  # the virtual environment running the tests
# The committed results travel with the chapters that plot them.
BOOK_SOURCES = ("_config.yml", "book", "notebooks", "results", "plans", "sweeps", "studies")
TOC = Path("book") / "_toc.yml"


@dataclass(frozen=True)
class BookBuild:
    """The outcome of building the book once."""

    src: Path  # the executed copy of the sources
    html: Path  # the built site (``<src>/book/_build/html``)
    returncode: int
    log: str  # jupyter-book's stdout and stderr

    def log_tail(self, lines: int = 60) -> str:
        return "\n".join(self.log.splitlines()[-lines:])


def _tool(name: str) -> str:
    """A command-line tool from the running virtual environment, else from PATH."""
    candidate = BIN / name
    if candidate.exists():
        return str(candidate)
    found = shutil.which(name)
    if found is None:
        pytest.fail(f"{name} is not installed (expected at {candidate})")
    return found


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    # The tools of the virtual environment come first, as when it is activated.
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


def _copy_sources(dest: Path) -> None:
    """Copy the book's sources as `make test` does (built output left behind)."""
    subprocess.run(["bash", str(REPO / "book" / "install_assets.sh")], check=True)
    ignore = shutil.ignore_patterns("_build", ".ipynb_checkpoints", "__pycache__")
    for name in BOOK_SOURCES:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, dest / name, ignore=ignore)
        elif source.exists():
            shutil.copy2(source, dest / name)


def _execute_notebooks(src: Path) -> None:
    """Run every copied notebook once with nbmake, writing the outputs back."""
    notebooks = sorted((src / "notebooks").glob("*.ipynb")) + sorted((src / "book").glob("*.ipynb"))
    if not notebooks:
        return
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "--nbmake", "--nbmake-timeout=1800", "--overwrite"]
        + ["-q", "-p", "no:cacheprovider"]
        + [str(nb) for nb in notebooks],
        cwd=src,
        env=_environment(),
        capture_output=True,
        text=True,
    )
    if result.returncode != 0:
        tail = "\n".join((result.stdout + result.stderr).splitlines()[-60:])
        pytest.fail(f"executing the notebooks with nbmake failed:\n{tail}")


def _config_without_execution(src: Path) -> Path:
    """Write the book's configuration with notebook execution switched off."""
    config = yaml.safe_load((src / "_config.yml").read_text(encoding="utf8"))
    config.setdefault("execute", {})["execute_notebooks"] = "off"
    path = src / "_config.test.yml"
    path.write_text(yaml.safe_dump(config, sort_keys=False), encoding="utf8")
    return path


def build_book(src: Path) -> BookBuild:
    """Build the book in ``src`` (already executed) with warnings as errors."""
    config = _config_without_execution(src)
    html = src / "book" / "_build" / "html"
    shutil.rmtree(src / "book" / "_build", ignore_errors=True)
    result = subprocess.run(
        [
            _tool("jupyter-book"),
            "build",
            str(src),
            "--config",
            str(config),
            "--toc",
            str(src / TOC),
            "--path-output",
            str(src / "book"),
            "-W",
            "-n",
            "--keep-going",
        ],
        cwd=src,
        env=_environment(),
        capture_output=True,
        text=True,
    )
    return BookBuild(src, html, result.returncode, result.stdout + result.stderr)


@pytest.fixture(scope="session")
def book_src(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The executed copy of the book sources."""
    given = os.environ.get("BOOK_SRC")
    if given:
        src = Path(given)
        if not src.is_absolute():
            src = (Path.cwd() / src) if (Path.cwd() / src).exists() else REPO / src
        if not (src / "_config.yml").exists():
            pytest.fail(f"BOOK_SRC={given} holds no _config.yml")
        return src.resolve()
    src = tmp_path_factory.mktemp("book-src")
    _copy_sources(src)
    _execute_notebooks(src)
    return src


@pytest.fixture(scope="session")
def book_build(book_src: Path) -> BookBuild:
    """One build of the book per session (the browser tests reuse it)."""
    return build_book(book_src)


@pytest.fixture(scope="session")
def book_html(book_build: BookBuild) -> Path:
    """The built site's folder; fails at once if the build did not succeed."""
    if book_build.returncode != 0 or not (book_build.html / "index.html").exists():
        pytest.fail(
            f"the book build failed (exit code {book_build.returncode}):\n{book_build.log_tail()}"
        )
    return book_build.html


@pytest.fixture(scope="session")
def toc_files(book_src: Path) -> list[str]:
    """Every page of the toc, as a path without suffix (``notebooks/01_...``)."""
    toc = yaml.safe_load((book_src / TOC).read_text(encoding="utf8"))
    files = [toc["root"]]

    def walk(entries: list[dict]) -> None:
        for entry in entries:
            if "file" in entry:
                files.append(entry["file"])
            for key in ("parts", "chapters", "sections"):
                walk(entry.get(key, []))

    walk(toc.get("parts", []) + toc.get("chapters", []))
    return files
