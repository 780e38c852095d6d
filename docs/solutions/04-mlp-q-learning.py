"""Solutions to chapter 4's exercises, run through the same checks as the chapter's cells.

Run from anywhere: python docs/solutions/04-mlp-q-learning.py (it puts docs/ on sys.path for `checks`).
"""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # docs/, where checks/ lives

import numpy as np  # noqa: E402

from checks.ch04 import check_no_target_td, check_td_target  # noqa: E402


def my_td_target(q_online_next, q_target_next, reward, terminated, gamma, scale, double):
    """TD targets (B,) from Q-values (B, A) of both networks at s', rewards (B,) and 0/1 flags (B,)."""
    rows = np.arange(len(reward))
    picker = q_online_next if double else q_target_next  # double DQN: the online net picks a*
    best = np.argmax(picker, axis=1)
    value = q_target_next[rows, best]                     # the target net values it either way
    return scale * reward + gamma * (1.0 - terminated) * value


def no_target_td(q_online_next, reward, terminated, gamma, scale):
    """TD targets (B,) of an agent without a target network, from the online Q-values (B, A) at s'."""
    return scale * reward + gamma * (1.0 - terminated) * q_online_next.max(axis=1)


check_td_target(my_td_target)
check_no_target_td(no_target_td)
# Why it moves: the target is computed by the very network the update changes, so every
# gradient step shifts the target it was aiming at (a dog chasing its tail); the target
# network freezes it for target_every steps.
