"""The tutorial holds together: every chapter follows the template, has an exercise that
leaves the work to the student and checks it, and is linked from docs/index.md; no relative link in the docs is broken; the
figures are made by docs/make_figures.py and stay small.

The template (Spinning Up style, see docs/index.md "For lecturers") is seven level-2
headings in this order; a chapter may add its own ``###`` subsections under them.
"""
import ast
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"
TEMPLATE = ["Background", "Key equations", "Pseudocode", "The code, walked through",
            "You should know", "Exercises", "References"]
EXPECTED_CHAPTERS = ["00", "01", "02", "03", "04", "05", "06"]
FENCE = re.compile(r"^```.*?^```[ \t]*$", re.S | re.M)
PYTHON_BLOCK = re.compile(r"^```python[^\n]*\n(.*?)^```", re.S | re.M)
LINK = re.compile(r"\]\(([^)\s]+)\)")

CHAPTERS = sorted(DOCS.glob("0*-*.md"))
IDS = [p.name for p in CHAPTERS]


def level2_headings(text):
    """The ``## `` headings of a Markdown text, ignoring lines inside code fences."""
    return re.findall(r"^## (.+?)\s*$", FENCE.sub("", text), re.M)


def section(text, title):
    """The text of the ``## title...`` section, up to the next level-2 heading (fences kept)."""
    lines, inside, fenced = [], False, False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        if not fenced and line.startswith("## "):
            inside = line[3:].startswith(title)
            continue
        if inside:
            lines.append(line)
    return "\n".join(lines)


def calls_a_check(block):
    """True if a Python block imports a check from docs/checks/ (``from checks.chNN import check_x``)
    and calls it, leaving the student's part out (a ``# <- your code here`` marker)."""
    try:
        tree = ast.parse(block)
    except SyntaxError:
        return False
    imported = {a.asname or a.name for n in ast.walk(tree)
                if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("checks") for a in n.names}
    called = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
    return bool(imported & called) and "# <- your code here" in block


def test_every_chapter_of_the_course_exists():
    numbers = sorted(p.name[:2] for p in CHAPTERS)
    missing = [n for n in EXPECTED_CHAPTERS if n not in numbers]
    assert not missing, f"chapters missing from docs/: {missing} (found {IDS})"


@pytest.mark.parametrize("chapter", CHAPTERS, ids=IDS)
def test_chapter_has_the_template_headings_in_order(chapter):
    headings = level2_headings(chapter.read_text())
    found = [t for h in headings for t in TEMPLATE if h.startswith(t)]
    assert found == TEMPLATE, (
        f"{chapter.name}: template headings found {found}, expected {TEMPLATE} "
        f"(its level-2 headings: {headings})")


@pytest.mark.parametrize("chapter", CHAPTERS, ids=IDS)
def test_chapter_starts_with_a_title(chapter):
    first = chapter.read_text().lstrip().splitlines()[0]
    assert first.startswith("# "), f"{chapter.name}: first line {first!r} is not a '# ' title"


@pytest.mark.parametrize("chapter", CHAPTERS, ids=IDS)
def test_chapter_has_a_self_checking_exercise(chapter):
    exercises = section(chapter.read_text(), "Exercises")
    blocks = [b for b in PYTHON_BLOCK.findall(exercises) if not b.lstrip().startswith("# skip-test")]
    assert any(calls_a_check(b) for b in blocks), (
        f"{chapter.name}: no runnable ```python block under '## Exercises' that leaves the student's "
        f"part out (# <- your code here) and calls a check from docs/checks/ ({len(blocks)} python blocks there)")


def test_the_exercise_detector_tells_a_starting_cell_from_a_worked_answer():
    cell = "from checks.ch02 import check_n_states\nmy_answer = None  # <- your code here\ncheck_n_states(my_answer)"
    assert calls_a_check(cell)
    assert not calls_a_check("from checks.ch02 import check_n_states\ncheck_n_states(3 ** 5)")
    assert not calls_a_check("print('pass' if 1 == 1 else 'fail')  # <- your code here")


def test_index_links_every_chapter_and_the_api_page():
    links = {pathlib.PurePosixPath(link.split("#")[0]).name
             for link in LINK.findall((DOCS / "index.md").read_text())}
    missing = [p.name for p in CHAPTERS if p.name not in links]
    assert not missing, f"docs/index.md does not link {missing}"
    assert "api.md" in links, "docs/index.md does not link the API reference api.md"


PAGES = sorted(DOCS.glob("*.md")) + [p for p in [DOCS.parent / "README.md"] if p.exists()]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_relative_links_point_at_files_that_exist(page):
    text = FENCE.sub("", page.read_text())
    broken = []
    for link in LINK.findall(text):
        target = link.split("#")[0]
        if not target or re.match(r"^[a-z][a-z0-9+.-]*:", target):  # anchors, http:, mailto:
            continue
        if not (page.parent / target).exists():
            broken.append(link)
    assert not broken, f"{page.name}: links to missing files {broken}"


MAX_FIGURE_BYTES = 300 * 1024


def test_committed_figures_are_small():
    figures = sorted((DOCS / "figures").glob("*"))
    assert figures, "docs/figures is empty: run python docs/make_figures.py"
    big = [f"{p.name} {p.stat().st_size // 1024} KB" for p in figures if p.stat().st_size > MAX_FIGURE_BYTES]
    assert not big, f"figures over {MAX_FIGURE_BYTES // 1024} KB: {big}"


def test_make_figures_remakes_every_figure_it_owns(tmp_path):
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg")
    result = subprocess.run([sys.executable, str(DOCS / "make_figures.py"), "--out", str(tmp_path)],
                            capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    made = sorted(p.name for p in tmp_path.iterdir())
    assert made == ["drive-reflex.gif", "hud-frame.png", "sensor-fan.png", "watch-frame.png", "world-test.png",
                    "world-train.png"], made
    for name in made:
        assert (tmp_path / name).stat().st_size <= MAX_FIGURE_BYTES, name
        assert (DOCS / "figures" / name).exists(), f"docs/figures/{name} is not committed"
    # the PNGs are real images of the town: mostly road white and block grey, some obstacle red
    town = np.asarray(Image.open(tmp_path / "world-train.png").convert("RGB"))
    red = np.all(town == (220, 30, 30), axis=-1).mean()
    assert town.shape[0] > 200 and town.shape[1] > 200 and 0 < red < 0.1, (town.shape, red)
