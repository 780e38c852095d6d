"""Solutions to chapter 2's exercises, run through the same checks as the chapter's cells.

Run from anywhere: python docs/solutions/02-q-learning.py (it puts docs/ on sys.path for `checks`).
"""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # docs/, where checks/ lives

from checks.ch02 import check_n_states, check_q_update  # noqa: E402


def my_update(q, s, a, r, s_next, terminated, alpha, gamma):
    """Q-learning update of the table q (n_states, n_actions), in place; returns the TD error."""
    td_target = r + gamma * q[s_next].max() * (1 - terminated)  # a crash has no future
    td_error = td_target - q[s, a]
    q[s, a] += alpha * td_error
    return td_error


check_q_update(my_update)

my_answer = 3 ** 5  # 2 edges cut each sensor into 3 bins; 5 sensors combine freely
check_n_states(my_answer)
