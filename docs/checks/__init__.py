"""Self-checks for the tutorial's exercises: run a student's answer against a reference, say why.

One module per chapter, ``checks.chNN`` for chapter NN (``checks.ch00``, ``checks.ch01``, ...,
and so on for any chapter added later), holds that chapter's checks. Each check is a function
that takes the student's answer (a function, a class or a number), runs it against something
the answer did not produce (the library, a brute-force loop, a hand derivation), prints one
line and returns a :class:`Verdict`::

    ray_circle: not yet: it returned None for a ray from (0.0, 0.0) at 0.000 rad ...
    ray_circle: right: agrees with cast_rays to 1e-9 on 200 random rays and circles

A check never raises because of the answer: an answer that is missing (a function whose body
is still ``# <- your code here`` returns None), wrong or crashing gets "not yet" and the reason.
Every verdict is also appended to :data:`verdicts`, so the test suite can assert that the
chapter's starting cells say "not yet" and that ``docs/solutions/`` says "right".

The chapters import these with ``from checks.ch02 import check_q_update``: run the chapter's
code from the ``docs/`` folder (or open its notebook there), or put ``docs/`` on ``PYTHONPATH``.
"""
import functools
from dataclasses import dataclass

verdicts = []  # every Verdict given in this Python session, in order (read by tests/test_docs.py)


@dataclass(frozen=True)
class Verdict:
    """The outcome of one check: which check, right or not, and the reason in one sentence."""

    check: str
    right: bool
    why: str

    def __bool__(self):
        return self.right

    def __str__(self):
        return f"{self.check}: {'right' if self.right else 'not yet'}: {self.why}"


def check(name):
    """Decorator for a check ``f(answer, ...) -> (right, why)``: record and print its Verdict.

    Any exception raised while running the answer becomes "not yet" with the exception's
    text, so a half-written answer gets a reason instead of a traceback.
    """
    def wrap(func):
        @functools.wraps(func)
        def run(*args, **kwargs):
            try:
                right, why = func(*args, **kwargs)
            except Exception as exc:  # noqa: BLE001 - the student's code may raise anything
                right, why = False, f"running your answer raised {type(exc).__name__}: {exc}"
            verdict = Verdict(name, bool(right), why)
            verdicts.append(verdict)
            print(verdict)
            return verdict
        return run
    return wrap


def missing(value, what):
    """The "not yet" reason for an answer that is still None (the student's part left out), or ''."""
    return f"{what} is still None: write your code where it says '# <- your code here'" if value is None else ""


def diagnose(mine, mistakes):
    """The hint of the first known mistake whose result equals ``mine``, or None.

    ``mistakes`` is a list of ``(result, hint)``: what a particular wrong answer gives on the same
    input, and the sentence that names that mistake. A check computes the typical wrong answers
    itself, so that its "not yet" says which mistake was made instead of only that the numbers differ.
    """
    import numpy as np

    mine = np.asarray(mine, dtype=float)
    for result, hint in mistakes:
        result = np.asarray(result, dtype=float)
        if result.shape == mine.shape and np.allclose(mine, result):
            return hint
    return None
