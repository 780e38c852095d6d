"""Write each tutorial chapter docs/NN-name.md as a Jupyter notebook docs/NN-name.ipynb.

The Markdown is the source of truth; the notebooks are made from it, never edited by hand.
Each ```python block becomes a code cell (except ``# skip-test`` blocks, which need a real
Raspberry Pi and stay shown as code inside a Markdown cell), everything between them a
Markdown cell. Links to other chapters point at their notebooks. The notebooks sit beside the
chapters, in docs/, so that the figures' relative links and ``import checks`` (the exercises'
self-checks, docs/checks/) work as they do for the Markdown. No outputs are stored: a reader
runs the cells.

    python docs/make_notebooks.py            # rewrite every docs/NN-*.ipynb
    python docs/make_notebooks.py --check    # exit 1 if one is missing or differs

The notebooks are committed, so that they open straight from a clone or the repository's web
page; the test suite runs ``--check`` (tests/test_notebooks.py) and validates them with nbformat.
Only the standard library is needed here; a notebook server is the ``docs`` extra.
"""

import argparse
import json
import pathlib
import re
import sys

HERE = pathlib.Path(__file__).resolve().parent
PYTHON_BLOCK = re.compile(r"^```python[^\n]*\n(.*?)^```[ \t]*\n?", re.S | re.M)
CHAPTER_LINK = re.compile(r"\]\((\d\d-[a-z0-9-]+)\.md(#[^)]*)?\)")
NOTEBOOK_METADATA = {
    "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
    "language_info": {"name": "python"},
}


def chapters(folder=HERE):
    """The tutorial's chapters, docs/NN-name.md, in order."""
    return sorted(folder.glob("[0-9][0-9]-*.md"))


def _source(text):
    """A cell's text as nbformat stores it: a list of lines, each keeping its newline."""
    return text.splitlines(keepends=True)


def _markdown_cell(text, number):
    text = CHAPTER_LINK.sub(lambda m: f"]({m.group(1)}.ipynb{m.group(2) or ''})", text)
    return {"cell_type": "markdown", "id": f"cell-{number}", "metadata": {}, "source": _source(text.strip("\n"))}


def _code_cell(code, number):
    return {"cell_type": "code", "execution_count": None, "id": f"cell-{number}", "metadata": {},
            "outputs": [], "source": _source(code.rstrip("\n"))}


def notebook(markdown):
    """The notebook (a dict in nbformat 4.5) of one chapter's Markdown text."""
    cells, last = [], 0
    for match in PYTHON_BLOCK.finditer(markdown):
        code = match.group(1)
        if code.lstrip().startswith("# skip-test"):
            continue  # needs a real Pi: it stays in the Markdown cell around it, shown, not run
        before = markdown[last:match.start()]
        if before.strip():
            cells.append(_markdown_cell(before, len(cells)))
        cells.append(_code_cell(code, len(cells)))
        last = match.end()
    if markdown[last:].strip():
        cells.append(_markdown_cell(markdown[last:], len(cells)))
    return {"cells": cells, "metadata": NOTEBOOK_METADATA, "nbformat": 4, "nbformat_minor": 5}


def render(markdown):
    """The notebook file's text: sorted-key JSON, one-space indent (as Jupyter writes it), newline at the end."""
    return json.dumps(notebook(markdown), indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="do not write; exit 1 if a notebook is missing or differs from its chapter")
    parser.add_argument("--docs", default=str(HERE), help="the folder of the chapters (default docs/)")
    args = parser.parse_args(argv)
    stale = []
    for chapter in chapters(pathlib.Path(args.docs)):
        path = chapter.with_suffix(".ipynb")
        text = render(chapter.read_text())
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(path.name)
        else:
            path.write_text(text)
            print(f"wrote {path} ({len(notebook(chapter.read_text())['cells'])} cells)")
    if stale:
        print(f"notebooks out of date with their chapters: {', '.join(stale)}: run `python docs/make_notebooks.py`",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
