"""Checks for chapter 5 (reproducing the paper): how F1 hides crashes, and the rocking loophole."""
import math

import numpy as np

from checks import check, missing
from qavoid import Action, World, evaluate
from qavoid.evaluation import Report
from qavoid.report import PAPER_TABLE2


def _f1_crash_every(k, cycles=100):
    """F1 of `cycles` repetitions of (k - 1 good steps, then one crash), alternating crash kinds."""
    fp = cycles // 2
    return Report(steps=k * cycles, tp=(k - 1) * cycles, fp=fp, fn=cycles - fp, distance_km=k * cycles / 1000).f1


@check("smallest_k")
def check_smallest_k(k):
    """The smallest k with F1 >= 0.99 for a car that crashes every k steps; checked by searching with Report."""
    if missing(k, "my_k"):
        return False, missing(k, "my_k")
    best = next(n for n in range(2, 10_000) if _f1_crash_every(n) >= 0.99)
    if k == best:
        return True, f"k = {best}: one crash every {best} steps (every {best / 10:.1f} s of driving) still scores F1 0.99"
    if k > best:
        return False, f"k = {k} reaches 0.99, but a smaller k does too (F1 at k - 1 is {_f1_crash_every(k - 1):.4f})"
    return False, f"at k = {k} F1 is {_f1_crash_every(k):.4f}, under 0.99"


@check("steps_per_crash")
def check_steps_per_crash(value):
    """Mean steps between crashes of the paper's Q-learning with 3 sensors (TP, FP, FN of its Table 2).

    The chapter's Background gives two ways to read the paper's counts, and each has its answer:
    as a partition of the steps (every step one of TP, FP, FN: steps = TP + FP + FN, as our
    ``Report`` counts) or as the paper's own sums (TP + FP = the 17,492 steps, FN on top). Both
    divide the steps by the crashes, FP + FN; the check accepts either and says which it is.
    """
    if missing(value, "steps_per_crash"):
        return False, missing(value, "steps_per_crash")
    paper = PAPER_TABLE2[("qtable", 3)]
    tp, fp, fn = paper["tp"], paper["fp"], paper["fn"]
    crashes = fp + fn
    readings = {
        (tp + fp + fn) / crashes: (f"(TP + FP + FN) / (FP + FN) = {tp + fp + fn:,} / {crashes}: the steps read as a "
                                   "partition, as our Report counts them"),
        (tp + fp) / crashes: (f"(TP + FP) / (FP + FN) = {tp + fp:,} / {crashes}: the steps read the paper's way, "
                              "TP + FP = 17,492 with FN on top"),
    }
    value = float(value)
    for expected, how in readings.items():
        if math.isclose(value, expected, rel_tol=1e-3):
            return True, (f"one crash every {expected:.1f} steps ({expected / 10:.1f} s at 10 steps a second), "
                          f"for F1 0.9782; {how}")
    guesses = {tp / crashes: "TP / (FP + FN) leaves the crash steps out of the steps",
               (tp + fp + fn) / fp: "FP alone counts only the obstacle crashes; border crashes (FN) are crashes too",
               (tp + fp + fn) / fn: "FN alone counts only the border crashes; obstacle crashes (FP) are crashes too",
               crashes / (tp + fp + fn): "that is crashes per step; the question asks for steps per crash"}
    why = next((hint for guess, hint in guesses.items() if math.isclose(value, guess, rel_tol=1e-3)),
               "divide the steps by the crashes")
    return False, (f"{value:.2f} is not it: {why}. The crashes are FP + FN; the steps are TP + FP + FN if every "
                   f"step is one of the three (our Report), or TP + FP = 17,492 the paper's way (Background)")


@check("rocking_policy")
def check_rocking_policy(policy_class, steps=1_000):
    """Evaluate ``policy_class()`` on the test town: it must score F1 1.0 while never getting anywhere."""
    policy = policy_class()
    first = policy_class().act(np.zeros(5, np.float32), explore=False)
    if first is None:
        return False, missing(first, "Shuffle().act(obs)")
    report = evaluate(policy, World(layout="test", sensors=5, seed=1), steps=steps)
    if report.reverse_share < 0.45 or report.reverse_share > 0.55:
        return False, (f"your policy reverses on {report.reverse_share:.0%} of the steps; the exercise asks for "
                       f"FORWARD, REVERSE, FORWARD, ... ({int(Action.FORWARD)}, {int(Action.REVERSE)}, ...)")
    if report.crashes or abs(report.net_forward_km) > 0.01:
        return False, f"{report.crashes} crashes and {report.net_forward_km:.3f} km net forward: it should rock on the spot"
    return True, (f"F1 {report.f1:.4f}, reverse share {report.reverse_share:.2f}, net forward "
                  f"{report.net_forward_km:.3f} km: a perfect score for a car that goes nowhere")
