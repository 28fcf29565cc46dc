"""Numbers typed into a chapter's prose that its own cells compute.

A live run's numbers differ from machine to machine (bit-identity holds within
one CPU type only), so a number that a chapter's cells compute must reach its
prose through the computation: myst-nb's ``{glue:text}`` role, or Markdown
that a cell generates. This module finds the ones that were typed instead.

A typed number is one written in a Markdown cell's prose or maths, outside
code, links, cross-references and glue roles, and outside the folded solutions
of the exercises (they report what the reader's own exercise runs give). Two
rules, both run on executed notebooks:

- ``flagged``: a typed number that matches, at the precision it is typed
  with, a number printed by a code cell's output (text, tables, Markdown).
- ``unexplained`` (for chapters whose prose reads live runs): a typed number
  that is neither a setting of the chapter's code (``SEED = 6``,
  ``eta0_teacher=0.01``) nor one of the facts its notebook lists under
  ``metadata["prose_numbers"]["constants"]`` (a reward of 100, an episode of
  500 steps, a year). This rule catches a typed result whatever the machine
  that runs the check prints; the first cannot, where the typed number came
  from another machine.

Settings and constants are allowed by both rules.

Integers below 10 written as digits, and words below eleven ("ten seeds")
or as loose as "twenty" and "hundred", are left out: they stand for too many
things at once ("two panels", "a few hundred steps") to tell a result from
prose.

Run as a script to list what each rule finds (``--strict``: the second)::

    python tests/prose_numbers.py build/book-src/notebooks/05_*.ipynb
    python tests/prose_numbers.py --strict notebooks/05_*.ipynb
"""

from __future__ import annotations

import html
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import nbformat

WORDS = {
    "eleven": 11, "twelve": 12, "thirteen": 13, "fourteen": 14,
    "fifteen": 15, "sixteen": 16, "seventeen": 17, "eighteen": 18, "nineteen": 19,
    "thirty": 30, "forty": 40, "fifty": 50, "sixty": 60, "seventy": 70,
    "eighty": 80, "ninety": 90,
}  # fmt: skip
# A number: digits with optional thousands separators and decimals, or a word.
NUMBER = re.compile(
    r"(?<![\w.])(\d{1,3}(?:,\d{3})+|\d+)(\.\d+)?(?![\w])|\b(" + "|".join(WORDS) + r")\b",
    re.IGNORECASE,
)
# Prose that holds no typed result: code, roles with their targets, links,
# HTML tags, folded solutions.
SKIPPED = [
    re.compile(r"```\{admonition\}[^\n]*Solution.*?```", re.DOTALL),
    re.compile(r"```(?!\{)[^\n]*\n.*?```", re.DOTALL),  # code, not a directive's text
    re.compile(r"```\{[^\n]*"),  # a directive's opening line (its text is prose)
    re.compile(r"^\s*`{3,}\s*$", re.MULTILINE),  # a directive's closing fence
    re.compile(r"^:\w+:.*$", re.MULTILINE),  # a directive's options
    re.compile(r"\{[\w:-]+\}`[^`]*`"),  # {eq}`...`, {glue:text}`...`, {numref}`...`
    re.compile(r"`[^`]*`"),
    re.compile(r"\]\([^)]*\)"),  # link targets
    re.compile(r"<[^>]+>"),
    re.compile(r"\(\d{4}[a-z]?\)"),  # years of citations
    re.compile(r"\d+ minutes to read"),  # the author's estimate, not a result
]
# A number right after one of these words names a part of the book.
NAMING = re.compile(
    r"(chapters?|exercises?|fig\.|figs\.|figure|figures|eq\.|eqs\.|equation|section|"
    r"appendix|table|step)\s*$",
    re.IGNORECASE,
)
NUMERAL = r"(\d+(?:_\d{3})*(?:\.\d+)?(?:e-?\d+)?)"
# A setting: an upper-case name given a number, or a run's keyword argument.
SETTING = re.compile(
    r"(?:\b[A-Z][A-Z0-9_]*\s*=\s*|\b(?:eta0_\w+|epochs|seeds?|batch_size|n_\w+)\s*=\s*)"
    r"[(\[]?" + NUMERAL + r"(?:\s*(?:,|if\s+\w+\s+else)\s*" + NUMERAL + r")?"
)


@dataclass(frozen=True)
class Typed:
    cell: int
    text: str  # as typed
    value: float
    decimals: int
    context: str

    def __str__(self) -> str:
        return f"cell {self.cell}: {self.text!r} in ...{self.context}..."


def _value(match: re.Match) -> tuple[float, int] | None:
    whole, fraction, word = match.groups()
    if word:
        return float(WORDS[word.lower()]), 0
    digits = whole.replace(",", "")
    if fraction:
        return float(digits + fraction), len(fraction) - 1
    return float(digits), 0


def prose(source: str) -> str:
    """A Markdown cell's text with everything that is not prose blanked out."""
    for pattern in SKIPPED:
        source = pattern.sub(lambda m: " " * len(m.group(0)), source)
    return source


def typed_numbers(nb: nbformat.NotebookNode) -> list[Typed]:
    found = []
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "markdown":
            continue
        text = prose(cell.source)
        for match in NUMBER.finditer(text):
            value = _value(match)
            if value is None or (value[1] == 0 and value[0] < 10):
                continue
            if NAMING.search(text[max(0, match.start() - 12) : match.start()]):
                continue
            around = text[max(0, match.start() - 40) : match.end() + 20]
            found.append(Typed(i, match.group(0), *value, " ".join(around.split())))
    return found


def _output_text(output: nbformat.NotebookNode) -> str:
    if output.output_type == "stream":
        return output.text
    data = output.get("data", {})
    # Glued values are kept under a prefixed type (application/papermill.record/...).
    parts = [v for k, v in data.items() if k.endswith(("text/plain", "text/markdown"))]
    parts += [
        html.unescape(re.sub(r"<[^>]+>", " ", v))
        for k, v in data.items()
        if k.endswith("text/html")
    ]
    return "\n".join(parts)


def computed_numbers(nb: nbformat.NotebookNode) -> list[str]:
    """Every number printed by a code cell's outputs, as printed."""
    numbers = []
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        for output in cell.get("outputs", []):
            numbers += re.findall(r"-?\d+(?:,\d{3})*(?:\.\d+)?(?:e[-+]?\d+)?", _output_text(output))
    return numbers


def settings(nb: nbformat.NotebookNode) -> set[float]:
    """The numbers that code cells set: ``SEED = 6``, ``epochs=40``, and the
    facts the notebook's metadata lists as constants."""
    found = set()
    for cell in nb.cells:
        if cell.cell_type == "code":
            for groups in SETTING.findall(cell.source):
                found |= {float(g.replace("_", "")) for g in groups if g}
    listed = nb.metadata.get("prose_numbers", {}).get("constants", [])
    return found | {float(str(c).replace(",", "")) for c in listed}


def unexplained(nb: nbformat.NotebookNode) -> list[Typed]:
    """The typed numbers of ``nb`` that are neither settings nor listed constants."""
    fixed = settings(nb)
    return [t for t in typed_numbers(nb) if t.value not in fixed]


def _matches(typed: Typed, printed: str) -> bool:
    value = float(printed.replace(",", ""))
    shown = len(printed.split(".")[1].split("e")[0]) if "." in printed else 0
    if shown < typed.decimals:
        return False
    return round(abs(value), typed.decimals) == round(typed.value, typed.decimals)


def flagged(nb: nbformat.NotebookNode) -> list[Typed]:
    """The typed numbers of ``nb`` (executed) that its cells compute."""
    printed = computed_numbers(nb)
    fixed = settings(nb)
    return [
        t
        for t in typed_numbers(nb)
        if t.value not in fixed and any(_matches(t, p) for p in printed)
    ]


# A lesson's paragraph: what a reader takes in at once.
PARAGRAPH_CHARS = 700
PARAGRAPH_NUMBERS = 5
GLUE = re.compile(r"\{glue:text\}`[^`]*`")
FENCED = re.compile(r"```.*?```|\$\$.*?\$\$", re.DOTALL)
ITEM = re.compile(r"\n(?=\s*(?:[-*+]|\d+\.)\s)")


@dataclass(frozen=True)
class Paragraph:
    cell: int
    chars: int
    numbers: int
    start: str

    def __str__(self) -> str:
        return f"cell {self.cell}: {self.chars} characters, {self.numbers} numbers: {self.start}..."


def _visible(text: str) -> str:
    """Roughly the text a reader sees: glue as a short number, links as their text."""
    text = GLUE.sub("0.00", text)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    return re.sub(r"\{[\w:-]+\}`([^`]*)`", r"\1", text)


def paragraphs(source: str) -> list[str]:
    """The prose paragraphs of Markdown ``source``: blocks between blank lines,
    list items apart, without code, display maths, tables and headings."""
    out = []
    for block in re.split(r"\n\s*\n", FENCED.sub("\n\n", source)):
        for part in ITEM.split(block):
            part = part.strip()
            if part and not part.startswith(("|", "#", ":")):
                out.append(part)
    return out


def dense_paragraphs(texts: list[tuple[int, str]]) -> list[Paragraph]:
    """Paragraphs of ``(cell, markdown)`` pairs over :data:`PARAGRAPH_CHARS`
    characters or with more than :data:`PARAGRAPH_NUMBERS` numbers (typed or glued)."""
    found = []
    for cell, source in texts:
        for part in paragraphs(source):
            visible = _visible(part)
            numbers = len(GLUE.findall(part)) + len(NUMBER.findall(prose(part)))
            if len(visible) > PARAGRAPH_CHARS or numbers > PARAGRAPH_NUMBERS:
                found.append(Paragraph(cell, len(visible), numbers, " ".join(visible[:60].split())))
    return found


def generated_markdown(nb: nbformat.NotebookNode) -> list[tuple[int, str]]:
    """The Markdown that an executed notebook's code cells display."""
    return [
        (i, output["data"]["text/markdown"])
        for i, cell in enumerate(nb.cells)
        if cell.cell_type == "code"
        for output in cell.get("outputs", [])
        if "text/markdown" in output.get("data", {})
    ]


def written_markdown(nb: nbformat.NotebookNode) -> list[tuple[int, str]]:
    return [(i, c.source) for i, c in enumerate(nb.cells) if c.cell_type == "markdown"]


def main(args: list[str]) -> int:
    rule, paths = (unexplained, args[1:]) if args[:1] == ["--strict"] else (flagged, args)
    bad = 0
    for path in paths:
        nb = nbformat.read(path, as_version=4)
        for typed in rule(nb):
            print(f"{Path(path).name} {typed}")
            bad += 1
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
