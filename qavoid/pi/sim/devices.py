"""Device models that plug into a simulated Board: the HC-SR04 sonar, inputs that change over time, a car.

* :class:`SimHCSR04` listens to TRIG and drives ECHO. A falling TRIG edge after at least 10 us
  HIGH fires a ping: ECHO rises ``echo_delay_s`` (430 us, as measured on a real module) later and
  stays HIGH for ``2 * d / speed_of_sound`` (58 us per cm at 343 m/s), or ``no_target_s`` (38 ms)
  when nothing is within 2-400 cm. The level is worked out from those two timestamps whenever it
  is read, so a busy-wait loop sees the edge at the right microsecond.
* :class:`SimInput` drives an input pin by a schedule (a switch, a PIR sensor); :class:`SimButton`
  is a push button, and :class:`StepSchedule` a distance that steps over time.
* :class:`SimCar` is a differential-drive car: two motors (:mod:`qavoid.pi.sim.motors`) move a
  World car (or a :class:`Corridor`) through ``world.step_control(speed_sign, turn)`` and the
  World tells the sonar its distance.
"""
import math

import numpy as np


def _outside_sim():
    """The ``stacklevel`` that points a warning at the first caller outside qavoid.pi.sim."""
    import os
    import sys
    here = os.path.dirname(os.path.abspath(__file__))
    frame, level = sys._getframe(1), 1
    while frame is not None and os.path.dirname(os.path.abspath(frame.f_code.co_filename)) == here:
        frame, level = frame.f_back, level + 1
    return level


class SimHCSR04:
    """HC-SR04 model on ``board``: ``trig``/``echo`` are BCM numbers.

    ``distance`` is the range to the target in metres: a number, a callable ``f(t_s) -> metres``
    (``t_s`` = seconds since the board started), or an object with ``front_distance_m()`` (a
    World, or a :class:`SimCar`). ``fault`` may be set at any time to ``"no_echo"`` (ECHO never
    rises) or ``"stuck_high"`` (ECHO reads 1); ``noise_m`` adds Gaussian noise from a seeded
    ``numpy.random.Generator``. ``pings`` records ``(t_s, distance_m, echo_width_s)`` per ping.
    """

    MAX_RANGE_M = 4.0
    LATE_READ_S = 1e-3      # a read of ECHO this late after its edge is off by 17 cm or more

    def __init__(self, board, trig, echo, distance=1.0, *, echo_delay_s=430e-6,
                 speed_of_sound=343.0, no_target_s=0.038, noise_m=0.0, fault=None, seed=None):
        if fault not in (None, "no_echo", "stuck_high"):
            raise ValueError(f"fault must be None, 'no_echo' or 'stuck_high', got {fault!r}")
        self.board, self.trig, self.echo = board, trig, echo
        self.distance, self.fault, self.noise_m = distance, fault, float(noise_m)
        self.echo_delay_s, self.speed_of_sound = echo_delay_s, speed_of_sound
        self.no_target_s = no_target_s
        self.rng = np.random.default_rng(seed)
        self.pings = []
        self.late_reads = []          # (t_s, lateness_s): real-clock reads of ECHO that came late
        self.warn_late = not board.clock.virtual
        self._last_read = None
        self._rise = self._fall = -math.inf
        self._trig_level, self._trig_high_t = 0, None
        board.watch(trig, self._on_trig)
        board.drive(echo, self)
        board.attach(self)

    def distance_m(self, t):
        """The true range in metres (float, before noise) at board time ``t`` (clock seconds).

        A callable ``distance`` is given ``t - board.t0``; a World-like object is asked for its
        current ``front_distance_m()`` (``t`` is then unused).
        """
        d = self.distance
        if hasattr(d, "front_distance_m"):
            return float(d.front_distance_m())
        if callable(d):
            return float(d(t - self.board.t0))
        return float(d)

    def _on_trig(self, bcm, level, t):
        if level and not self._trig_level:
            self._trig_high_t = t
        elif not level and self._trig_level:
            long_enough = self._trig_high_t is not None and t - self._trig_high_t >= 10e-6
            if long_enough and t >= self._fall and self.fault != "no_echo":
                self._fire(t)       # a ping still in flight ignores new triggers
        self._trig_level = level

    def _fire(self, t):
        d = self.distance_m(t)
        if math.isnan(d):
            # a broken distance source is a broken sensor, never "nothing in range": ECHO stays LOW
            self.pings.append((t, d, None))
            return
        if self.noise_m > 0:
            d += self.rng.normal(0.0, self.noise_m)
        if d > self.MAX_RANGE_M or not math.isfinite(d):
            width = self.no_target_s
        else:
            width = 2.0 * max(d, 0.0) / self.speed_of_sound   # under 2 cm: unreliable on a real module
        self._rise = t + self.echo_delay_s
        self._fall = self._rise + width
        self.pings.append((t, d, width))

    def level(self, t):
        """ECHO level (int 0 or 1) at clock time ``t``: 1 while the last ping's echo is up, always 1 when stuck high."""
        if self.fault == "stuck_high":
            return 1
        if self.warn_late:
            self._check_late(t)
        return 1 if self._rise <= t < self._fall else 0

    def _check_late(self, t):
        """Real clock: a read that comes long after an ECHO edge the previous read had not seen
        means the script was descheduled (or slow) there, and its timing of that edge is off."""
        prev, self._last_read = self._last_read, t
        if prev is None or t <= prev:
            return
        for edge in (self._rise, self._fall):
            if prev < edge <= t and t - edge > self.LATE_READ_S:
                self.late_reads.append((t - self.board.t0, t - edge))
                if len(self.late_reads) == 1:
                    import warnings
                    warnings.warn(
                        f"HC-SR04 echo={self.echo}: the script read ECHO {(t - edge) * 1e3:.1f} ms "
                        f"after it changed (the process was not running then: another program or "
                        f"the machine's load held it up), so that reading is off by up to "
                        f"{(t - edge) * 17150:.0f} cm. Real-clock readings are unreliable on a "
                        "busy machine: take the median of several, or run with --virtual-clock.",
                        RuntimeWarning, stacklevel=_outside_sim())
                return

    def next_change(self, t):
        """The next time after ``t`` (clock seconds) at which ECHO rises or falls by itself; ``inf`` if none."""
        if self.fault == "stuck_high":
            return math.inf
        if t < self._rise:
            return self._rise
        if t < self._fall:
            return self._fall
        return math.inf


class SimInput:
    """Something that drives input pin ``bcm`` over time: a switch, a PIR sensor, a button.

    ``schedule`` is ``[(t_s, level), ...]`` with increasing times (seconds since the board
    started); ``initial`` holds before the first. A level is 0, 1 or None (not driving: the pull
    resistor decides, as for an open switch). Levels are computed from the times when read, and
    the changes are announced through ``next_change``, so polling, ``wait_for_edge`` and edge
    callbacks all see them at their exact times.
    """

    def __init__(self, board, bcm, initial=None, schedule=()):
        schedule = [(float(t), lv) for t, lv in schedule]
        for t, lv in schedule:
            if lv not in (0, 1, None) or not t >= 0:
                raise ValueError(f"schedule items must be (t_s >= 0, 0 | 1 | None), got {(t, lv)!r}")
        if any(a >= b for (a, _), (b, _) in zip(schedule, schedule[1:])):
            raise ValueError(f"schedule times must increase, got {[t for t, _ in schedule]!r}")
        if initial not in (0, 1, None):
            raise ValueError(f"initial must be 0, 1 or None, got {initial!r}")
        self.board, self.bcm, self.initial, self.schedule = board, bcm, initial, schedule
        board.drive(bcm, self)
        board.attach(self)

    def level(self, t):
        """0, 1 or None (not driving) at board time ``t`` (clock seconds)."""
        s, lv = t - self.board.t0, self.initial
        for t_i, lv_i in self.schedule:
            if s < t_i:
                break
            lv = lv_i
        return lv

    def next_change(self, t):
        """The next scheduled change after clock time ``t`` (``inf`` after the last)."""
        s = t - self.board.t0
        for t_i, _ in self.schedule:
            if t_i > s:
                return self.board.t0 + t_i
        return math.inf


class SimButton(SimInput):
    """A push button between ``bcm`` and GND: it reads 0 while pressed (use a pull-up), else the pull.

    ``presses`` is ``[(t_down_s, t_up_s), ...]`` in seconds since the board started, in order and
    not overlapping. gpiozero's ``Button`` (pull-up by default) sees ``is_pressed`` True then.
    """

    def __init__(self, board, bcm, presses):
        presses = [(float(a), float(b)) for a, b in presses]
        for (a, b), nxt in zip(presses, presses[1:] + [(math.inf, math.inf)]):
            if not 0 <= a < b < nxt[0]:
                raise ValueError(f"presses must be (down, up) with 0 <= down < up < the next "
                                 f"down, got {presses!r}")
        self.presses = presses
        super().__init__(board, bcm, None, [(t, lv) for a, b in presses for t, lv in ((a, 0), (b, None))])


class StepSchedule:
    """A distance that steps over time: ``initial_m`` until the first ``(t_s, d_m)`` of ``steps``, and so on.

    Called with ``t_s`` (seconds since the board started) it returns metres (float); this is
    what ``--hcsr04 ...,distance_cm=80,t2=10,t3=80`` builds (80 cm, 10 cm from 2 s, 80 cm from 3 s).
    """

    def __init__(self, initial_m, steps):
        steps = [(float(t), float(d)) for t, d in steps]
        if any(t1 >= t2 for (t1, _), (t2, _) in zip(steps, steps[1:])) or any(t < 0 for t, _ in steps):
            raise ValueError(f"steps must have increasing times >= 0, got {steps!r}")
        self.initial_m, self.steps = float(initial_m), steps

    def __call__(self, t_s):
        d = self.initial_m
        for t, d_step in self.steps:
            if t_s < t:
                break
            d = d_step
        return d


class SimCar:
    """Differential drive: motors ``left``/``right`` move a World car (hardware in the loop).

    Every ``world.dt`` seconds of board time the car calls
    ``world.step_control((vl + vr) / 2, (vr - vl) / 2)``. It catches up lazily, before every pin
    change and whenever the sonar asks ``front_distance_m()``, so no thread is needed. A crash is
    recorded in ``crashes`` (time, kind) and the World is reset. ``distance_scale`` divides the
    World's metres into the sonar's (a 10 m/s World car and a 25 cm robot differ in scale).
    """

    def __init__(self, world, left, right, *, distance_scale=1.0):
        self.world, self.left, self.right = world, left, right
        self.board = left.board
        self.distance_scale = float(distance_scale)
        self.dt_s = float(world.dt)
        self._t = self.board.clock.now()
        self.crashes, self.steps = [], 0
        self.board.before_change.insert(0, self.sync)   # before the motors update their state

    def sync(self, t=None):
        """Step the World in ``dt_s`` steps up to board time ``t`` (clock seconds, default now).

        Each step reads both motor speeds at that step's time and calls
        ``world.step_control(speed_sign, turn)`` with both clipped to [-1, 1]; a termination is
        recorded in ``crashes`` as ``(t_s, info["collision"])``, and the World is reset after a
        termination or truncation. A remainder under ``dt_s`` waits for the next call. Returns None.
        """
        t = self.board.clock.now() if t is None else t
        while self._t + self.dt_s <= t:
            self._t += self.dt_s
            vl, vr = self.left.speed(self._t), self.right.speed(self._t)
            speed_sign = max(-1.0, min(1.0, (vl + vr) / 2.0))
            turn = max(-1.0, min(1.0, (vr - vl) / 2.0))
            _, _, terminated, truncated, info = self.world.step_control(speed_sign, turn)
            self.steps += 1
            if terminated or truncated:
                if terminated:
                    self.crashes.append((self._t, info.get("collision")))
                self.world.reset()

    def front_distance_m(self):
        """Catch up to now (:meth:`sync`), then the World's front distance divided by ``distance_scale``, in metres."""
        self.sync()
        return self.world.front_distance_m() / self.distance_scale


class Corridor:
    """A straight track with boxes on it: the smallest World-like object a :class:`SimCar` can drive.

    The car starts at ``x = 0`` facing the boxes at ``obstacles_m`` (metres along the track) and
    moves ``speed_sign * max_speed_mps * dt`` per step (``turn`` is ignored). ``front_distance_m``
    is the gap from the front bumper to the nearest box ahead (``inf`` if none). Reaching a box is
    a crash (``terminated``). ``obstacles_m`` may be changed at any time, e.g. to clear the road.
    """

    def __init__(self, obstacles_m=(1.0,), max_speed_mps=0.5, dt=0.01):
        self.obstacles_m = list(obstacles_m)
        self.max_speed_mps, self.dt = float(max_speed_mps), float(dt)
        self.x = 0.0

    def reset(self, seed=None):
        """Put the car back at ``x = 0``; ``seed`` is ignored. Returns ``(None, {})`` (there is no observation)."""
        self.x = 0.0
        return None, {}

    def step_control(self, speed_sign, turn):
        """Move ``speed_sign * max_speed_mps * dt`` metres along the track (``turn`` is ignored).

        Returns ``(None, reward, terminated, False, info)`` like ``World.step_control``: reward
        -500.0 and ``terminated=True`` when the gap to the box ahead is 0 (a crash), else 5.0 and
        False; ``info = {"collision": "obstacle" or None, "distances": [gap_m]}``. A crash does
        not reset the car; call :meth:`reset`.
        """
        self.x += float(speed_sign) * self.max_speed_mps * self.dt
        gap = self.front_distance_m()
        crashed = gap <= 0.0
        info = {"collision": "obstacle" if crashed else None, "distances": [gap]}
        return None, (-500.0 if crashed else 5.0), crashed, False, info

    def front_distance_m(self):
        """Gap in metres (float, >= 0) to the nearest box ahead, ``inf`` if none.

        A box the car has passed by less than 5 cm still counts, with gap 0.
        """
        ahead = [b - self.x for b in self.obstacles_m if b - self.x > -0.05]
        return max(min(ahead), 0.0) if ahead else math.inf
