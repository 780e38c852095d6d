"""Solutions to chapter 8's exercises, run through the same checks as the chapter's cells.

Run from anywhere: python docs/solutions/08-moving-obstacles.py (it puts docs/ on sys.path for `checks`).
"""
import math
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # docs/, where checks/ lives

from checks.ch08 import check_crash_kinds, check_steps_to_contact  # noqa: E402
from qavoid import BatchWorld  # noqa: E402


def steps_to_contact(now, before):
    """Steps until the reading reaches 0 at its present rate of fall (inf if it is not falling)."""
    fall = before - now
    return now / fall if fall > 0 else math.inf


check_steps_to_contact(steps_to_contact)

world = BatchWorld(layout="train", sensors=7, n_cars=64, seed=0, traffic=10, pedestrians=10)
rng = np.random.default_rng(0)
world.reset(seed=0)
counted = np.zeros(5, dtype=np.int64)
for _ in range(200):
    _, _, _, _, info = world.step(rng.integers(0, 4, size=64))
    counted += np.bincount(info["collision"].astype(np.int64), minlength=5)
my_counts = dict(zip(("obstacle", "border", "vehicle", "pedestrian"), counted[1:].tolist()))
print(my_counts)
check_crash_kinds(my_counts)
