"""The chapters' Jupyter notebooks are generated from the Markdown, up to date, valid nbformat,
hold exactly the chapter's runnable code, and are linked from docs/index.md."""
import json
import pathlib
import re
import shutil
import subprocess
import sys

import nbformat
import pytest

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"
MAKE = DOCS / "make_notebooks.py"
CHAPTERS = sorted(DOCS.glob("[0-9][0-9]-*.md"))
FENCED_PYTHON = re.compile(r"^```python[^\n]*\n(.*?)^```", re.S | re.M)


def test_notebooks_are_up_to_date_with_their_chapters():
    result = subprocess.run([sys.executable, str(MAKE), "--check"], capture_output=True, text=True)
    assert result.returncode == 0, f"run `python docs/make_notebooks.py` and commit\n{result.stderr}"


def test_check_fails_when_a_chapter_changed_after_its_notebook_was_made(tmp_path):
    shutil.copy(DOCS / "00-install.md", tmp_path / "00-install.md")
    assert subprocess.run([sys.executable, str(MAKE), "--docs", str(tmp_path)], capture_output=True).returncode == 0
    with open(tmp_path / "00-install.md", "a") as f:
        f.write("\nOne more line.\n")
    result = subprocess.run([sys.executable, str(MAKE), "--check", "--docs", str(tmp_path)],
                            capture_output=True, text=True)
    assert result.returncode == 1 and "00-install.ipynb" in result.stderr


@pytest.mark.parametrize("chapter", CHAPTERS, ids=[p.name for p in CHAPTERS])
def test_notebook_is_valid_nbformat_with_the_chapters_runnable_code_in_order(chapter):
    path = chapter.with_suffix(".ipynb")
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)  # raises ValidationError on a notebook Jupyter would refuse
    code = [c.source for c in nb.cells if c.cell_type == "code"]
    runnable = [b.rstrip("\n") for b in FENCED_PYTHON.findall(chapter.read_text())
                if not b.lstrip().startswith("# skip-test")]
    assert code == runnable, f"{path.name}: its code cells are not the chapter's python blocks"
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# "), "starts with the title"
    text = "".join(c.source for c in nb.cells if c.cell_type == "markdown")
    assert "Exercises" in text and not any(c.outputs for c in nb.cells if c.cell_type == "code")


def test_notebook_links_to_other_chapters_point_at_notebooks():
    nb = json.loads((DOCS / "01-world.ipynb").read_text())
    text = "".join(line for c in nb["cells"] if c["cell_type"] == "markdown" for line in c["source"])
    assert "(00-install.ipynb#" in text and "(00-install.md" not in text


def test_index_links_every_notebook():
    index = (DOCS / "index.md").read_text()
    missing = [p.with_suffix(".ipynb").name for p in CHAPTERS if f"({p.stem}.ipynb)" not in index]
    assert not missing, f"docs/index.md does not link the notebooks {missing}"
