"""JupyterLab, started by `make lab`, as a reader uses it.

`make lab` starts JupyterLab from the project's ``.venv`` on a free local port
(127.0.0.1 only, with a token, no browser of its own, Jupyter's configuration,
data and runtime folders in a temporary folder) on a copy of the chapters.
Headless Debian chromium, driven by Playwright's Python package, opens chapter
1, runs all its cells from the Run menu and checks what a reader sees: MyST
rendered by jupyterlab-myst (admonitions boxed, labelled equations numbered,
the exercises' solutions folded until clicked), no error output, every figure,
a kernel that is ``.venv``'s python, and widgets drawn by the lab extension
that matches ipywidgets (no "Error displaying widget"). The server is shut
down, kernels included, whatever the outcome.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import browsers
import nbformat
import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeout

pytestmark = pytest.mark.lab

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = REPO / ".venv" / "bin"
# The shortest chapter: it uses only the environments, and its exercises'
# solutions are MyST dropdowns.
CHAPTER = "01_sparse_rewards.ipynb"
# The chapter with the live control of the two surprise weights.
WEIGHTS_CHAPTER = "11_weighing_surprises.ipynb"
MIN_FIGURES = 3
DROPDOWN = re.compile(r"```\{admonition\}[ \t]*(.+)\n:class: dropdown\n+(.+)")
EQUATION_LABEL = re.compile(r"\$\$[ \t]*\(([\w-]+)\)")
WIDGETS = "widgets.ipynb"
START_TIMEOUT_S = 90
STOP_TIMEOUT_S = 20
TIMEOUT_MS = 30_000
RUN_TIMEOUT_MS = 600_000  # Run All on a busy machine
STARTED_MS = 10_000
IDLE = ".jp-NotebookPanel .jp-Notebook-ExecutionIndicator[data-status='idle']"

# The reader's settings for the test's server: no news or update checks (no
# network), no autosave, and every cell kept in the page so all can be checked.
LAB_SETTINGS = {
    "@jupyterlab/apputils-extension/notification": {"fetchNews": "false", "checkForUpdates": False},
    "@jupyterlab/docmanager-extension/plugin": {"autosave": False},
    "@jupyterlab/notebook-extension/tracker": {"windowingMode": "none"},
}

# Every code cell shows a number, and none is queued or running.
CELLS_DONE = """() => {
    const prompts = [...document.querySelectorAll('.jp-Notebook .jp-CodeCell .jp-InputPrompt')]
        .map(p => p.textContent.trim());
    return prompts.length > 0 && !prompts.some(t => t.includes('*'));
}"""
# Every Markdown cell holds jupyterlab-myst's rendering.
MARKDOWN_RENDERED = """() => {
    const cells = [...document.querySelectorAll('.jp-Notebook .jp-MarkdownCell')];
    return cells.length > 0 && cells.every(c => c.querySelector('.myst'));
}"""
CELLS_STARTED = """() => [...document.querySelectorAll('.jp-Notebook .jp-CodeCell .jp-InputPrompt')]
    .some(p => /\\[(\\*|\\d+)\\]/.test(p.textContent))"""


@dataclass
class Lab:
    """A running `make lab` on a copy of the chapters."""

    url: str  # http://127.0.0.1:<port>
    token: str
    root: Path  # the folder it serves
    log: Path  # its output
    process: subprocess.Popen
    seen: dict[int, bytes] = field(default_factory=dict)  # its processes' command lines

    def api(self, path: str, method: str = "GET") -> object:
        request = urllib.request.Request(
            f"{self.url}{path}",
            method=method,
            headers={"Authorization": f"token {self.token}"},
            data=b"" if method == "POST" else None,
        )
        with urllib.request.urlopen(request, timeout=10) as response:
            body = response.read()
        return json.loads(body) if body else None

    def page_url(self, notebook: str) -> str:
        # reset: a fresh workspace, with this notebook the only one open
        return f"{self.url}/lab/tree/{notebook}?reset&token={self.token}"

    def log_tail(self, lines: int = 40) -> str:
        text = self.log.read_text(encoding="utf8", errors="replace")
        return "\n".join(text.splitlines()[-lines:])

    def descendants(self) -> set[int]:
        """The server's processes (make, the shell, jupyter, the kernels), from /proc."""
        parents: dict[int, int] = {}
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
                parents[int(stat.parent.name)] = int(fields[1])
            except (OSError, IndexError, ValueError):
                continue
        found, frontier = set(), {self.process.pid}
        while frontier:
            children = {pid for pid, ppid in parents.items() if ppid in frontier} - found
            found |= children
            frontier = children
        for pid in found:
            command = _command_line(pid)
            if command:
                self.seen[pid] = command
        return found

    def kernel_commands(self) -> list[list[str]]:
        self.descendants()
        commands = [[a.decode() for a in c.split(b"\0") if a] for c in self.seen.values()]
        return [argv for argv in commands if "ipykernel_launcher" in argv]


def _command_line(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _write_settings(folder: Path) -> None:
    for plugin, values in LAB_SETTINGS.items():
        path = folder / f"{plugin}.jupyterlab-settings"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(values), encoding="utf8")


def _widget_notebook(path: Path) -> None:
    """A notebook with the widgets the chapters show: a slider and tqdm's bar."""
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_code_cell(
            "import ipywidgets\n"
            "from tqdm.auto import tqdm\n\n"
            "for _ in tqdm(range(3), desc='epochs'):\n"
            "    pass\n"
            "ipywidgets.IntSlider(value=3, description='steps')"
        )
    ]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3"}
    nbformat.write(nb, path)


def _stop(lab: Lab) -> None:
    """Shut the server down (kernels first), then make sure nothing it started is left."""
    lab.descendants()
    try:
        lab.api("/api/shutdown", method="POST")
    except (OSError, urllib.error.URLError):
        pass
    try:
        lab.process.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(lab.process.pid, signal.SIGTERM)
        try:
            lab.process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(lab.process.pid, signal.SIGKILL)
            lab.process.wait()
    # Kernels run in sessions of their own: end any left, if still the same process.
    for pid, command in lab.seen.items():
        if _command_line(pid) == command:
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lab]:
    make = shutil.which("make")
    if make is None:
        pytest.fail("make is not installed")
    if not (VENV_BIN / "jupyter").exists():
        pytest.fail(f"{VENV_BIN / 'jupyter'} is missing; run `make .venv/.installed`")
    tmp = tmp_path_factory.mktemp("lab")
    root = tmp / "notebooks"
    shutil.copytree(
        REPO / "notebooks",
        root,
        ignore=shutil.ignore_patterns(".ipynb_checkpoints", "__pycache__", "_build"),
    )
    _widget_notebook(root / WIDGETS)
    # The chapters read the committed results from ../results.
    shutil.copytree(REPO / "results", tmp / "results")
    shutil.copytree(REPO / "plans", tmp / "plans")  # the claims table's stopping rules
    _write_settings(tmp / "settings")
    port, token = _free_port(), secrets.token_hex(16)
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    env.setdefault("MUJOCO_GL", "egl")
    env.update(
        JUPYTER_CONFIG_DIR=str(tmp / "config"),
        JUPYTER_DATA_DIR=str(tmp / "data"),
        JUPYTER_RUNTIME_DIR=str(tmp / "runtime"),
        JUPYTERLAB_SETTINGS_DIR=str(tmp / "settings"),
        JUPYTERLAB_WORKSPACES_DIR=str(tmp / "workspaces"),
    )
    args = [
        "--no-browser",
        "--ServerApp.ip=127.0.0.1",
        f"--ServerApp.port={port}",
        "--ServerApp.port_retries=0",
        f"--IdentityProvider.token={token}",
        "--LabApp.news_url=None",
        "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
    ]
    log = tmp / "lab.log"
    with log.open("w") as out:
        # -o: take .venv as it is (the test run does not reinstall it).
        process = subprocess.Popen(
            [make, "-s", "-C", str(REPO), "-o", ".venv/.installed", "lab"]
            + [f"LAB_DIR={root}", f"LAB_ARGS={' '.join(args)}"],
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
    server = Lab(f"http://127.0.0.1:{port}", token, root, log, process)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if process.poll() is not None:
                pytest.fail(f"`make lab` exited ({process.returncode}):\n{server.log_tail()}")
            try:
                server.api("/api/status")
                break
            except (OSError, urllib.error.URLError):
                if time.monotonic() > deadline:
                    pytest.fail(f"JupyterLab did not answer in time:\n{server.log_tail()}")
                time.sleep(0.5)
        yield server
    finally:
        _stop(server)


@pytest.fixture(scope="module")
def chromium() -> Iterator[object]:
    yield from browsers.launch("JupyterLab test")


@pytest.fixture()
def open_notebook(chromium, lab: Lab):
    """Open a notebook in JupyterLab; the page may talk to this server only."""
    context = chromium.new_context(viewport={"width": 1280, "height": 900})
    problems: list[str] = []
    local = (lab.url, "data:", "blob:", "about:")

    def on_request(request) -> None:
        if not request.url.startswith(local):
            problems.append(f"non-local request: {request.url}")

    context.route(lambda url: not url.startswith(local), lambda route: route.abort())
    context.on("request", on_request)

    def opener(notebook: str):
        page = context.new_page()
        page.on("pageerror", lambda error: problems.append(f"page error: {error}"))
        page.set_default_timeout(TIMEOUT_MS)
        page.goto(lab.page_url(notebook), wait_until="load")
        page.wait_for_selector(".jp-NotebookPanel .jp-Notebook .jp-Cell", timeout=60_000)
        page.wait_for_selector(".jp-NotebookPanel .jp-Notebook-ExecutionIndicator")
        return page

    yield opener
    context.close()
    assert not problems, "\n".join(problems)


def fail_with_screenshot(page, lab: Lab, what: str) -> None:
    shot = lab.log.parent / f"failure-{time.monotonic_ns()}.png"
    page.screenshot(path=str(shot))
    prompts = page.locator(".jp-Notebook .jp-CodeCell .jp-InputPrompt").all_inner_texts()
    pytest.fail(f"{what}; prompts {prompts}; screenshot {shot}\n{lab.log_tail(15)}")


def menu(page, name: str, command: str) -> None:
    """Choose a command from a menu of the menu bar."""
    page.locator(".lm-MenuBar-itemLabel", has_text=re.compile(f"^{name}$")).click()
    page.locator(f".lm-Menu-item[data-command='{command}']:not(.lm-mod-disabled)").click()


def run_all(page, lab: Lab, notebook: str) -> nbformat.NotebookNode:
    """Run all cells from the Run menu, wait for the kernel, save; the saved notebook."""
    try:
        page.wait_for_selector(IDLE, timeout=START_TIMEOUT_S * 1000)  # the kernel is up
    except PlaywrightTimeout:
        fail_with_screenshot(page, lab, f"the kernel of {notebook} did not start")
    # A click that lands while JupyterLab is still settling the notebook in
    # can be lost: try again until the cells are queued (at most three times).
    for _ in range(3):
        menu(page, "Run", "runmenu:run-all")
        try:
            page.wait_for_function(CELLS_STARTED, timeout=STARTED_MS)
            break
        except PlaywrightTimeout:
            continue
    else:
        fail_with_screenshot(page, lab, f"Run All did not start {notebook}")
    try:
        page.wait_for_function(CELLS_DONE, timeout=RUN_TIMEOUT_MS, polling=500)
        page.wait_for_selector(IDLE)
    except PlaywrightTimeout:
        fail_with_screenshot(page, lab, f"{notebook} did not finish running")
    menu(page, "File", "docmanager:save")
    path = lab.root / notebook
    deadline = time.monotonic() + TIMEOUT_MS / 1000
    while True:
        try:
            nb = nbformat.read(path, as_version=4)
        except nbformat.reader.NotJSONError:  # caught while JupyterLab writes it
            nb = None
        if nb is not None and any(
            c.get("execution_count") for c in nb.cells if c.cell_type == "code"
        ):
            return nb
        assert time.monotonic() < deadline, f"{notebook} was not saved"
        # Waiting through Playwright lets it pass the save request on (it is routed).
        page.wait_for_timeout(250)


def error_outputs(nb: nbformat.NotebookNode) -> list[str]:
    return [
        f"cell {i}: {out.get('ename')}: {out.get('evalue')}"
        for i, cell in enumerate(nb.cells)
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
        if out.output_type == "error"
    ]


@dataclass(frozen=True)
class Markup:
    """What the chapter's source says a reader should see rendered."""

    solution: str  # the title of its first dropdown admonition
    solution_text: str  # the first plain words of that solution
    equation: str  # the label of its first labelled equation


def chapter_markup(path: Path) -> Markup:
    source = "\n".join(
        cell.source
        for cell in nbformat.read(path, as_version=4).cells
        if cell.cell_type == "markdown"
    )
    dropdown, equation = DROPDOWN.search(source), EQUATION_LABEL.search(source)
    assert dropdown, f"{path.name} has no dropdown solution to check"
    assert equation, f"{path.name} has no labelled equation to check"
    # Its first few words, before any markup or punctuation MyST would typeset.
    words = re.match(r"[A-Za-z0-9 ]+", dropdown.group(2))
    assert words, f"the solution '{dropdown.group(1)}' starts with markup, not words"
    first_words = " ".join(words.group(0).split()[:4])
    return Markup(dropdown.group(1).strip(), first_words, equation.group(1))


def assert_solution_folded(page, markup: Markup) -> None:
    """The solution is a closed <details> box whose body shows only once clicked."""
    title = markup.solution
    details = page.locator("details.myst-admonition", has_text=title).first
    details.scroll_into_view_if_needed()
    assert details.locator("summary").inner_text().strip().startswith(title)
    assert not details.evaluate("d => d.open"), f"'{title}' is shown unfolded"
    body = details.get_by_text(markup.solution_text)
    assert not body.is_visible(), f"the body of '{title}' shows while folded"
    details.locator("summary").click()
    body.wait_for(state="visible")
    details.locator("summary").click()  # fold it again


def test_make_lab_prints_its_address(lab: Lab) -> None:
    log = lab.log.read_text(encoding="utf8", errors="replace")
    assert f"{lab.url}/lab" in log, f"`make lab` did not print {lab.url}/lab:\n{lab.log_tail()}"


def test_chapter_runs_in_lab(open_notebook, lab: Lab) -> None:
    markup = chapter_markup(lab.root / CHAPTER)
    page = open_notebook(CHAPTER)
    notebook = page.locator(".jp-NotebookPanel .jp-Notebook")

    # MyST, rendered: boxed admonitions, numbered equations, no raw directive text.
    # jupyterlab-myst renders the cells one by one after the notebook opens
    # (over a few tenths of a second here): wait for all before counting.
    try:
        page.wait_for_function(MARKDOWN_RENDERED, polling=100)
    except PlaywrightTimeout:
        fail_with_screenshot(page, lab, "jupyterlab-myst did not render every markdown cell")
    assert notebook.locator("aside.myst-admonition").count() >= 1, "no admonition box"
    label = f"a[href='#{markup.equation}']"
    assert notebook.locator(label).count() >= 1, f"equation {markup.equation} not numbered"
    assert notebook.locator(".katex").count() > 0, "no rendered maths"
    for raw in (":class: dropdown", "{admonition}", f"({markup.equation})"):
        assert raw not in notebook.inner_text(), f"raw MyST shown: {raw}"
    assert_solution_folded(page, markup)

    saved = run_all(page, lab, CHAPTER)
    errors = error_outputs(saved)
    assert not errors, "error output:\n" + "\n".join(errors)
    code = [c for c in saved.cells if c.cell_type == "code"]
    unrun = [i for i, c in enumerate(saved.cells) if c in code and not c.execution_count]
    assert not unrun, f"cells not run: {unrun}"
    assert "Error displaying widget" not in notebook.inner_text()

    # The figures: every PNG output is an image that loaded.
    expected = sum("image/png" in out.get("data", {}) for c in code for out in c.outputs)
    assert expected >= MIN_FIGURES, f"only {expected} figure(s) in the outputs"
    images = notebook.locator(".jp-OutputArea-output img:not(.agent-animation)")
    assert images.count() == expected, f"{images.count()} images shown, {expected} made"
    # The agents in motion: every animation a cell made is shown and decodes.
    made = sum("agent-animation" in "".join(out.get("data", {}).get("text/html", ""))
               for c in code for out in c.outputs)  # fmt: skip
    moving = notebook.locator(".jp-OutputArea-output img.agent-animation")
    assert moving.count() == made, f"{moving.count()} animations shown, {made} made"
    for i in range(moving.count()):
        width = moving.nth(i).evaluate("img => img.decode().then(() => img.naturalWidth, () => 0)")
        assert width > 0, f"animation {i} did not load"
    for i in range(images.count()):
        image = images.nth(i)
        image.scroll_into_view_if_needed()
        width = image.evaluate("img => img.decode().then(() => img.naturalWidth, () => 0)")
        assert width > 0, f"figure {i} did not load"

    # The kernel that ran it is .venv's python (its command line, from /proc).
    if Path("/proc/self/cmdline").exists():
        kernels = lab.kernel_commands()
        assert kernels, "no kernel process found"
        assert all(Path(argv[0]).parent == VENV_BIN for argv in kernels), kernels

    # Still folded after the run, and still no raw markup.
    assert_solution_folded(page, markup)
    assert ":class: dropdown" not in notebook.inner_text()


def test_citations_read_as_text_in_lab(open_notebook, lab: Lab) -> None:
    """jupyterlab-myst cannot read the bibliography, so the chapters cite with
    links: the authors and year read as text, and nothing says "not found"."""
    cited = "04_trpo.ipynb"
    cells = nbformat.read(lab.root / cited, as_version=4).cells
    markdown = "\n".join(c.source for c in cells if c.cell_type == "markdown")
    links = re.findall(r"\[([^\]\n]+)\]\(\.\./book/references\.md#cite-", markdown)
    assert links, f"{cited} cites nothing through the bibliography's links"
    page = open_notebook(cited)
    notebook = page.locator(".jp-NotebookPanel .jp-Notebook")
    # The Markdown cells render one by one after the notebook opens: wait for
    # each citation (up to the page timeout) before reading the whole text.
    for name in sorted(set(links)):
        link = notebook.locator(".jp-MarkdownCell a", has_text=name).first
        try:
            link.wait_for(state="attached")
        except PlaywrightTimeout:
            fail_with_screenshot(page, lab, f"citation {name!r} not shown")
    text = notebook.inner_text()
    assert "Citation Not Found" not in text and "{cite" not in text


def test_widgets_display_in_lab(open_notebook, lab: Lab) -> None:
    page = open_notebook(WIDGETS)
    saved = run_all(page, lab, WIDGETS)
    assert not error_outputs(saved), error_outputs(saved)
    output = page.locator(".jp-NotebookPanel .jp-OutputArea")
    drawn = ".jupyter-widgets.widget-slider, .jp-OutputArea-output:has-text('Error displaying')"
    try:
        output.locator(drawn).first.wait_for()
    except PlaywrightTimeout:
        fail_with_screenshot(
            page, lab, f"no widget drawn; the output reads {output.inner_text()!r}"
        )
    assert "Error displaying widget" not in output.inner_text(), output.inner_text()
    assert output.locator(".jupyter-widgets.widget-hprogress").count() == 1, "no tqdm bar"
    assert "epochs" in output.inner_text()


def _live_field(output, label: str):
    """The input box of the live control's field called ``label``."""
    field = output.locator(".widget-inline-hbox", has=output.page.locator("label", has_text=label))
    return field.locator("input").first


def test_live_control_trains_in_lab(open_notebook, lab: Lab) -> None:
    """Chapter 11's live control, in JupyterLab: a bad weight is refused with
    the library's message; a short run trains, with its progress and curves."""
    page = open_notebook(WEIGHTS_CHAPTER)
    # Its kernel has started and settled: a Run All sent earlier can meet a
    # dialog of the starting session.
    page.wait_for_selector(IDLE, timeout=60_000)
    page.wait_for_timeout(3000)
    if page.locator(".jp-Dialog").count():
        fail_with_screenshot(page, lab, f"a dialog: {page.locator('.jp-Dialog').inner_text()!r}")
    saved = run_all(page, lab, WEIGHTS_CHAPTER)
    assert not error_outputs(saved), error_outputs(saved)
    button = page.locator(".jp-OutputArea .widget-button", has_text="run")
    try:
        button.wait_for()
    except PlaywrightTimeout:
        fail_with_screenshot(page, lab, "the live control was not drawn")
    control = page.locator(
        ".jp-OutputArea-output", has=page.locator(".widget-button", has_text="run")
    )
    control.scroll_into_view_if_needed()
    message = control.locator(".widget-html").first

    _live_field(control, "η0_S").fill("-1")
    _live_field(control, "η0_S").press("Enter")
    button.click()
    try:
        message.get_by_text("eta0_student must be a finite number >= 0").wait_for()
    except PlaywrightTimeout:
        fail_with_screenshot(page, lab, f"no refusal; the control reads {message.inner_text()!r}")

    _live_field(control, "η0_S").fill("0.5")
    _live_field(control, "η0_S").press("Enter")
    _live_field(control, "epochs").fill("3")
    _live_field(control, "epochs").press("Enter")
    button.click()
    try:
        message.get_by_text("done: Student").wait_for(timeout=RUN_TIMEOUT_MS)
    except PlaywrightTimeout:
        fail_with_screenshot(page, lab, f"the run did not finish: {message.inner_text()!r}")
    assert control.locator(".widget-hprogress").count() == 1
    assert control.locator(".widget-hprogress").inner_text().strip().startswith("epoch 3")
    image = control.locator("img.widget-image, .widget-image img, img").first
    width = image.evaluate("img => img.decode().then(() => img.naturalWidth, () => 0)")
    assert width > 0, "the live curves were not drawn"
