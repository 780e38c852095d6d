"""Drive the Pi car with a trained Q-network (an MLPQ ``.npz``), with the stop-go gate on top.

Each step reads the HC-SR04s one after another (in the order of the model's sensor angles),
builds the observation the World gave the agent in training (``distance / max_range_m`` as
float32, clipped to [0, 1]; a far reading counts as ``max_range_m``), asks
``agent.act(obs, explore=False)`` for an action and maps it to wheel speeds:

========= ============================ =====================================
action    (left, right) wheel speeds   note
========= ============================ =====================================
FORWARD   (+cruise, +cruise)
REVERSE   (-cruise, -cruise)           always allowed: it backs away
LEFT      (+cruise*inner, +cruise)     turns while moving forward, as in the World
RIGHT     (+cruise, +cruise*inner)
========= ============================ =====================================

Safety: a :class:`~qavoid.pi.control.SafetyGate` on the front sensor (the one nearest 0 deg)
vetoes every forward-moving action when it is not GO, and any sensor fault stops the car. The
policy can back off but never drive into something under 20 cm.
"""
import math

import numpy as np

from qavoid.models import load_agent
from qavoid.actions import Action

from .control import GO, ControlLoop, SafetyGate
from .hcsr04 import Reading

FORWARD, REVERSE, LEFT, RIGHT = Action.FORWARD, Action.REVERSE, Action.LEFT, Action.RIGHT
ACTION_NAMES = tuple(a.name for a in Action)


def wheel_speeds(action, cruise=0.6, inner=0.3):
    """``(left, right)`` in -1..1 for an action 0..3 (FORWARD, REVERSE, LEFT, RIGHT)."""
    if action == FORWARD:
        return cruise, cruise
    if action == REVERSE:
        return -cruise, -cruise
    if action == LEFT:
        return cruise * inner, cruise
    if action == RIGHT:
        return cruise, cruise * inner
    raise ValueError(f"action must be 0 FORWARD, 1 REVERSE, 2 LEFT or 3 RIGHT, got {action!r}")


class PolicyRunner(ControlLoop):
    """Drive ``motors`` (L298N, A = left, B = right) with ``agent`` reading ``sensors`` (HCSR04 list).

    ``sensor_angles_deg`` gives the angle of each sensor (same order as ``sensors`` and the
    model's observation); the gate watches the one nearest 0 deg. ``max_range_m`` is the World's
    sensor range (30 m) used to scale the observation. ``history`` holds
    ``(t_s, obs, action, applied, state)`` per step, where ``applied`` is the action actually
    driven (None when the gate stopped the car). Every way out of :meth:`run` stops the motors
    first (the stop guarantee of :class:`~qavoid.pi.control.ControlLoop`).
    """

    def __init__(self, gpio, agent, sensors, motors, *, sensor_angles_deg=None, max_range_m=30.0,
                 cruise=0.6, inner=0.3, gate=None, **loop_options):
        super().__init__(gpio, motors, **loop_options)
        self.agent, self.sensors = agent, list(sensors)
        obs_dim = getattr(agent, "obs_dim", len(self.sensors))
        if obs_dim != len(self.sensors):
            raise ValueError(f"the model expects {obs_dim} sensor readings, got {len(self.sensors)} sensors")
        angles = [0.0] * len(self.sensors) if sensor_angles_deg is None else list(sensor_angles_deg)
        if len(angles) != len(self.sensors):
            raise ValueError(f"sensor_angles_deg needs one angle per sensor ({len(self.sensors)}), got {angles!r}")
        self.front = int(np.argmin(np.abs(angles)))
        self.max_range_m, self.cruise, self.inner = float(max_range_m), cruise, inner
        self.gate = SafetyGate() if gate is None else gate
        self.history = []

    def observe(self, readings):
        """Readings -> observation float32 (n_sensors,) in [0, 1], or None if any sensor is faulty."""
        if any(r.fault for r in readings):
            return None
        d = np.array([self.max_range_m if r.distance_m is None or math.isinf(r.distance_m)
                      else r.distance_m for r in readings], dtype=np.float64)
        return np.clip(d / self.max_range_m, 0.0, 1.0).astype(np.float32)

    def step(self):
        """One cycle: ping every sensor, update the gate on the front one, act on the policy's action.

        A watchdog trip since the last step first forces the gate back to STOP. Any faulty reading
        brakes the car without asking the agent. Otherwise the action of
        ``agent.act(obs, explore=False)`` is driven when the gate is GO or the action is REVERSE,
        and the car brakes when it is not. Appends ``(t_s, obs, action, applied, state)`` to
        ``history`` and returns ``applied``: the action driven (int 0..3), or None if the car
        braked. Raises ValueError (from :func:`wheel_speeds`) if the gate is GO and the action is
        not 0..3.
        """
        readings = [s.read() for s in self.sensors]
        if self._trip_pending.is_set():
            self._trip_pending.clear()
            self.gate.force_stop()
        before = self.gate.state
        state = self.gate.update(readings[self.front])
        if state != before:
            self.log(f"gate {state} (front reading {readings[self.front].status})")
        obs = self.observe(readings)
        action = applied = None
        if obs is None:
            self.motors.brake()
        else:
            action = int(self.agent.act(obs, explore=False))
            if state == GO or action == REVERSE:
                applied = action
                self.motors.drive(*wheel_speeds(action, self.cruise, self.inner))
            else:
                self.motors.brake()
        self.history.append((readings[self.front].t_s, obs, action, applied, state))
        return applied


__all__ = ["PolicyRunner", "wheel_speeds", "load_agent", "Reading", "ACTION_NAMES",
           "FORWARD", "REVERSE", "LEFT", "RIGHT"]
