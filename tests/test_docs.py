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
working directory, so files it writes do not land in the repository.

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
import pathlib
import re
import runpy
import sys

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


@pytest.mark.parametrize("chapter", CHAPTERS, ids=[p.name for p in CHAPTERS])
def test_chapter_code_blocks_run_and_its_exercises_say_not_yet(chapter, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    checks.verdicts.clear()
    namespace = {"__name__": "__main__"}
    not_run, stale = [], []
    shown = shown_outputs(chapter)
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
        if block in shown and _lines(shown[block]) != _lines(printed.getvalue()):
            stale.append(f"block {i} shows\n{shown[block].strip()}\nbut printed\n{printed.getvalue().strip()}")
    assert not stale, f"{chapter.name}: an output shown in the text is not what the code prints now:\n" + \
        "\n---\n".join(stale)
    given_away = [str(v) for v in checks.verdicts if v.right]
    assert not given_away, (f"{chapter.name}: an exercise's starting cell already passes its check, "
                            f"so it gives the answer away: {given_away}")
    expected = set().union(*[checks_called(b) for b in code_blocks(chapter)])
    assert len(checks.verdicts) >= len(expected), (
        f"{chapter.name}: its cells call {sorted(expected)} but only {len(checks.verdicts)} verdicts were given")
    if not_run:
        pytest.skip(f"{chapter.name}: every other block ran; " + "; ".join(not_run))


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
