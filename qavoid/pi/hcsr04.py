"""HC-SR04 ultrasonic range finder driver, for the real RPi.GPIO and the simulation alike.

One ping: TRIG HIGH for 10 us, then wait for ECHO to rise and fall, each wait with a deadline
(never an unbounded ``while GPIO.input(ECHO) == 0`` loop). The echo width gives the range:
``distance_m = width_s * speed_of_sound / 2`` (58 us per cm at 343 m/s).

A :class:`Reading` says what happened, because for a robot a missing echo must mean STOP:

=============== ================ ======================================================
status          distance_m       meaning
=============== ================ ======================================================
``"ok"``        metres           an echo inside the datasheet's 2-400 cm
``"far"``       ``math.inf``     the ~38 ms "nothing in range" pulse (over 400 cm)
``"too_close"`` metres           under 2 cm: the module reads junk there
``"no_echo"``   ``None``         ECHO never rose (wiring, divider ground, dead sensor)
``"stuck_high"`` ``None``        ECHO HIGH before the ping, or never fell
=============== ================ ======================================================
"""
import math
import statistics
from dataclasses import dataclass

from .clock import REAL

SPEED_OF_SOUND = 343.0          # m/s in air at 20 C
MIN_RANGE_M, MAX_RANGE_M = 0.02, 4.0
CYCLE_S = 0.06                  # datasheet: over 60 ms between pings


class SensorError(RuntimeError):
    """Raised by :meth:`HCSR04.distance_m` with ``strict=True`` when there is no valid reading."""


@dataclass(frozen=True)
class Reading:
    """One range reading: ``distance_m`` (float, ``inf`` or None), ``status``, ``t_s`` (clock time)."""
    distance_m: float | None
    status: str
    t_s: float

    @property
    def fault(self):
        """True for ``"no_echo"`` and ``"stuck_high"`` (no distance), and for a distance that is
        missing or NaN whatever the status (a broken source is never "clear"); ``"far"``
        (``inf``) and ``"too_close"`` are not faults."""
        d = self.distance_m
        return self.status in ("no_echo", "stuck_high") or d is None or d != d

    @property
    def distance_cm(self):
        """``distance_m`` in centimetres (``inf`` stays ``inf``), or None when there is no distance."""
        return None if self.distance_m is None else self.distance_m * 100.0


def clock_for(gpio):
    """The clock a GPIO module runs on: the simulated board's clock, or real time for a real Pi."""
    sim = getattr(gpio, "_sim", None)
    return sim.board.clock if sim is not None else REAL


class HCSR04:
    """Driver for one HC-SR04 on BCM pins ``trig`` and ``echo`` (ECHO through a 5 V -> 3.3 V divider).

    ``gpio`` is the RPi.GPIO module (real or simulated). The numbering mode must be BCM or unset
    (then it sets BCM). ``rise_timeout_s`` bounds the wait for ECHO to rise (the module takes
    ~0.43 ms), ``echo_timeout_s`` the wait for it to fall (the no-target pulse is ~38 ms).
    """

    def __init__(self, gpio, trig, echo, *, speed_of_sound=SPEED_OF_SOUND, rise_timeout_s=0.01,
                 echo_timeout_s=0.045, cycle_s=CYCLE_S, clock=None):
        self.gpio, self.trig, self.echo = gpio, trig, echo
        self.speed_of_sound = float(speed_of_sound)
        self.rise_timeout_s, self.echo_timeout_s = rise_timeout_s, echo_timeout_s
        self.cycle_s = cycle_s
        self.clock = clock_for(gpio) if clock is None else clock
        if gpio.getmode() is None:
            gpio.setmode(gpio.BCM)
        elif gpio.getmode() != gpio.BCM:
            raise ValueError(f"HCSR04 uses BCM numbers; the numbering mode is {gpio.getmode()!r}")
        gpio.setup(trig, gpio.OUT, initial=gpio.LOW)
        gpio.setup(echo, gpio.IN)
        self._last_ping = -math.inf

    def read(self):
        """Fire one ping and return its :class:`Reading` (waits at most ~cycle_s + 55 ms)."""
        g, clock = self.gpio, self.clock
        clock.sleep_until(self._last_ping + self.cycle_s)   # let the previous echo die away
        if g.input(self.echo):
            self._last_ping = clock.now()     # keep the pace even when we cannot ping
            return Reading(None, "stuck_high", self._last_ping)
        g.output(self.trig, g.HIGH)
        clock.sleep(10e-6)
        g.output(self.trig, g.LOW)
        t_trig = self._last_ping = clock.now()
        t_rise = t_trig
        while not g.input(self.echo):
            t_rise = clock.now()
            if t_rise - t_trig > self.rise_timeout_s:
                return Reading(None, "no_echo", t_rise)
        t_fall = t_rise
        while g.input(self.echo):
            t_fall = clock.now()
            if t_fall - t_rise > self.echo_timeout_s:
                return Reading(None, "stuck_high", t_fall)
        d = (t_fall - t_rise) * self.speed_of_sound / 2.0
        if d > MAX_RANGE_M:
            return Reading(math.inf, "far", t_fall)
        if d < MIN_RANGE_M:
            return Reading(d, "too_close", t_fall)
        return Reading(d, "ok", t_fall)

    def distance_m(self, samples=5, strict=False):
        """Median of ``samples`` pings in metres (``inf`` = nothing in range).

        Any fault among the pings makes the whole result a fault (fail-safe): None, or
        :class:`SensorError` with ``strict=True``.
        """
        readings = [self.read() for _ in range(samples)]
        bad = [r for r in readings if r.fault]
        if bad:
            if strict:
                raise SensorError(f"HC-SR04 trig={self.trig} echo={self.echo}: {bad[0].status}")
            return None
        return statistics.median(r.distance_m for r in readings)
