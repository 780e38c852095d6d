"""L298N dual H-bridge driver: direction on IN1/IN2, speed as 50 Hz PWM on EN (jumpers removed).

Truth table (datasheet): EN HIGH with IN1 != IN2 drives (IN1 HIGH = forward), EN HIGH with
IN1 == IN2 brakes, EN LOW lets the motor coast. Every output is set up LOW before the PWM starts,
so the bridge comes up disabled. ``stop()`` is the safe state: EN duty 0 and IN1 = IN2 = LOW.

The stop is the most trusted call here, so it is built differently from ``drive``/``brake``:

* **It never waits for a lock.** ``drive`` and ``brake`` hold the bridge's lock while they write;
  a GPIO call that hangs inside them holds it too. ``stop`` writes the pins directly, so the
  watchdog's stop from its own thread lands at once even then.
* **It wins over a drive it overlaps.** Each stop bumps a counter before and after its writes
  (the counter's own lock is held for the increment only, never across a pin write). ``drive``
  and ``brake`` check the counter after every write; if a stop came in meanwhile they write the
  safe state again and give up. So a hung write that finally completes after the watchdog's stop
  (its duty landing *after* the stop's duty 0) is undone at once, not left driving. Pin writes
  are absolute levels, not toggles, so writing the safe state twice is harmless.
* **Each write is on its own.** EN duty 0, IN1 LOW, IN2 LOW are three writes, each in its own
  ``try``; if the duty write fails, the PWM is stopped instead (its thread drives EN LOW as it
  exits) and EN is written LOW. The first error is re-raised after all of them.
* On a two-bridge module :meth:`L298N.stop` stops each bridge even if the other one's stop raised.
"""
import threading

from .failsafe import run_all

PWM_HZ = 50.0          # the paper's PWM frequency


class HBridge:
    """One bridge of the L298N: ``en`` (PWM), ``in1``, ``in2`` are channels in the current mode."""

    def __init__(self, gpio, en, in1, in2, frequency_hz=PWM_HZ):
        self.gpio, self.en, self.in1, self.in2 = gpio, en, in1, in2
        for ch in (in1, in2, en):
            gpio.setup(ch, gpio.OUT, initial=gpio.LOW)
        self.pwm = gpio.PWM(en, frequency_hz)
        self.pwm.start(0)
        self.speed, self._duty = 0.0, 0.0
        self._closed = False
        # drive/brake take this so that two of them never interleave their writes (re-entrant: a
        # virtual clock runs timer jobs inside our own writes). stop() never takes it.
        self._lock = threading.RLock()
        self._stops = 0                     # bumped by every stop; see the module docstring
        self._stops_lock = threading.RLock()   # held for `+= 1` only (re-entrant: signal handlers)

    def drive(self, speed, *, since=None):
        """``speed`` in -1..1: the sign picks forward/reverse, the size the PWM duty.

        Does nothing once the bridge is closed. A :meth:`stop` that overlaps this call wins: the
        bridge ends in the safe state. ``since`` (a value of :attr:`stops` read earlier) makes a
        stop since then win too; :meth:`L298N.drive` uses it so that a stop between its two
        bridges' drives also holds off the second one.
        """
        speed = float(speed)
        if not -1.0 <= speed <= 1.0:
            raise ValueError(f"speed must be in [-1, 1], got {speed!r}")
        g = self.gpio
        levels = [g.LOW, g.LOW] if speed == 0.0 else [g.HIGH, g.LOW] if speed > 0 else [g.LOW, g.HIGH]
        duty = abs(speed) * 100.0

        def direction():
            g.output([self.in1, self.in2], levels)

        def set_duty():
            self._set_duty(duty)

        with self._lock:
            # order the two writes so that the old duty never drives in the new direction:
            # from a disabled bridge set the direction first, otherwise the duty first
            order = (direction, set_duty) if self._duty == 0.0 else (set_duty, direction)
            if self._writes(order, since):
                self.speed = speed

    def brake(self):
        """Short the motor (EN HIGH, IN1 = IN2 = HIGH): the fast stop. Does nothing once closed."""
        g = self.gpio
        with self._lock:
            if self._writes((lambda: g.output([self.in1, self.in2], g.HIGH),
                             lambda: self._set_duty(100.0))):
                self.speed = 0.0

    @property
    def stops(self):
        """How many times the safe state has been written (a counter that only grows)."""
        return self._stops

    def _writes(self, writes, since=None):
        """Do ``writes`` in order under the lock; False if closed or a stop overlapped (then undone)."""
        stops = self._stops if since is None else since
        if self._closed or self._stops != stops:
            return False
        for write in writes:
            try:
                write()
            finally:
                # a stop came in during (or just before) this write: it must win
                overtaken = self._stops != stops or self._closed
                if overtaken:
                    self._write_safe()
            if overtaken:
                return False
        return True

    def _set_duty(self, duty):
        self.pwm.ChangeDutyCycle(duty)
        self._duty = duty

    def stop(self):
        """The safe state now: EN duty 0, IN1 = IN2 = LOW (the motor coasts to a stop). Lock-free.

        Safe to call from any thread, from a signal handler, and while another thread is stuck
        inside :meth:`drive`; see the module docstring for why that is safe. Does nothing once the
        bridge is closed (:meth:`close` already left it safe). Every write is tried; the first
        error is re-raised after the last.
        """
        if not self._closed:
            self._write_safe()

    def _write_safe(self):
        self._bump()
        try:
            run_all([self._duty_zero, lambda: self.gpio.output(self.in1, self.gpio.LOW),
                     lambda: self.gpio.output(self.in2, self.gpio.LOW)])
        finally:
            self._bump()           # a drive that began during our writes sees this one

    def _bump(self):
        with self._stops_lock:
            self._stops += 1

    def _duty_zero(self):
        self.speed = 0.0
        try:
            self._set_duty(0.0)
        except BaseException:      # noqa: B036 - still make EN LOW, then report the failure
            self._duty = 0.0
            run_all([self.pwm.stop, lambda: self.gpio.output(self.en, self.gpio.LOW)])
            raise

    def close(self):
        """Stop the motor, then stop the PWM; later drive/brake/stop calls do nothing. Lock-free.

        Both steps run even if the first raises (the first error is re-raised). Does not call
        GPIO.cleanup().
        """
        if self._closed:
            return
        self._closed = True            # first: a drive now starting does nothing, one under way undoes itself
        run_all([self._write_safe, self.pwm.stop])


class L298N:
    """An L298N with bridge A (``ena``, ``in1``, ``in2``) and optional bridge B (``enb``, ``in3``, ``in4``).

    On the car, A is the left motor and B the right one: ``drive(left, right)``. ``gpio`` is the
    RPi.GPIO module (real or simulated); its numbering mode must already be set.
    """

    def __init__(self, gpio, ena, in1, in2, enb=None, in3=None, in4=None, frequency_hz=PWM_HZ):
        self.gpio = gpio
        pins = [ch for ch in (in1, in2, ena, in3, in4, enb) if ch is not None]
        gpio.setup(pins, gpio.OUT, initial=gpio.LOW)     # the whole module disabled before any PWM
        self.a = HBridge(gpio, ena, in1, in2, frequency_hz)
        self.b = None if enb is None else HBridge(gpio, enb, in3, in4, frequency_hz)
        self.bridges = [b for b in (self.a, self.b) if b is not None]

    def drive(self, left, right=None):
        """Set bridge A to ``left`` and bridge B to ``right`` (defaults to ``left``), each in -1..1.

        A stop of either bridge from the moment this call starts wins over it on that bridge.
        """
        since = [b.stops for b in self.bridges]
        self.a.drive(left, since=since[0])
        if self.b is not None:
            self.b.drive(left if right is None else right, since=since[1])

    def brake(self):
        """Brake every bridge (EN HIGH, IN1 = IN2 = HIGH): the fast stop. Closed bridges are left alone."""
        for b in self.bridges:
            b.brake()

    def stop(self):
        """Put every bridge in the safe state: EN duty 0, IN1 = IN2 = LOW (the motors coast). Lock-free.

        Each bridge is stopped even if another one's ``stop()`` raised; the first error is
        re-raised after all of them.
        """
        run_all([b.stop for b in self.bridges])

    def close(self):
        """Stop every motor, then its PWM; later drive/brake/stop calls do nothing. Safe to call twice.

        Each bridge is closed even if another one's ``close()`` raised (the first error is
        re-raised). ``drive`` still raises ValueError for a speed outside [-1, 1]. Does not call
        GPIO.cleanup().
        """
        run_all([b.close for b in self.bridges])
