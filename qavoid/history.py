"""What training records: the History of a run, and the state the training loop carries.

:class:`History` holds every per-iteration, per-episode, per-window and per-check number of a
run; :class:`LoopState` is what the loop carries from one iteration to the next (and a
checkpoint saves); :class:`Episode` and :class:`CurvePoint` are the records it appends.
"""
import dataclasses
import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from qavoid.actions import CRASH_BORDER, CRASH_OBSTACLE, CRASH_PEDESTRIAN, CRASH_VEHICLE
from qavoid.io import load_npz, save_npz


@dataclass
class History:
    """What happened during training, as numpy arrays.

    Per iteration (one car transition), length ``iterations``:
        loss: float64, the loss (MLPQ) or TD error (QTable) returned by ``observe``; NaN
            where the agent did not learn.
    Per finished episode, in the order they ended (crash or time limit):
        episode_return: float64, sum of rewards;  episode_length: int64, steps;
        episode_end: int64, the iteration at which it ended;  episode_crashed: bool.
    Per window of ``window`` iterations:
        crashes_obstacle, crashes_border: int64 crash counts;  epsilon: float64,
        the exploration rate at the window's end;  crashes_vehicle, crashes_pedestrian:
        int64 counts of crashes into other cars and pedestrians (World options traffic,
        pedestrians; zeros without them).
    Per greedy check (``train(..., curve_every=k)``: every k iterations the greedy policy
    drives ``curve_steps`` steps on ``curve_world``; empty arrays when not asked for):
        curve_iteration: int64, the iteration of the check;  curve_crashes_per_km,
        curve_net_km_per_1000 (net forward km per 1,000 steps: 1.0 is driving straight on
        all the time, 0.0 is rocking on the spot), curve_reverse_share,
        curve_cells_visited: float64/int64, the :class:`~qavoid.evaluation.Report` metrics.
    """

    window: int
    loss: np.ndarray
    episode_return: np.ndarray
    episode_length: np.ndarray
    episode_end: np.ndarray
    episode_crashed: np.ndarray
    crashes_obstacle: np.ndarray
    crashes_border: np.ndarray
    epsilon: np.ndarray
    curve_iteration: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    curve_crashes_per_km: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    curve_net_km_per_1000: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    curve_reverse_share: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    curve_cells_visited: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    crashes_vehicle: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    crashes_pedestrian: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def crashes(self):
        """Crashes of any kind per window, int64 ``(n_windows,)``."""
        return self.crashes_obstacle + self.crashes_border + self.crashes_vehicle + self.crashes_pedestrian

    def to_dict(self):
        """The fields as ``{name: array}`` (``window`` as a 0-d array)."""
        return {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def save(self, path):
        """Write the history to ``path`` as an .npz file (atomic)."""
        save_npz(path, "history", 1, self.to_dict(), {})

    @classmethod
    def load(cls, path):
        """Read a history written by :meth:`save`."""
        arrays, _ = load_npz(path, "history", 1)
        return cls._from_arrays(arrays, path)

    @classmethod
    def _from_arrays(cls, arrays, path):
        # the curve_* fields are empty for a run without greedy checks
        names = [f.name for f in dataclasses.fields(cls) if f.name in arrays or not f.name.startswith("curve_")]
        missing = [n for n in names if n not in arrays]
        if missing:
            raise ValueError(f"file {os.fspath(path)!r} has no history array(s) {missing}")
        values = {n: arrays[n] for n in names}
        values["window"] = int(values["window"])
        return cls(**values)


class Episode(NamedTuple):
    """One finished episode: its return, length (steps), the iteration it ended at, and
    whether it ended in a crash (else a time-limit truncation)."""

    ret: float
    length: int
    end: int
    crashed: bool


class CurvePoint(NamedTuple):
    """One greedy check of the driving curve (``train(..., curve_every=k)``)."""

    iteration: int
    crashes_per_km: float
    net_km_per_1000: float
    reverse_share: float
    cells_visited: int


@dataclass
class LoopState:
    """Everything the training loop carries from one iteration to the next (a checkpoint holds it all)."""

    it: int
    obs: np.ndarray
    ep_return: np.ndarray
    ep_length: np.ndarray
    loss: np.ndarray
    crashes: np.ndarray          # (windows, collision codes): crashes per window, by kind
    epsilon: np.ndarray
    episodes: list = dataclasses.field(default_factory=list)
    curve: list = dataclasses.field(default_factory=list)


def history_of(log_every, loop):
    """The :class:`History` of a finished (or checkpointed) loop."""
    ep = np.array(loop.episodes, dtype=np.float64).reshape(-1, 4)
    c = np.array(loop.curve, dtype=np.float64).reshape(-1, 5)
    crashes = loop.crashes
    return History(window=log_every, loss=loop.loss, episode_return=ep[:, 0],
                   episode_length=ep[:, 1].astype(np.int64), episode_end=ep[:, 2].astype(np.int64),
                   episode_crashed=ep[:, 3].astype(bool), crashes_obstacle=crashes[:, CRASH_OBSTACLE].copy(),
                   crashes_border=crashes[:, CRASH_BORDER].copy(), crashes_vehicle=crashes[:, CRASH_VEHICLE].copy(),
                   crashes_pedestrian=crashes[:, CRASH_PEDESTRIAN].copy(), epsilon=loop.epsilon,
                   curve_iteration=c[:, 0].astype(np.int64), curve_crashes_per_km=c[:, 1],
                   curve_net_km_per_1000=c[:, 2], curve_reverse_share=c[:, 3],
                   curve_cells_visited=c[:, 4].astype(np.int64))
