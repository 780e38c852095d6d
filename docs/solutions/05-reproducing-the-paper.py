"""Solutions to chapter 5's exercises, run through the same checks as the chapter's cells.

Run from anywhere: python docs/solutions/05-reproducing-the-paper.py (it puts docs/ on sys.path for `checks`).
"""
import math
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # docs/, where checks/ lives

from checks.ch05 import check_rocking_policy, check_smallest_k, check_steps_per_crash  # noqa: E402
from qavoid import Action  # noqa: E402
from qavoid.report import PAPER_TABLE2  # noqa: E402

# (k - 1) / (k - 1/2) >= 0.99  <=>  k - 1 >= 0.99 k - 0.495  <=>  0.01 k >= 0.505  <=>  k >= 50.5
my_k = math.ceil(0.505 / 0.01)
check_smallest_k(my_k)

paper = PAPER_TABLE2[("qtable", 3)]
steps_per_crash = (paper["tp"] + paper["fp"] + paper["fn"]) / (paper["fp"] + paper["fn"])
check_steps_per_crash(steps_per_crash)


class Shuffle:
    """Forward, back, forward, back: the car never gets anywhere."""

    def __init__(self):
        self.t = 0

    def act(self, obs, explore=True):
        """The action (int) for this step; obs is ignored."""
        self.t += 1
        return int(Action.FORWARD if self.t % 2 else Action.REVERSE)


check_rocking_policy(Shuffle)
# F1 is 1.0 (no crash ever) with net forward 0 km: report the driving metrics beside F1.
