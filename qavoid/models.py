"""The one model loader: read a saved QTable or MLPQ, whichever the file holds, and check it fits a World.

``qavoid eval``, ``qavoid render``, the reproduction's animation and the Pi's policy runner all
load models through :func:`load_agent`, so a file means the same thing everywhere.
"""
import os

import numpy as np

from qavoid.io import read_kind


def _kinds():
    from qavoid.mlpq import MLPQ
    from qavoid.qtable import QTable

    return {QTable.kind: QTable, MLPQ.kind: MLPQ}


def load_agent(path, kind=None):
    """The agent saved in ``path`` (a :class:`~qavoid.qtable.QTable` or :class:`~qavoid.mlpq.MLPQ`).

    ``kind`` (``"qtable"`` or ``"mlpq"``), if given, is the only kind accepted. Raises
    ``FileNotFoundError`` for a missing file and ``ValueError`` for anything else wrong with it
    (not a qavoid model, corrupt, too large, another kind, non-finite weights).
    """
    kinds = _kinds()
    if kind is not None and kind not in kinds:
        raise ValueError(f"kind must be None or one of {sorted(kinds)}, got {kind!r}")
    found = read_kind(path)
    if found not in kinds or (kind is not None and found != kind):
        wanted = repr(kind) if kind is not None else f"one of {sorted(kinds)}"
        raise ValueError(f"model file {os.fspath(path)!r} holds a {found!r}; expected {wanted}")
    return kinds[found].load(path)


def model_sensors(agent):
    """Number of sensor readings an agent takes (its discretiser's sensors or its obs_dim)."""
    discretiser = getattr(agent, "discretiser", None)
    if discretiser is not None:
        return discretiser.n_sensors
    return int(agent.obs_dim)


def check_fits(agent, world):
    """Raise ``ValueError`` unless ``agent`` can drive ``world``: same sensors, finite weights.

    A 7-sensor model in a 3-sensor World would fail deep inside a matrix product; a model
    with NaN weights would act as action 0 everywhere and still score a high F1.
    """
    _check_sensors(agent, world)
    _check_finite(agent)


def _check_sensors(agent, world):
    world_dim = getattr(world, "obs_dim", None)
    if world_dim is None:
        return  # an environment that does not say: nothing to compare
    world_sensors = getattr(world, "n_sensors", world_dim)
    discretiser = getattr(agent, "discretiser", None)
    if discretiser is not None:  # a QTable reads the first n_sensors entries
        have, want = discretiser.n_sensors, world_sensors
    elif hasattr(agent, "obs_dim"):
        have, want = int(agent.obs_dim), int(world_dim)
    else:
        return  # a hand-written policy
    if have != want:
        unit = "sensors" if world_dim == world_sensors else "inputs"
        raise ValueError(f"the model has {have} {unit}, the World has {want}: make the World with "
                         f"sensors={have} (or use a model trained for {want})")


def _check_finite(agent):
    weights = [getattr(agent, "q", None)] + list(getattr(getattr(agent, "online", None), "params", []))
    for w in weights:
        if w is not None and not np.isfinite(w).all():
            raise ValueError(f"the model has non-finite weights ({int(np.size(w) - np.isfinite(w).sum())} "
                             "NaN or infinite values): it cannot be evaluated")
