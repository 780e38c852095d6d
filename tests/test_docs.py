"""Every ```python block in docs/*.md and README.md runs, top to bottom, one namespace per file;
every exercise's starting cell says "not yet" and every solution in docs/solutions/ says "right".

A bare ``` block right after a python block shows what that block prints: the test compares it
with what the block printed in this run (trailing spaces aside), so a shown output cannot go
stale. An output that differs from run to run (a time, a path) is fenced ```text instead, and
is not compared.

A block whose first line is ``# skip-test`` is shown to readers but not run (used only for
commands that need real hardware, such as the Raspberry Pi's own GPIO). A block whose first
line is ``# needs: MODULE (how to install it)`` runs only where MODULE can be imported (an
optional extra's); elsewhere the chapter's other blocks run, and then the chapter is reported
as skipped, naming the block and the missing module. Each chapter runs in a fresh temporary
working directory, so files it writes do not land in the repository; tests that read what a
chapter printed or wrote (chapter 2's command-line claims) share that one run.

The exercise convention (docs/index.md, "Exercises"): a starting cell leaves the student's part
out (``# <- your code here``) and calls a check from ``docs/checks/chNN.py``; the check prints
"right" or "not yet" with the reason and records a Verdict in ``checks.verdicts``. The chapter's
own run must give only "not yet" verdicts (the cell gives nothing away and runs without the
answer); ``docs/solutions/NN-*.py`` must call the same checks and get only "right".
"""
import ast
import contextlib
import io
import importlib.util
import os
import pathlib
import re
import runpy
import sys
from typing import NamedTuple

import pytest

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"
BLOCK = re.compile(r"^```python[^\n]*\n(.*?)^```", re.S | re.M)
sys.path.insert(0, str(DOCS))  # the chapters import their checks as `checks`, from docs/

import checks  # noqa: E402
NEEDS = re.compile(r"# needs: ([\w.]+)(.*)")


def code_blocks(path):
    return [b for b in BLOCK.findall(path.read_text()) if not b.lstrip().startswith("# skip-test")]


# a python block, a blank line or none, then a bare ``` block: what the python block prints
SHOWN = re.compile(r"^```python[^\n]*\n(.*?)^```\n(?:[ \t]*\n)?^```\n(.*?)^```", re.S | re.M)


def shown_outputs(path):
    """{python block's source: the output shown right after it} of a chapter."""
    return {m.group(1): m.group(2) for m in SHOWN.finditer(path.read_text())}


def _lines(text):
    return [line.rstrip() for line in text.strip("\n").splitlines()]


README = DOCS.parent / "README.md"
CHAPTERS = sorted(p for p in DOCS.glob("*.md") if code_blocks(p)) + [README]
SOLUTIONS = sorted((DOCS / "solutions").glob("[0-9][0-9]-*.py"))


def checks_called(source):
    """Names of the ``check_*`` functions a piece of Python source calls."""
    return {n.func.id for n in ast.walk(ast.parse(source))
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id.startswith("check_")}


def chapter_of(solution):
    """docs/solutions/02-q-learning.py -> docs/02-q-learning.md."""
    return DOCS / (solution.stem + ".md")


def test_docs_have_runnable_chapters():
    assert CHAPTERS, f"no Markdown chapter with python blocks found in {DOCS}"


class ChapterRun(NamedTuple):
    """One run of a chapter's blocks, top to bottom, in ``folder`` (its working directory)."""

    folder: pathlib.Path
    printed: dict     # {block's source: what it printed}, the blocks that ran
    stale: list       # a message per shown output that is not what its block printed
    verdicts: list    # the exercise checks' verdicts, in the order given
    not_run: list     # a message per block left out for a missing optional module


def run_chapter(chapter, folder):
    """Run ``chapter``'s python blocks in one namespace, in ``folder``; a failing block is an
    AssertionError naming it (with its traceback)."""
    checks.verdicts.clear()
    namespace = {"__name__": "__main__"}
    printed_by, not_run, stale = {}, [], []
    shown = shown_outputs(chapter)
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        for i, block in enumerate(code_blocks(chapter), 1):
            needs = NEEDS.match(block.lstrip())
            if needs and importlib.util.find_spec(needs.group(1)) is None:
                not_run.append(f"block {i} needs {needs.group(1)}, which is not installed{needs.group(2)}")
                continue
            printed = io.StringIO()
            try:
                with contextlib.redirect_stdout(printed):
                    exec(compile(block, f"{chapter.name}[block {i}]", "exec"), namespace)
            except Exception as exc:  # name the block, keep the traceback
                raise AssertionError(f"{chapter.name}: code block {i} failed: {exc!r}") from exc
            finally:
                sys.stdout.write(printed.getvalue())
            printed_by[block] = printed.getvalue()
            if block in shown and _lines(shown[block]) != _lines(printed.getvalue()):
                stale.append(f"block {i} shows\n{shown[block].strip()}\nbut printed\n{printed.getvalue().strip()}")
    finally:
        os.chdir(cwd)
    return ChapterRun(pathlib.Path(folder), printed_by, stale, list(checks.verdicts), not_run)


@pytest.fixture(scope="module")
def chapter_run(tmp_path_factory):
    """``chapter_run(chapter)``: the chapter's :class:`ChapterRun`, run once per test module (the
    tests below that read a chapter's output or files share its run)."""
    runs = {}

    def run(chapter):
        if chapter not in runs:
            runs[chapter] = run_chapter(chapter, tmp_path_factory.mktemp(chapter.stem))
        return runs[chapter]
    return run


@pytest.mark.parametrize("chapter", CHAPTERS, ids=[p.name for p in CHAPTERS])
def test_chapter_code_blocks_run_and_its_exercises_say_not_yet(chapter, chapter_run):
    run = chapter_run(chapter)
    assert not run.stale, f"{chapter.name}: an output shown in the text is not what the code prints now:\n" + \
        "\n---\n".join(run.stale)
    given_away = [str(v) for v in run.verdicts if v.right]
    assert not given_away, (f"{chapter.name}: an exercise's starting cell already passes its check, "
                            f"so it gives the answer away: {given_away}")
    expected = set().union(*[checks_called(b) for b in code_blocks(chapter)])
    assert len(run.verdicts) >= len(expected), (
        f"{chapter.name}: its cells call {sorted(expected)} but only {len(run.verdicts)} verdicts were given")
    if run.not_run:
        pytest.skip(f"{chapter.name}: every other block ran; " + "; ".join(run.not_run))


def _ch02_command_line(chapter_run):
    """Chapter 2's command-line run (train, eval, render as subprocesses), from the chapter's own
    run: what its train-and-eval block and its render block printed, and the Q-table they made."""
    run = chapter_run(DOCS / "02-q-learning.md")
    printed = lambda needle: next(out for block, out in run.printed.items() if needle in block)  # noqa: E731
    return run.folder / "qtable7.npz", printed('qavoid_cli("train"'), printed('qavoid_cli("render"')


def prose(name):
    """A chapter's text with its lines joined, so that a sentence broken over lines is found whole."""
    return re.sub(r"\s+", " ", (DOCS / name).read_text())


def test_ch02_render_prints_the_line_the_chapter_quotes(chapter_run):
    _, _, render = _ch02_command_line(chapter_run)
    assert render.startswith("wrote qtable7.gif (")
    assert f"It prints `{render.strip()}`" in prose("02-q-learning.md")


def test_ch02_the_rendered_car_rocks_from_the_step_the_chapter_names(chapter_run):
    from qavoid import Action, World
    from qavoid.models import load_agent

    agent = load_agent(_ch02_command_line(chapter_run)[0])
    world = World(layout="test", sensors=7, seed=1)
    obs, _ = world.reset()
    actions = []
    for _ in range(100):
        actions.append(int(agent.act(obs, explore=False)))
        obs, _, terminated, truncated, _ = world.step(actions[-1])
        assert not (terminated or truncated)
    back = actions.index(int(Action.REVERSE))  # the first step back: from there on, back and forth
    assert actions[:back] == [int(Action.RIGHT), int(Action.FORWARD), int(Action.FORWARD)]
    assert actions[back::2] == [int(Action.REVERSE)] * len(actions[back::2])
    assert actions[back + 1::2] == [int(Action.FORWARD)] * len(actions[back + 1::2])
    assert ("turns right once, drives two steps forward, and from its fourth step on it stays on one spot, "
            "one step back and one forward") in prose("02-q-learning.md")
    assert back + 1 == 4  # the chapter counts steps from 1


def test_ch02_the_train_and_eval_numbers_in_the_prose_are_the_printed_ones(chapter_run):
    _, train_and_eval, _ = _ch02_command_line(chapter_run)
    text = prose("02-q-learning.md")
    episodes, crashes = re.search(r"(\d+) episodes, (\d+) training crashes", train_and_eval).groups()
    assert f"they are equal ({episodes} and {crashes})" in text and episodes == crashes
    assert "add --reward progress" in train_and_eval
    net = re.search(r"net forward (-?[\d.]+) km", train_and_eval).group(1)
    reversing = re.search(r"reversing on ([\d.]+)%", train_and_eval).group(1)
    cells = re.search(r"(\d+) cells of 10 m", train_and_eval).group(1)
    assert f"{net} km net forward, reversing on {reversing}% of the steps and {cells} cells entered" in text
    assert f"the {reversing}% reversing of the report above" in text


def test_every_chapter_with_exercise_checks_has_a_solution_file():
    chapters = [p for p in DOCS.glob("[0-9][0-9]-*.md") if any(checks_called(b) for b in code_blocks(p))]
    missing = sorted(p.name for p in chapters if not (DOCS / "solutions" / (p.stem + ".py")).exists())
    assert not missing, f"chapters with exercise checks but no docs/solutions/<chapter>.py: {missing}"


@pytest.mark.parametrize("solution", SOLUTIONS, ids=[p.name for p in SOLUTIONS])
def test_solution_passes_every_check_of_its_chapter(solution, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    chapter = chapter_of(solution)
    assert chapter.exists(), f"{solution.name} has no chapter {chapter.name}"
    checks.verdicts.clear()
    runpy.run_path(str(solution), run_name="__main__")
    not_right = [str(v) for v in checks.verdicts if not v.right]
    assert not not_right, f"{solution.name}: a solution fails its check: {not_right}"
    wanted = set().union(*[checks_called(b) for b in code_blocks(chapter)])
    solved = {v.check for v in checks.verdicts}
    assert wanted and checks_called(solution.read_text()) == wanted, (
        f"{solution.name} calls {sorted(checks_called(solution.read_text()))}, "
        f"its chapter's exercises call {sorted(wanted)}")
    assert len(solved) == len(wanted), (solved, wanted)


def test_a_check_says_not_yet_with_the_reason_for_a_wrong_or_crashing_answer(capsys):
    from checks.ch00 import check_predict_pose

    def left_and_right_swapped(pose, action, dt, speed, turn_rate):
        x, y, h = pose
        w = {2: -turn_rate, 3: turn_rate}.get(int(action), 0.0)  # LEFT is 2, RIGHT is 3
        v = -speed if action == 1 else speed
        return (x + v * dt * __import__("math").cos(h), y + v * dt * __import__("math").sin(h), h + w * dt)

    wrong = check_predict_pose(left_and_right_swapped)
    crashing = check_predict_pose(lambda *args: 1 / 0)
    assert not wrong and "you predict" in wrong.why, wrong
    assert not crashing and "ZeroDivisionError" in crashing.why, crashing
    assert "predict_pose: not yet: running your answer raised ZeroDivisionError" in capsys.readouterr().out
