"""Every relative link and every #anchor in README.md and docs/*.md leads somewhere.

Anchors are checked as GitHub makes them from a page's headings: the heading's text (code
marks and emphasis dropped) lower-cased, every character but letters, digits, ``_``, ``-`` and
spaces dropped, spaces turned into ``-``, and a repeated anchor numbered ``-1``, ``-2``, ...
Links inside code (fenced blocks, inline code) are not links and are skipped.
"""
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))

FENCE = re.compile(r"^\s*(```|~~~)")
INLINE_CODE = re.compile(r"(`+).*?\1")
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$")
HTML_ANCHOR = re.compile(r"<a\s+(?:name|id)=\"([^\"]+)\"", re.I)
HTML_HREF = re.compile(r"<a\s+[^>]*href=\"([^\"]+)\"", re.I)


def prose_lines(text):
    """``(number, line)`` of the lines outside fenced code blocks."""
    inside = False
    for number, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            inside = not inside
            continue
        if not inside:
            yield number, line


def slug(heading):
    """GitHub's anchor for a heading's Markdown (before numbering repeats): code spans keep
    their text, emphasis marks (``*``, and ``_`` at a word's edge) outside them go."""
    parts = re.split(r"(`+[^`]*`+)", heading)
    text = "".join(part.strip("`") if part.startswith("`")
                   else re.sub(r"\*+|(?<!\w)_+|_+(?!\w)", "", part) for part in parts)
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def anchors(text):
    """Every anchor a page defines: its headings' (numbered as GitHub numbers repeats) and
    its HTML ``<a name=...>`` / ``<a id=...>``."""
    seen, out = {}, set()
    lines = list(prose_lines(text))
    for i, (_, line) in enumerate(lines):
        m = re.match(r"^\s{0,3}#{1,6}\s+(.*?)\s*#*\s*$", line)
        heading = m.group(1) if m else None
        if heading is None and i + 1 < len(lines) and line.strip() and lines[i + 1][0] == lines[i][0] + 1 \
                and re.match(r"^\s{0,3}(=+|-+)\s*$", lines[i + 1][1]) and not line.lstrip().startswith(("-", "|")):
            heading = line.strip()                  # a setext heading, underlined by === or ---
        if heading is not None:
            base = slug(heading)
            n = seen.get(base, 0)
            seen[base] = n + 1
            out.add(base if n == 0 else f"{base}-{n}")
        out.update(HTML_ANCHOR.findall(line))
    return out


def links(text):
    """``(line number, target)`` of every link of a page outside code."""
    for number, line in prose_lines(text):
        if REFERENCE.match(line):
            yield number, REFERENCE.match(line).group(1)
            continue
        bare = INLINE_CODE.sub("", line)
        for m in LINK.finditer(bare):
            yield number, m.group(1)
        for target in HTML_HREF.findall(bare):
            yield number, target


def broken_links(page):
    """Messages naming each link of ``page`` whose file or anchor does not exist."""
    text = page.read_text()
    problems = []
    for number, target in links(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):   # http:, https:, mailto: ...
            continue
        path_part, _, anchor = target.partition("#")
        where = f"{page.relative_to(ROOT)}:{number}: link {target!r}"
        dest = page if not path_part else (page.parent / path_part).resolve()
        if path_part and not dest.exists():
            problems.append(f"{where}: no file {dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest}")
            continue
        if anchor:
            if dest.suffix != ".md":
                problems.append(f"{where}: an anchor into {dest.name}, which has no headings to check")
            elif anchor not in anchors(dest.read_text()):
                problems.append(f"{where}: no heading with anchor #{anchor} in {dest.relative_to(ROOT)}")
    return problems


# -- the checker, on hand-made pages --------------------------------------------------------

def test_anchors_are_made_as_github_makes_them():
    page = ("# API reference\n"
            "## qavoid.traffic_study: The traffic study\n"
            "#### `World.pose` *(property)*\n"
            "#### `MLP.__call__(x)`\n"
            "## The _quick_ start, snake_case\n"
            "### `qavoid.world.World`\n"
            "## Results (1 km, 47.1%)\n"
            "## Results (1 km, 47.1%)\n"
            "```\n# not a heading\n```\n"
            "Setext heading\n"
            "--------------\n"
            '<a name="custom-spot"></a>\n')
    assert anchors(page) == {"api-reference", "qavoidtraffic_study-the-traffic-study",
                             "worldpose-property", "mlp__call__x", "the-quick-start-snake_case",
                             "qavoidworldworld", "results-1-km-471",
                             "results-1-km-471-1", "setext-heading", "custom-spot"}


def test_broken_files_and_anchors_are_named_and_code_is_not_a_link(tmp_path, monkeypatch):
    monkeypatch.setattr(sys_module(), "ROOT", tmp_path)
    (tmp_path / "other.md").write_text("# Other page\n## A part\n")
    page = tmp_path / "page.md"
    page.write_text("# Page\n"
                    "[ok](other.md#a-part) [self](#page) [web](https://example.com/x#y)\n"
                    "[gone](missing.md) [bad](other.md#no-part) [here](#nowhere)\n"
                    "`[not a link](nope.md)`\n"
                    "```\n[also not](nope2.md)\n```\n"
                    "[ref]: other.md#other-page\n")
    assert broken_links(page) == [
        "page.md:3: link 'missing.md': no file missing.md",
        "page.md:3: link 'other.md#no-part': no heading with anchor #no-part in other.md",
        "page.md:3: link '#nowhere': no heading with anchor #nowhere in page.md"]


def sys_module():
    import sys

    return sys.modules[__name__]


# -- the pages ----------------------------------------------------------------------------------

@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_and_anchor_of_the_page_exists(page):
    problems = broken_links(page)
    assert not problems, "broken links:\n" + "\n".join(problems)
