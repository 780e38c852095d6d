"""The car's four actions and the crash codes: what an agent and a World agree on.

numpy only, and nothing of the simulator: an agent (:mod:`qavoid.qtable`, :mod:`qavoid.mlpq`)
imports :class:`Action` from here without loading the ray caster.
"""
from enum import IntEnum

import numpy as np

from qavoid import checks


class Action(IntEnum):
    """The paper's four actions, in the paper's order. LEFT and RIGHT turn while moving forward."""

    FORWARD = 0
    REVERSE = 1
    LEFT = 2
    RIGHT = 3


#: the crash codes: integers inside (BatchWorld's ``info["collision"]`` int8 array), names
#: only where World.step shows them (``info["collision"]``)
NO_CRASH, CRASH_OBSTACLE, CRASH_BORDER, CRASH_VEHICLE, CRASH_PEDESTRIAN = 0, 1, 2, 3, 4
COLLISION_NAMES = {NO_CRASH: None, CRASH_OBSTACLE: "obstacle", CRASH_BORDER: "border",
                   CRASH_VEHICLE: "vehicle", CRASH_PEDESTRIAN: "pedestrian"}
CODE_OF_COLLISION = {name: code for code, name in COLLISION_NAMES.items()}

def check_action(action):
    """``action`` as a Python int in 0..3 (:func:`qavoid.checks.action`: TypeError or ValueError
    naming what was given). Accepts ints, numpy integers, 0-d integer arrays, :class:`Action`."""
    if type(action) is int and 0 <= action <= 3:   # the common case, first
        return action
    return checks.action("action", action, len(Action))


def check_actions(actions, n):
    """``actions`` as an (n,) integer array of values in 0..3 (:func:`qavoid.checks.actions`):
    ValueError for another shape or a value out of range, TypeError for a non-integer dtype."""
    a = np.asarray(actions)
    if a.shape != (n,):
        raise ValueError(f"actions must be an integer array of shape ({n},), one action per car, "
                         f"got shape {a.shape}")
    return checks.actions("actions", a, len(Action))
