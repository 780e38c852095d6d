"""Hand-written baseline policies: the yardsticks a learned agent is compared with.

Each policy reads the same observation an agent does (the sensor readings divided by the
range) and has the agents' acting interface, ``act(obs, explore=False) -> int`` and
``act_batch(obs, explore=False) -> (N,) int64``, so :func:`qavoid.evaluate` scores it like
any agent. None of them learns.

=============  ==========================================================================
``Reflex``     steer towards the freer side, reverse when something is close (drives,
               but nervously: it reverses on about a third of its steps)
``LaneKeeper`` drive straight on, turn only at what is ahead, keep off the kerbs: what a
               driver does; it tours the whole town without reversing
``Rocking``    FORWARD, REVERSE, FORWARD, ... on the spot: never crashes and goes nowhere,
               the policy the paper's reward (+5 for every crash-free step) pays best
=============  ==========================================================================

Example::

    from qavoid import World, evaluate
    from qavoid.policies import LaneKeeper
    world = World(layout="test", sensors=7, seed=1)
    print(evaluate(LaneKeeper.for_world(world), world, steps=2_000))
"""
import math

import numpy as np

from qavoid import checks
from qavoid.actions import Action


class _SensorPolicy:
    """A policy of the sensor readings in metres; subclasses define :meth:`decide`."""

    def __init__(self, sensor_angles, max_range=30.0):
        angles = np.asarray(sensor_angles, dtype=np.float64)
        if angles.ndim != 1 or len(angles) == 0 or not np.all(np.isfinite(angles)):
            raise ValueError(f"sensor_angles must be a non-empty 1-D sequence of finite angles in radians, "
                             f"got {sensor_angles!r}")
        self.sensor_angles = angles
        self.max_range = checks.positive("max_range", max_range)  # metres
        self.obs_dim = len(angles)

    @classmethod
    def for_world(cls, world, **kwargs):
        """The policy for ``world``'s sensors (its angles and range)."""
        return cls(world.sensor_angles, world.max_range, **kwargs)

    def act(self, obs, explore=False):
        """The action for one observation ``(n_sensors,)`` in [0, 1]; ``explore`` is ignored."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.obs_dim,):
            raise ValueError(f"obs must have shape ({self.obs_dim},) for this policy's "
                             f"{self.obs_dim} sensors, got shape {obs.shape}")
        if not np.isfinite(obs).all():  # NaN compares False with every threshold: it would read as "far"
            raise ValueError(f"obs must hold finite readings, got {obs.tolist()}")
        return int(self.decide(obs * self.max_range))

    def act_batch(self, obs, explore=False):
        """Actions ``(N,)`` int64 for observations ``(N, n_sensors)``."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs must have shape (N, {self.obs_dim}), got shape {obs.shape}")
        return np.array([self.act(o) for o in obs], dtype=np.int64)

    def _reading(self, distances_m, angle_deg):
        """The reading of the sensor nearest to ``angle_deg`` degrees (left positive)."""
        return distances_m[np.argmin(np.abs(self.sensor_angles - math.radians(angle_deg)))]


class Reflex(_SensorPolicy):
    """Turn towards the freer side; reverse when the way ahead is closer than ``reverse_m``.

    The rule of ``examples/drive.py``: reverse under ``reverse_m`` (3 m) ahead; drive
    straight when more than 15 m is free ahead and both sides look alike (their mean
    readings within 4 m); otherwise turn towards the side whose sensors read further.
    """

    def __init__(self, sensor_angles, max_range=30.0, reverse_m=3.0):
        super().__init__(sensor_angles, max_range)
        if not (np.any(self.sensor_angles > 0) and np.any(self.sensor_angles < 0)):
            # with no sensor on one side, its mean reading is NaN and every comparison False:
            # the policy would turn RIGHT whatever it read
            raise ValueError("Reflex needs at least one sensor on each side of the heading (angles > 0 and < 0), "
                             f"got angles {np.degrees(self.sensor_angles).round(1).tolist()} deg")
        self.reverse_m = checks.number("reverse_m", reverse_m, 0.0, self.max_range)

    def decide(self, d):
        ahead = self._reading(d, 0.0)
        if ahead < self.reverse_m:
            return Action.REVERSE
        left = d[self.sensor_angles > 0].mean()
        right = d[self.sensor_angles < 0].mean()
        if ahead > 15.0 and abs(left - right) < 4.0:
            return Action.FORWARD
        return Action.LEFT if left > right else Action.RIGHT


class LaneKeeper(_SensorPolicy):
    """Drive on, turn only for what is ahead, keep off the kerbs, reverse only when boxed in.

    In order, with ``d(angle)`` the reading of the sensor nearest that angle (metres):

    1. ``d(0) < reverse_m`` (1.5 m): REVERSE, nothing else gets out;
    2. ``d(0) < turn_m`` (8 m): something is ahead, turn towards the side whose 45-degree
       sensor reads further;
    3. a side is too close: the sensor at angle ``a`` (of those at 50 degrees or more, or
       the 45-degree ones on a 3-sensor car) sees the kerb at ``d(a) * sin(a)`` metres to the
       side; under ``kerb_m`` it steers away from that side. The thresholds are the readings
       2.5 m at 60 degrees and 1.6 m at 75 degrees (``kerb_m`` = 2.17 and 1.55 m to the side);
    4. else FORWARD.
    """

    def __init__(self, sensor_angles, max_range=30.0, reverse_m=1.5, turn_m=8.0):
        super().__init__(sensor_angles, max_range)
        self.reverse_m = checks.number("reverse_m", reverse_m, 0.0, self.max_range)
        self.turn_m = checks.number("turn_m", turn_m, self.reverse_m, self.max_range)  # turn before reversing
        a = np.abs(self.sensor_angles)
        side = a >= math.radians(50) if np.any(a >= math.radians(50)) else a >= math.radians(40)
        self._side = side
        # lateral clearance below which a side sensor means "too close": 2.5 m read at 60 deg,
        # 1.6 m at 75 deg; in between (and at 45 deg) interpolated along the line through both
        deg = np.degrees(a)
        self._kerb_m = np.interp(deg, [60.0, 75.0], [2.5 * math.sin(math.radians(60)),
                                                     1.6 * math.sin(math.radians(75))],
                                 left=2.5 * math.sin(math.radians(60)))
        self._sin = np.sin(a)

    def decide(self, d):
        ahead = self._reading(d, 0.0)
        if ahead < self.reverse_m:
            return Action.REVERSE
        if ahead < self.turn_m:
            return Action.LEFT if self._reading(d, 45.0) > self._reading(d, -45.0) else Action.RIGHT
        close = self._side & (d * self._sin < self._kerb_m)
        if close.any():
            # steer away from the side with the tightest clearance
            worst = np.flatnonzero(close)[np.argmin((d * self._sin - self._kerb_m)[close])]
            return Action.RIGHT if self.sensor_angles[worst] > 0 else Action.LEFT
        return Action.FORWARD


class Rocking(_SensorPolicy):
    """FORWARD, REVERSE, FORWARD, REVERSE, ... whatever the sensors say: rocking on the spot.

    It never crashes where it starts with 1 m free ahead, and it earns the paper's +5 at every
    step, exactly as much as driving does: the reward hack of chapter 07, written by hand.
    ``reset()`` starts the sequence again with FORWARD.
    """

    def __init__(self, sensor_angles=(0.0,), max_range=30.0):
        super().__init__(sensor_angles, max_range)
        self._next = Action.FORWARD

    def reset(self):
        """Start again with FORWARD."""
        self._next = Action.FORWARD

    def decide(self, d):
        action = self._next
        self._next = Action.REVERSE if action == Action.FORWARD else Action.FORWARD
        return action

    def act_batch(self, obs, explore=False):
        """The same action for every car: all cars rock in step. An empty batch gets no actions
        (and the sequence does not advance)."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs must have shape (N, {self.obs_dim}), got shape {obs.shape}")
        if len(obs) == 0:
            return np.zeros(0, dtype=np.int64)
        return np.full(len(obs), self.act(obs[0]), dtype=np.int64)


#: the baselines by name, as the CLI and the report name them
BASELINES = {"reflex": Reflex, "lane-keeper": LaneKeeper, "rocking": Rocking}
