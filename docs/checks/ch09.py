"""Checks for chapter 9 (towns it has never seen): towns to choose settings on, the generalization gap."""
import numpy as np

from checks import check, diagnose, missing
from qavoid.evaluation import HELDOUT_SEEDS, TRAINING_SEEDS

#: the recipe's training pool: World(layout="random", towns=16) holds layout seeds 0-15
RECIPE_POOL = range(0, 16)


@check("validation_seeds")
def check_validation_seeds(my_validation_seeds, n=10):
    """Are ``my_validation_seeds(n)`` n layout seeds one may choose settings on, for the recipe?

    They must be distinct ints from the training range 0-999, outside the recipe's own pool
    (0-15: those measure training, not generalization) and never the held-out suite's 1000-1019.
    """
    seeds = my_validation_seeds(n)
    if missing(seeds, "the seeds your function returns"):
        return False, missing(seeds, "the seeds your function returns")
    try:
        seeds = [int(s) for s in seeds]
    except (TypeError, ValueError):
        return False, f"validation_seeds({n}) must give layout seeds (ints), got {seeds!r}"
    if len(seeds) != n or len(set(seeds)) != n:
        return False, f"validation_seeds({n}) gave {len(seeds)} seeds, {len(set(seeds))} distinct: it must give {n} distinct ones"
    held = sorted(set(seeds) & set(HELDOUT_SEEDS))
    if held:
        return False, (f"{held} are towns of the held-out suite: choosing settings on them makes the suite a "
                       f"training set, and its score no longer says anything about towns never seen")
    pool = sorted(set(seeds) & set(RECIPE_POOL))
    if pool:
        return False, (f"{pool} are towns of the recipe's training pool (layout seeds 0-15): the agent has "
                       f"driven them in training, so they measure how well it learned, not how it generalises")
    outside = sorted(s for s in seeds if s not in TRAINING_SEEDS)
    if outside:
        return False, f"{outside} are outside the training range 0-999 that the library keeps for such towns"
    return True, f"{n} towns of the training range, never trained on by the recipe and not held out"


def _gap(train_crashes, heldout_crashes, km_per_town):
    train_rate = np.sum(train_crashes) / (km_per_town * len(train_crashes))
    heldout_rate = np.sum(heldout_crashes) / (km_per_town * len(heldout_crashes))
    return heldout_rate - train_rate


@check("generalization_gap")
def check_generalization_gap(my_gap):
    """Does ``my_gap(train_crashes, heldout_crashes, km_per_town)`` give the held-out crashes per km
    minus the training crashes per km, each over all the km driven in its towns?"""
    cases = [([0, 1, 0, 2], [3, 5, 1, 0, 2, 4], 17.492), ([1], [1, 1, 1], 2.0), ([4, 0], [0, 0, 0], 1.0)]
    for train, held, km in cases:
        mine = my_gap(list(train), list(held), km)
        if missing(mine, "the gap your function returns"):
            return False, missing(mine, "the gap your function returns")
        want = _gap(train, held, km)
        if not np.isclose(float(mine), want, rtol=1e-9, atol=1e-12):
            hint = diagnose(mine, [
                (-want, "the sign is turned round: the gap is held-out minus training (positive when unseen towns are worse)"),
                (np.sum(held) / km - np.sum(train) / km,
                 "each town drove km_per_town: divide each sum of crashes by the km of all its towns, not of one"),
                (np.mean(held) - np.mean(train),
                 "those are crashes per town, not per km: divide by km_per_town"),
                (np.sum(held) - np.sum(train), "a difference of crash counts compares suites of different sizes: use crashes per km"),
            ])
            return False, (f"for training crashes {train}, held-out {held}, {km} km a town you gave {float(mine):.4f}, "
                           f"expected {want:.4f}" + (f": {hint}" if hint else ""))
    return True, "held-out crashes per km minus training crashes per km, on three suites"
