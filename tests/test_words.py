"""The text of the package, the tests, the docs and the examples speaks of the code only.

Not of how it was built: no rounds, stops or issues of the work, no branches, no commit
hashes standing in for a reference. (Measuring in rounds, "best of 5 rounds", is fine.)
"""
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent
WORDS = re.compile(
    r"\b(this|first|second|third|last|next|previous) round\b|\bround [0-9]\b(?! repeats)|\bend of round\b"
    r"|\b(this|last|next) stop\b|\bstop [0-9]+\b(?![.,-]?[0-9]| ?(m|cm|mm|ms|s)\b)|\bissues? [0-9]+\b|\bthe issue('s)?\b|\bissue's\b"
    r"|\bbranch(es)? `|\bon (the|a) branch\b|\bcommit [0-9a-f]{7,40}\b|\bmain at [0-9a-f]{7}\b"
    r"|\bbefore this stop\b|\bfinding [0-9]+\b", re.IGNORECASE)


def files():
    for folder, pattern in (("qavoid", "*.py"), ("tests", "*.py"), ("docs", "*.md"), ("docs", "*.py"),
                            ("examples", "*.py"), ("benchmarks", "*.py")):
        yield from sorted((ROOT / folder).rglob(pattern))
    yield ROOT / "README.md"


def test_no_text_speaks_of_rounds_stops_issues_branches_or_commits():
    hits = []
    for path in files():
        if path == pathlib.Path(__file__).resolve():
            continue
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if WORDS.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()[:120]}")
    assert not hits, "text about how the code was built, not about the code:\n" + "\n".join(hits)


def test_the_word_check_catches_what_it_is_meant_to():
    for text in ("as this round's machine measured", "Issue 11, finding 5", "before this stop's changes",
                 "main at 401828c", "recorded by commit 68f4917", "the issue's targets"):
        assert WORDS.search(text), text
    for text in ("best of 5 rounds", "the car stops at 20 cm", "a branch of the road", "8 rounds turn about"):
        assert not WORDS.search(text), text
