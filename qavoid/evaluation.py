"""The paper's evaluation: drive the greedy policy for a fixed number of steps, count and score.

Section 3.3 of the paper scores an agent by what happens at each of 17,492 test steps:

======  ============================================================================
TP      a step with a correct action: the car took it and did not crash
FP      a step that ended in a crash into an obstacle (``info["collision"] == "obstacle"``)
FN      a step that ended in a crash into the road border (``"border"``)
======  ============================================================================

With traffic (the World options ``traffic`` and ``pedestrians``) a step may also end in a
crash into another car (``"vehicle"``) or a pedestrian (``"pedestrian"``). Those are counted in
their own fields, ``vehicle_crashes`` and ``pedestrian_crashes``, and are none of TP, FP or FN,
so that FP and FN keep the paper's meaning. Every step is exactly one of these, so
``tp + fp + fn + vehicle_crashes + pedestrian_crashes == steps`` (``tp + fp + fn == steps``
without traffic). From them::

    precision = tp / (tp + fp)        recall = tp / (tp + fn)
    f1        = 2 * precision * recall / (precision + recall)

A score whose denominator is 0 is defined as 0.0 (scikit-learn's ``zero_division=0``): it
only happens when ``tp == 0``, where every other score is 0 as well.

These scores flatter every agent: a crash-free step is a "true positive", and crash-free
steps vastly outnumber crashes even for a poor driver. An agent that crashes once every 100
steps (every 100 m) has precision = recall = 0.99... and F1 about 0.995. :class:`Report`
therefore also carries driving metrics a reader can trust: crashes per km, the mean distance
between crashes and the share of steps spent reversing.
"""
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from qavoid import checks
from qavoid.actions import CODE_OF_COLLISION, COLLISION_NAMES, Action

REVERSE = int(Action.REVERSE)
CELL_M = 10.0  # side of the squares that cells_visited counts, metres (a road is 7 m wide)


def ratio(num, den):
    """num / den, and 0.0 when den == 0 (the convention of this module)."""
    return num / den if den else 0.0


def counted(n, word, plural=None):
    """``n`` and ``word`` as a report says them: "1 cell", "0 cells", "2 crashes" (``plural``,
    default ``word + "s"``, for any number but 1)."""
    return f"{n} {word if n == 1 else plural or word + 's'}"


@dataclass
class Report:
    """Counts and scores of one evaluation (section 3.3 of the paper) plus driving metrics.

    Fields (the counts; everything else is computed from them):
        steps: steps driven (int). ``tp + fp + fn + vehicle_crashes + pedestrian_crashes == steps``.
        tp: steps without a crash (int).
        fp: crashes into an obstacle (int).
        fn: crashes into the road border (int).
        distance_km: distance driven, the sum of ``|speed| * dt`` over the steps (float, km).
        reverse_steps: steps on which the policy chose REVERSE (int).
        truncations: episodes cut at the World's ``max_steps`` without a crash (int).
        cells_visited: distinct ``CELL_M`` x ``CELL_M`` (10 m x 10 m) squares of the town
            that the car was in after a step, over all its episodes (int). Rocking on the
            spot visits a handful; touring the town visits a hundred or more.
        vehicle_crashes: crashes into another car (int; 0 without traffic).
        pedestrian_crashes: crashes into a pedestrian (int).

    Properties: ``precision``, ``recall``, ``f1`` (0.0 where a denominator is 0),
    ``net_forward_km`` (forwards minus backwards),
    ``crashes`` (``fp + fn + vehicle_crashes + pedestrian_crashes``), ``crashes_per_km``, ``mean_km_between_crashes``
    (``math.inf`` when there was no crash; ``None`` in :meth:`to_dict`, since JSON has no
    infinity) and ``reverse_share`` (``reverse_steps / steps``).
    """

    steps: int
    tp: int
    fp: int
    fn: int
    distance_km: float
    reverse_steps: int = 0
    truncations: int = 0
    cells_visited: int = 0
    vehicle_crashes: int = 0
    pedestrian_crashes: int = 0

    def __post_init__(self):
        for name in ("steps", "tp", "fp", "fn", "reverse_steps", "truncations", "cells_visited",
                     "vehicle_crashes", "pedestrian_crashes"):
            setattr(self, name, checks.integer(f"Report.{name}", getattr(self, name), 0))
        total = self.tp + self.fp + self.fn + self.vehicle_crashes + self.pedestrian_crashes
        if total != self.steps:
            raise ValueError(f"Report counts must add up: tp + fp + fn + vehicle_crashes + "
                             f"pedestrian_crashes = {self.tp} + {self.fp} + {self.fn} + "
                             f"{self.vehicle_crashes} + {self.pedestrian_crashes} = {total}, "
                             f"but steps = {self.steps}")
        if self.reverse_steps > self.steps:
            raise ValueError(f"Report.reverse_steps ({self.reverse_steps}) cannot exceed steps ({self.steps})")
        d = float(self.distance_km)
        if not math.isfinite(d) or d < 0:
            raise ValueError(f"Report.distance_km must be a finite number >= 0, got {self.distance_km!r}")
        self.distance_km = d

    # ---- the paper's scores ---------------------------------------------------------------
    @property
    def precision(self):
        """tp / (tp + fp): of the steps that did not hit an obstacle, the share that did not crash."""
        return ratio(self.tp, self.tp + self.fp)

    @property
    def recall(self):
        """tp / (tp + fn)."""
        return ratio(self.tp, self.tp + self.fn)

    @property
    def f1(self):
        """Harmonic mean of precision and recall (0.0 when both are 0)."""
        p, r = self.precision, self.recall
        return ratio(2 * p * r, p + r)

    # ---- driving metrics ------------------------------------------------------------------
    @property
    def crashes(self):
        """Crashes of any kind: fp + fn + vehicle_crashes + pedestrian_crashes."""
        return self.fp + self.fn + self.vehicle_crashes + self.pedestrian_crashes

    @property
    def crashes_per_km(self):
        """Crashes per kilometre driven (0.0 when nothing was driven and nothing crashed)."""
        if self.distance_km == 0:
            return math.inf if self.crashes else 0.0
        return self.crashes / self.distance_km

    @property
    def mean_km_between_crashes(self):
        """Kilometres driven per crash; ``math.inf`` when the car never crashed."""
        return self.distance_km / self.crashes if self.crashes else math.inf

    @property
    def reverse_share(self):
        """Share of the steps on which the policy reversed, in [0, 1]."""
        return ratio(self.reverse_steps, self.steps)

    @property
    def net_forward_km(self):
        """Kilometres driven forwards minus kilometres driven backwards.

        ``distance_km`` counts every step, so a car that shuffles forward and back covers
        distance without getting anywhere; this is near 0 for such a car.
        """
        return self.distance_km * (1.0 - 2.0 * self.reverse_share)

    def to_dict(self):
        """Every count, score and metric as a JSON-able dict (``inf`` becomes ``None``)."""
        out = {"steps": self.steps, "tp": self.tp, "fp": self.fp, "fn": self.fn,
               "precision": self.precision, "recall": self.recall, "f1": self.f1,
               "crashes": self.crashes, "distance_km": self.distance_km,
               "crashes_per_km": self.crashes_per_km,
               "mean_km_between_crashes": self.mean_km_between_crashes,
               "reverse_steps": self.reverse_steps, "reverse_share": self.reverse_share,
               "net_forward_km": self.net_forward_km,
               "truncations": self.truncations, "cells_visited": self.cells_visited,
               "vehicle_crashes": self.vehicle_crashes,
               "pedestrian_crashes": self.pedestrian_crashes}
        return {k: (None if isinstance(v, float) and math.isinf(v) else v) for k, v in out.items()}

    def __str__(self):
        """The paper's counts and scores, then what the car did (net km, reversing, cells), then its
        crashes against the odometer, each number with what it measures."""
        movers = (f" ({self.vehicle_crashes} into cars, {self.pedestrian_crashes} into pedestrians)"
                  if self.vehicle_crashes or self.pedestrian_crashes else "")
        if self.crashes:
            rate = (f"{self.crashes_per_km:.3f} per km, one every {self.mean_km_between_crashes:.3f} km"
                    if self.distance_km else "all before the car moved")
        else:
            rate = "no crash"
        return "\n".join([
            f"{'steps':>7} {'TP':>7} {'FP':>6} {'FN':>6} {'precision':>10} {'recall':>8} {'F1':>8}",
            f"{self.steps:>7d} {self.tp:>7d} {self.fp:>6d} {self.fn:>6d} "
            f"{self.precision:>10.4f} {self.recall:>8.4f} {self.f1:>8.4f}",
            f"net forward {self.net_forward_km:.3f} km (metres forwards minus metres backwards), reversing on "
            f"{100 * self.reverse_share:.1f}% of the steps, {counted(self.cells_visited, 'cell')} of 10 m x 10 m entered",
            f"crashes {self.crashes}{movers} in an odometer of {self.distance_km:.3f} km (every metre driven, "
            f"forwards or backwards): {rate}",
        ])

    def summary(self):
        """One line: crashes, net forward km, reverse share and cells beside F1 (what training prints)."""
        movers = (f" ({self.vehicle_crashes} cars, {self.pedestrian_crashes} pedestrians)"
                  if self.vehicle_crashes or self.pedestrian_crashes else "")
        return (f"F1 {self.f1:.4f}, crashes {self.crashes}{movers}, net forward {self.net_forward_km:.2f} km, "
                f"reversing {100 * self.reverse_share:.0f}%, {self.cells_visited} cells")


def evaluate(agent, world, steps=17_492, seed=None):
    """Drive ``agent``'s greedy policy for ``steps`` steps on ``world`` and count as the paper does.

    The car starts with ``world.reset(seed=seed)``; after a crash or a time-limit truncation
    it is reset (continuing the World's own generator) and counting goes on, so exactly
    ``steps`` steps are scored. A step is TP if the car did not crash on it, FP if it hit an
    obstacle, FN if it hit the road border; a crash into another car or a pedestrian (with
    traffic) is counted in ``vehicle_crashes`` or ``pedestrian_crashes``.

    Args:
        agent: anything with ``act(obs, explore=False) -> int`` (``act_batch`` for a BatchWorld).
        world: a :class:`~qavoid.world.World`, or a :class:`~qavoid.world.BatchWorld`, whose
            cars' steps are counted together (car 0 to N-1 at each batched step, until
            ``steps`` are counted; the last batched step may be counted in part).
        steps: number of steps to score (int >= 1; the paper's 17,492).
        seed: seed for the first reset; ``None`` continues the World's generator, so a fresh
            ``World(..., seed=1)`` gives the same Report every time.

    Returns:
        :class:`Report`. The agent's random generator (``agent.rng``, used by QTable to break
        ties between equal greedy values) is restored afterwards, so evaluating does not
        change the agent and evaluating twice gives the same Report.
    """
    from qavoid.models import check_fits

    steps = checks.integer("steps", steps, 1)
    check_fits(agent, world)
    rng = getattr(agent, "rng", None)
    saved = rng.bit_generator.state if isinstance(rng, np.random.Generator) else None
    try:
        if hasattr(world, "n_cars"):
            counts = _drive_batch(agent, world, steps, seed)
        else:
            counts = _drive(agent, world, steps, seed)
    finally:
        if saved is not None:
            rng.bit_generator.state = saved
    # every action moves the car at the World's fixed speed, forwards or backwards
    distance_km = steps * abs(float(world.speed)) * float(world.dt) / 1000.0
    return Report(steps=steps, tp=counts.tp, fp=counts.fp, fn=counts.fn, distance_km=distance_km,
                  reverse_steps=counts.reverse_steps, truncations=counts.truncations,
                  cells_visited=counts.cells, vehicle_crashes=counts.vehicle, pedestrian_crashes=counts.pedestrian)


def count_cells(xy):
    """Distinct ``CELL_M``-metre squares holding the points ``xy`` (P, 2) metres: an int."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return len(np.unique(np.floor(xy / CELL_M).astype(np.int64), axis=0))


def drive(agent, world, obs, steps):
    """The greedy drive loop: ``steps`` steps of ``agent`` on ``world`` from observation ``obs``.

    Yields ``(action, reward, terminated, truncated, info)`` after each step (what
    ``World.step`` returned, the observation aside), *before* the World is reset after a crash
    or truncation, so a caller sees (or draws) the step that ended the episode. Evaluation
    counts with it, the figures and ``qavoid render`` draw with it (the HUD shows the reward).
    """
    for _ in range(steps):
        action = agent.act(obs, explore=False)
        obs, reward, terminated, truncated, info = world.step(action)
        yield action, reward, terminated, truncated, info
        if terminated or truncated:
            obs, _ = world.reset()


class Counts(NamedTuple):
    """What a drive counted: steps by outcome (TP, FP obstacle, FN border, into cars and
    pedestrians), steps reversing, episodes truncated, and the 10 m cells entered."""

    tp: int
    fp: int
    fn: int
    vehicle: int
    pedestrian: int
    reverse_steps: int
    truncations: int
    cells: int


def _drive(agent, world, steps, seed):
    """One car: the :class:`Counts` of ``steps`` greedy steps."""
    counted = np.zeros(len(COLLISION_NAMES), dtype=np.int64)  # steps per collision code
    reverse_steps = truncations = 0
    xy = np.empty((steps, 2))
    obs, _ = world.reset(seed=seed)
    for t, (action, _, terminated, truncated, info) in enumerate(drive(agent, world, obs, steps)):
        reverse_steps += action == REVERSE
        xy[t] = info["pose"][:2]
        counted[CODE_OF_COLLISION[info["collision"]]] += 1
        truncations += truncated and not terminated
    return Counts(*_counts(counted), int(reverse_steps), int(truncations), count_cells(xy))


def _counts(counted):
    """(tp, fp, fn, vehicle, pedestrian) from steps per collision code: TP no crash, FP
    obstacle, FN border, and the crashes into other cars and pedestrians."""
    return tuple(int(counted[CODE_OF_COLLISION[name]])
                 for name in (None, "obstacle", "border", "vehicle", "pedestrian"))


def _drive_batch(agent, world, steps, seed):
    """Many cars (a BatchWorld, which resets crashed cars itself): the same :class:`Counts`."""
    n = world.n_cars
    counted = np.zeros(len(COLLISION_NAMES), dtype=np.int64)  # steps per collision code
    reverse_steps = truncations = 0
    xy = []
    obs, _ = world.reset(seed=seed)
    done = 0
    while done < steps:
        actions = np.asarray(agent.act_batch(obs, explore=False))
        obs, _, terminated, truncated, info = world.step(actions)
        take = min(n, steps - done)
        counted += np.bincount(info["collision"][:take].astype(np.int64), minlength=len(counted))
        reverse_steps += int(np.count_nonzero(actions[:take] == REVERSE))
        truncations += int(np.count_nonzero(truncated[:take] & ~terminated[:take]))
        xy.append(info["poses"][:take, :2])
        done += take
    return Counts(*_counts(counted), reverse_steps, truncations, count_cells(np.concatenate(xy)))


# the held-out suite and the scoring of a policy on many towns live in qavoid.suite, which imports
# this module; they are importable from here too (loaded on first use, PEP 562)
_SUITE_NAMES = ("HELDOUT_SEEDS", "TRAINING_SEEDS", "SuiteReport", "SuiteTown", "evaluate_suite", "suite_towns")


def __getattr__(name):
    if name in _SUITE_NAMES:
        from qavoid import suite

        return getattr(suite, name)
    raise AttributeError(f"module 'qavoid.evaluation' has no attribute {name!r}")
