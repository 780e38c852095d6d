"""Solutions to chapter 7's exercises, run through the same checks as the chapter's cells.

Run from anywhere: python docs/solutions/07-reward-design.py (it puts docs/ on sys.path for `checks`).
"""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # docs/, where checks/ lives

from checks.ch07 import check_reward_design  # noqa: E402

SPEED_M_PER_STEP, TIGHTEST_RADIUS_M = 1.0, 10.0 / 1.5   # 10 m/s for 0.1 s; speed / turn_rate


def my_reward(forward_m, turned_rad):
    """+5 per metre of progress: metres forwards, a metre back counted 4 times, minus what the turn took."""
    moved = forward_m if forward_m >= 0 else 4.0 * forward_m
    return 5.0 * (moved - TIGHTEST_RADIUS_M * turned_rad) / SPEED_M_PER_STEP


check_reward_design(my_reward)

from checks.ch07 import check_rocking_value  # noqa: E402

gamma = 0.9
check_rocking_value((5.0 + gamma * -20.0) / (1 - gamma**2))  # the two-step cycle: (a + gamma b) / (1 - gamma**2)
