"""Solutions to chapter 9's exercises, run through the same checks as the chapter's cells.

Run from anywhere: python docs/solutions/09-towns-it-has-never-seen.py (it puts docs/ on sys.path for `checks`).
"""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # docs/, where checks/ lives

from checks.ch09 import check_generalization_gap, check_validation_seeds  # noqa: E402


def validation_seeds(n):
    """n layout seeds to choose settings on: the training range, past the recipe's pool of 0-15."""
    return list(range(500, 500 + n))


check_validation_seeds(validation_seeds)


def generalization_gap(train_crashes, heldout_crashes, km_per_town):
    """Held-out crashes per km minus training crashes per km (each over all its towns' km)."""
    train = sum(train_crashes) / (km_per_town * len(train_crashes))
    heldout = sum(heldout_crashes) / (km_per_town * len(heldout_crashes))
    return heldout - train


check_generalization_gap(generalization_gap)
