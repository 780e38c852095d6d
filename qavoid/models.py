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


def model_sensors(agent, obs_history=1):
    """Number of sensor readings an agent takes per step: its discretiser's sensors, or its
    obs_dim divided by ``obs_history`` (the World option it was trained with: an MLP's inputs
    are ``n_sensors * obs_history`` readings)."""
    discretiser = getattr(agent, "discretiser", None)
    if discretiser is not None:
        return discretiser.n_sensors
    obs_dim = int(agent.obs_dim)
    if obs_history < 1 or obs_dim % obs_history:
        raise ValueError(f"the model has {obs_dim} inputs, which is not a whole number of readings of "
                         f"obs_history={obs_history} stacked steps")
    return obs_dim // obs_history


def check_fits(agent, world):
    """Raise ``ValueError`` unless ``agent`` can drive ``world``: same sensors, the same stacked
    readings (``obs_history``), finite weights.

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
    world_history = getattr(world, "obs_history", 1)
    discretiser = getattr(agent, "discretiser", None)
    if discretiser is not None:  # a QTable reads the first n_sensors * history entries
        have, want = discretiser.n_sensors, world_sensors
        history = discretiser.history
    elif hasattr(agent, "obs_dim"):
        have, want = int(agent.obs_dim), int(world_dim)
        history = have // world_sensors if have % world_sensors == 0 else None
    else:
        return  # a hand-written policy
    if discretiser is None and have != want and history is not None and history != world_history:
        raise ValueError(f"the model has {have} inputs, {history} stacked readings of {world_sensors} sensors; "
                         f"the World stacks obs_history={world_history}: make the World with "
                         f"obs_history={history} (--world-option obs_history={history})")
    if have != want:
        unit = "sensors" if world_dim == world_sensors * world_history else "inputs"
        raise ValueError(f"the model has {have} {unit}, the World has {want}: make the World with "
                         f"sensors={have} (or use a model trained for {want})")
    if discretiser is not None and history != world_history:
        raise ValueError(f"the model's states stack {history} readings, the World stacks obs_history="
                         f"{world_history}: make the World with obs_history={history} "
                         f"(--world-option obs_history={history})")


def _check_finite(agent):
    weights = [getattr(agent, "q", None)] + list(getattr(getattr(agent, "online", None), "params", []))
    for w in weights:
        if w is not None and not np.isfinite(w).all():
            raise ValueError(f"the model has non-finite weights ({int(np.size(w) - np.isfinite(w).sum())} "
                             "NaN or infinite values): it cannot be evaluated")
