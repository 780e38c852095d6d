"""Device models that plug into a simulated Board: the HC-SR04 sonar, the L298N bridge with DC motors, a car.

* :class:`SimHCSR04` listens to TRIG and drives ECHO. A falling TRIG edge after at least 10 us
  HIGH fires a ping: ECHO rises ``echo_delay_s`` (430 us, as measured on a real module) later and
  stays HIGH for ``2 * d / speed_of_sound`` (58 us per cm at 343 m/s), or ``no_target_s`` (38 ms)
  when nothing is within 2-400 cm. The level is worked out from those two timestamps whenever it
  is read, so a busy-wait loop sees the edge at the right microsecond.
* :class:`SimMotor` is one bridge of an L298N with its DC motor: EN (PWM duty) and IN1/IN2 give
  forward, reverse, brake or coast (the datasheet's truth table), the duty passes a dead-band, and
  the speed follows the command with a first-order lag. :class:`SimL298N` holds the two bridges.
* :class:`SimCar` is a differential-drive car: two motors move a World car (or a :class:`Corridor`) through
  ``world.step_control(speed_sign, turn)`` and the World tells the sonar its distance.
"""
import math

import numpy as np


class SimHCSR04:
    """HC-SR04 model on ``board``: ``trig``/``echo`` are BCM numbers.

    ``distance`` is the range to the target in metres: a number, a callable ``f(t_s) -> metres``
    (``t_s`` = seconds since the board started), or an object with ``front_distance_m()`` (a
    World, or a :class:`SimCar`). ``fault`` may be set at any time to ``"no_echo"`` (ECHO never
    rises) or ``"stuck_high"`` (ECHO reads 1); ``noise_m`` adds Gaussian noise from a seeded
    ``numpy.random.Generator``. ``pings`` records ``(t_s, distance_m, echo_width_s)`` per ping.
    """

    MAX_RANGE_M = 4.0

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
        return 1 if self._rise <= t < self._fall else 0

    def next_change(self, t):
        """The next time after ``t`` (clock seconds) at which ECHO rises or falls by itself; ``inf`` if none."""
        if self.fault == "stuck_high":
            return math.inf
        if t < self._rise:
            return self._rise
        if t < self._fall:
            return self._fall
        return math.inf


class SimMotor:
    """One L298N bridge (``en``, ``in1``, ``in2`` BCM pins) with a DC motor; speed in -1..1 of full speed.

    ``deadband`` is the duty (0..1) below which the motor does not turn; above it the target speed
    is ``(duty - deadband) / (1 - deadband)``. The speed approaches its target as
    ``exp(-dt / tau_s)`` with ``tau_s`` (driving), ``brake_tau_s`` (IN1 == IN2, EN high) or
    ``coast_tau_s`` (EN low). The PWM ripple at 50 Hz is averaged away: the motor sees the duty.
    """

    def __init__(self, board, en, in1, in2, *, deadband=0.15, tau_s=0.1, brake_tau_s=0.03,
                 coast_tau_s=0.4):
        self.board, self.en, self.in1, self.in2 = board, en, in1, in2
        self.deadband, self.tau_s = deadband, tau_s
        self.brake_tau_s, self.coast_tau_s = brake_tau_s, coast_tau_s
        self._speed, self._t = 0.0, board.clock.now()
        self.trace = []                       # (t_s, mode, target) at every command change
        board.before_change.append(self._catch_up)
        board.after_change.append(self._record)
        board.attach(self)

    def command(self, t=None):
        """``(mode, target, tau_s)`` with mode in forward/reverse/brake/coast (the truth table)."""
        duty = self.board.duty(self.en, t)
        a, b = self.board.level(self.in1, t), self.board.level(self.in2, t)
        if duty <= 0.0:
            return "coast", 0.0, self.coast_tau_s
        if a == b:
            return "brake", 0.0, self.brake_tau_s
        drive = 0.0 if duty <= self.deadband else (duty - self.deadband) / (1.0 - self.deadband)
        mode = "forward" if a else "reverse"
        if drive == 0.0:
            return mode, 0.0, self.coast_tau_s
        return mode, drive if a else -drive, self.tau_s

    def speed(self, t=None):
        """Speed in -1..1 at time ``t`` (>= the last command change), without changing state."""
        t = self.board.clock.now() if t is None else t
        _, target, tau = self.command(t)
        dt = max(t - self._t, 0.0)
        return target + (self._speed - target) * math.exp(-dt / tau)

    def mode(self):
        """The bridge's mode now: ``"forward"``, ``"reverse"``, ``"brake"`` or ``"coast"`` (see :meth:`command`)."""
        return self.command()[0]

    def _catch_up(self, t):
        self._speed, self._t = self.speed(t), t

    def _record(self, t):
        mode, target, _ = self.command(t)
        if not self.trace or self.trace[-1][1:] != (mode, target):
            self.trace.append((t, mode, target))


class SimL298N:
    """An L298N module: bridge ``a`` (ena, in1, in2) and optional bridge ``b`` (enb, in3, in4)."""

    def __init__(self, board, ena, in1, in2, enb=None, in3=None, in4=None, **motor_options):
        self.a = SimMotor(board, ena, in1, in2, **motor_options)
        self.b = None if enb is None else SimMotor(board, enb, in3, in4, **motor_options)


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
