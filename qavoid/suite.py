"""Suites of towns: the held-out suite, and a policy scored town by town on a suite.

:func:`evaluate_suite` scores a policy on every town of a suite, each as
:func:`qavoid.evaluation.evaluate` scores one World, and aggregates them in a
:class:`SuiteReport`. The held-out suite (the test town and the random towns of layout seeds
1000-1019, :data:`HELDOUT_SEEDS`) is for evaluation only: nothing in the library trains on it
or chooses a setting by it. All of it is importable from :mod:`qavoid.evaluation` too.
"""
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from qavoid import checks
from qavoid.evaluation import evaluate, ratio

#: layout seeds of the held-out suite's random towns: used for evaluation only, never for
#: training or for choosing settings anywhere in the library (training pools use 0-999)
HELDOUT_SEEDS = tuple(range(1000, 1020))
#: layout seeds the library's training pools draw from
TRAINING_SEEDS = range(0, 1000)


class SuiteTown(NamedTuple):
    """One town of a suite: its name (``"test"``, ``"random 1000"``) and the World keywords
    that build it (``layout``, and ``layout_seed`` for a random town)."""

    name: str
    world: dict


def suite_towns(suite="heldout"):
    """The towns of a suite, as a list of :class:`SuiteTown`.

    ``"heldout"``: the test town, then the random towns of layout seeds 1000-1019 (21 towns).
    A sequence of ints: the random towns of those layout seeds (for example a training pool's
    ``range(layout_seed, layout_seed + towns)``).
    """
    if isinstance(suite, str):
        if suite != "heldout":
            raise ValueError(f"suite must be 'heldout' or a sequence of layout seeds, got {suite!r}")
        return [SuiteTown("test", {"layout": "test"})] + suite_towns(HELDOUT_SEEDS)
    try:
        seeds = [checks.integer("layout seed", s, 0) for s in suite]
    except TypeError:
        raise TypeError(f"suite must be 'heldout' or a sequence of layout seeds, got {suite!r}") from None
    if not seeds:
        raise ValueError("suite must name at least one town, got an empty sequence")
    return [SuiteTown(f"random {s}", {"layout": "random", "layout_seed": s}) for s in seeds]


@dataclass
class SuiteReport:
    """One :class:`Report` per town of a suite, and their aggregate.

    ``towns`` (names) and ``reports`` are aligned. The aggregate: ``median_crashes`` and
    ``worst_crashes`` (crashes per town in its ``steps`` steps), ``median_net_km`` and
    ``worst_net_km`` (net forward km per town), ``crashes_per_km`` (all crashes over all km
    driven), ``reverse_share`` (over all steps) and ``cells_visited`` (summed over towns).
    """

    towns: list
    reports: list

    def _each(self, name):
        return np.array([getattr(r, name) for r in self.reports], dtype=np.float64)

    @property
    def median_crashes(self):
        return float(np.median(self._each("crashes")))

    @property
    def worst_crashes(self):
        return int(self._each("crashes").max())

    @property
    def total_crashes(self):
        return int(self._each("crashes").sum())

    @property
    def median_net_km(self):
        return float(np.median(self._each("net_forward_km")))

    @property
    def worst_net_km(self):
        return float(self._each("net_forward_km").min())

    @property
    def crashes_per_km(self):
        km = self._each("distance_km").sum()
        return ratio(self.total_crashes, km)

    @property
    def reverse_share(self):
        return ratio(float(self._each("reverse_steps").sum()), float(self._each("steps").sum()))

    @property
    def cells_visited(self):
        return int(self._each("cells_visited").sum())

    def to_dict(self):
        """Per town (name and :meth:`Report.to_dict`) and the aggregate, JSON-able."""
        return {"towns": [dict(town=t, **r.to_dict()) for t, r in zip(self.towns, self.reports)],
                "median_crashes": self.median_crashes, "worst_crashes": self.worst_crashes,
                "total_crashes": self.total_crashes, "median_net_km": self.median_net_km,
                "worst_net_km": self.worst_net_km, "crashes_per_km": self.crashes_per_km,
                "reverse_share": self.reverse_share, "cells_visited": self.cells_visited}

    def __str__(self):
        steps = self.reports[0].steps
        lines = [f"{'town':<12} {'crashes':>7} {'per km':>7} {'net km':>7} {'reversing':>9} {'cells':>6}"]
        for name, r in zip(self.towns, self.reports):
            lines.append(f"{name:<12} {r.crashes:>7d} {r.crashes_per_km:>7.3f} {r.net_forward_km:>7.2f} "
                         f"{100 * r.reverse_share:>8.1f}% {r.cells_visited:>6d}")
        lines.append(f"{len(self.towns)} towns, {steps:,} steps each: median {self.median_crashes:g} crashes "
                     f"(worst {self.worst_crashes}), median net {self.median_net_km:.2f} km "
                     f"(least {self.worst_net_km:.2f}), {self.crashes_per_km:.3f} crashes per km, "
                     f"reversing {100 * self.reverse_share:.1f}%")
        return "\n".join(lines)


def evaluate_suite(agent, suite="heldout", sensors=7, steps=17_492, seed=1, progress=None, **options):
    """Score ``agent``'s greedy policy on every town of a suite: a :class:`SuiteReport`.

    Each town is scored as :func:`evaluate` scores one World: ``World(**town, sensors=sensors,
    seed=seed, **options)``, ``steps`` steps from ``reset(seed=seed)``, a crash or truncation
    restarting the car. ``suite``: ``"heldout"`` (the test town and layout seeds 1000-1019,
    see :data:`HELDOUT_SEEDS`) or a sequence of layout seeds (see :func:`suite_towns`).
    ``options``: World options (``obs_history``, ``reward``...; not ``layout_seed``/``towns``).
    ``progress``: None prints a line per town when the suite is long (more than 4 towns),
    True always, False never, or a callable taking the line.
    """
    from qavoid.world import World

    towns = suite_towns(suite)
    steps = checks.integer("steps", steps, 1)
    for name in ("layout_seed", "towns", "layout"):
        if name in options:
            raise ValueError(f"evaluate_suite: option {name} is set by the suite's towns, got {name}={options[name]!r}")
    say = _progress_printer(progress, len(towns) > 4)
    reports = []
    for k, town in enumerate(towns, 1):
        world = World(sensors=sensors, seed=seed, **town.world, **options)
        report = evaluate(agent, world, steps=steps, seed=seed)
        reports.append(report)
        if say:
            say(f"suite town {k}/{len(towns)} ({town.name}): {report.crashes} crashes, "
                f"net {report.net_forward_km:.2f} km, reversing {100 * report.reverse_share:.0f}%")
    return SuiteReport([t.name for t in towns], reports)


def _progress_printer(progress, default):
    """The callable that prints progress lines (None when there are none)."""
    if callable(progress):
        return progress
    if progress is None:
        progress = default
    if progress is True:
        return lambda line: print(line, flush=True)
    if progress is False:
        return None
    raise TypeError(f"progress must be None, True, False or a callable, got {progress!r}")
