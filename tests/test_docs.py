"""Every ```python block in docs/*.md and README.md runs, top to bottom, one namespace per file.

A block whose first line is ``# skip-test`` is shown to readers but not run (used only for
commands that need real hardware, such as the Raspberry Pi's own GPIO). A block whose first
line is ``# needs: MODULE (how to install it)`` runs only where MODULE can be imported (an
optional extra's); elsewhere the chapter's other blocks run, and then the chapter is reported
as skipped, naming the block and the missing module. Each chapter runs in a fresh temporary
working directory, so files it writes do not land in the repository.
"""
import importlib.util
import pathlib
import re

import pytest

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"
BLOCK = re.compile(r"^```python[^\n]*\n(.*?)^```", re.S | re.M)
NEEDS = re.compile(r"# needs: ([\w.]+)(.*)")


def code_blocks(path):
    return [b for b in BLOCK.findall(path.read_text()) if not b.lstrip().startswith("# skip-test")]


README = DOCS.parent / "README.md"
CHAPTERS = sorted(p for p in DOCS.glob("*.md") if code_blocks(p)) + [README]


def test_docs_have_runnable_chapters():
    assert CHAPTERS, f"no Markdown chapter with python blocks found in {DOCS}"


@pytest.mark.parametrize("chapter", CHAPTERS, ids=[p.name for p in CHAPTERS])
def test_chapter_code_blocks_run(chapter, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": "__main__"}
    not_run = []
    for i, block in enumerate(code_blocks(chapter), 1):
        needs = NEEDS.match(block.lstrip())
        if needs and importlib.util.find_spec(needs.group(1)) is None:
            not_run.append(f"block {i} needs {needs.group(1)}, which is not installed{needs.group(2)}")
            continue
        try:
            exec(compile(block, f"{chapter.name}[block {i}]", "exec"), namespace)
        except Exception as exc:  # name the block, keep the traceback
            raise AssertionError(f"{chapter.name}: code block {i} failed: {exc!r}") from exc
    if not_run:
        pytest.skip(f"{chapter.name}: every other block ran; " + "; ".join(not_run))
