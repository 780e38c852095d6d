"""The paper's stop-go controller, made fail-safe: a hysteresis gate, a watchdog, a guarded loop.

* :class:`SafetyGate` is the state machine. States: ``GO``, ``STOP`` (obstacle) and ``FAULT``
  (no valid reading). One reading under ``stop_m`` (20 cm, the paper's threshold) stops; going
  again needs ``clear_needed`` (3) consecutive readings over ``go_m`` (25 cm). A faulty reading
  (no echo, stuck ECHO) or one under 2 cm means FAULT/STOP at once, never "clear"; the ~38 ms
  "nothing in range" pulse counts as far away.
* :class:`Watchdog` stops the motors from a timer if the control loop has not called
  ``beat()`` for ``timeout_s`` (250 ms).
* :class:`ControlLoop` runs ``step()`` until a time or step budget, Ctrl-C or SIGTERM, and on
  every way out: motors stopped first, then the PWM stopped, then ``GPIO.cleanup()``.
* :class:`StopGo` is the paper's car: forward at ``cruise`` when the gate says GO, brake
  otherwise.
"""
import signal
import threading
from dataclasses import dataclass

from .hcsr04 import clock_for
from .systemd import Notifier

GO, STOP, FAULT = "GO", "STOP", "FAULT"


class SafetyGate:
    """Stop-go state machine with hysteresis; feed it :class:`~qavoid.pi.hcsr04.Reading` objects.

    Asymmetric on purpose: one reading under ``stop_m`` stops (no filter delay on the dangerous
    side; a noise spike only costs a short stop), while going again needs ``clear_needed``
    consecutive readings over ``go_m``, which rejects outliers at least as well as a median of
    that many readings would.
    """

    def __init__(self, stop_m=0.20, go_m=0.25, clear_needed=3):
        if not 0 < stop_m <= go_m:
            raise ValueError(f"need 0 < stop_m <= go_m, got stop_m={stop_m!r}, go_m={go_m!r}")
        if clear_needed < 1:
            raise ValueError(f"clear_needed must be >= 1, got {clear_needed!r}")
        self.stop_m, self.go_m, self.clear_needed = stop_m, go_m, clear_needed
        self.state = STOP               # start stopped: the car must first see a clear road
        self.clear = 0

    def update(self, reading):
        """Take one reading; return the new state (GO, STOP or FAULT)."""
        if reading.fault:
            self.state, self.clear = FAULT, 0
        elif reading.status == "too_close" or reading.distance_m < self.stop_m:
            self.state, self.clear = STOP, 0
        elif self.state != GO:
            self.clear = self.clear + 1 if reading.distance_m > self.go_m else 0
            if self.clear >= self.clear_needed:
                self.state = GO
        return self.state

    def force_stop(self):
        """Back to STOP, needing a fresh run of clear readings (used after a watchdog trip)."""
        self.state, self.clear = STOP, 0


class Watchdog:
    """Calls ``on_trip()`` once if ``beat()`` was not called within ``timeout_s`` (checked every ``period_s``)."""

    def __init__(self, clock, timeout_s, on_trip, period_s=None):
        self.clock, self.timeout_s, self.on_trip = clock, timeout_s, on_trip
        self.period_s = timeout_s / 5 if period_s is None else period_s
        self.trips = []             # times of trips
        self._last = None
        self._timer = None
        self.tripped = False

    def start(self):
        """Count the time from now and run :meth:`check` every ``period_s`` seconds on ``clock``."""
        self._last = self.clock.now()
        self._timer = self.clock.every(self.period_s, self.check)

    def beat(self):
        """Report that the loop is alive: restart the timeout from now and re-arm the watchdog after a trip."""
        self._last = self.clock.now()
        self.tripped = False

    def check(self, now):
        """Trip if more than ``timeout_s`` passed between the last beat and ``now`` (clock seconds).

        A trip sets ``tripped``, appends ``now`` to ``trips`` and calls ``on_trip()``; it happens
        at most once until the next :meth:`beat`, and never before the first :meth:`start` or
        :meth:`beat`. Returns None.
        """
        if self._last is not None and not self.tripped and now - self._last > self.timeout_s:
            self.tripped = True
            self.trips.append(now)
            self.on_trip()

    def cancel(self):
        """Stop the periodic checks (a no-op if not started or already cancelled)."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM, so that it takes the same way out as Ctrl-C."""


def _raise_terminated(signum, frame):
    raise Terminated(f"signal {signum}")


@dataclass
class RunSummary:
    """What a run did: ``reason`` is "seconds", "steps", "interrupted" or "sigterm"."""
    reason: str
    steps: int
    seconds: float
    watchdog_trips: int


class ControlLoop:
    """Base for the car programs: a guarded loop around ``step()`` with the fail-safe shutdown.

    A subclass defines ``step()``, one sense-decide-act cycle.

    ``gpio`` is the RPi.GPIO module, ``motors`` an :class:`~qavoid.pi.l298n.L298N`.
    ``watchdog_s=None`` disables the watchdog. ``log`` (a callable taking a str) gets one line per
    state change. ``shutdown_log`` lists the shutdown steps in the order they ran.
    """

    def __init__(self, gpio, motors, *, watchdog_s=0.25, clock=None, log=None, cleanup=True):
        self.gpio, self.motors = gpio, motors
        self.clock = clock_for(gpio) if clock is None else clock
        self.log = log or (lambda line: None)
        self.cleanup = cleanup
        self.watchdog = None if watchdog_s is None else Watchdog(self.clock, watchdog_s, self._on_trip)
        self.notifier = Notifier(clock=self.clock)
        self.shutdown_log = []
        self._trip_pending = threading.Event()
        self._closed = False

    def _on_trip(self):
        self.motors.stop()              # from the timer thread: motors off first, think later
        self._trip_pending.set()
        self.log(f"watchdog: control loop silent for > {self.watchdog.timeout_s * 1000:.0f} ms, motors stopped")

    def run(self, seconds=None, steps=None):
        """Run until ``seconds`` of clock time or ``steps`` steps (None = forever), Ctrl-C or SIGTERM.

        Always ends with :meth:`shutdown`. Exceptions other than Ctrl-C/SIGTERM are re-raised after
        it (so a service manager sees the failure). Returns a :class:`RunSummary`.
        """
        in_main = threading.current_thread() is threading.main_thread()
        old_term = signal.signal(signal.SIGTERM, _raise_terminated) if in_main else None
        t0 = self.clock.now()
        n, reason = 0, None
        try:
            if self.watchdog is not None:
                self.watchdog.start()
            self.notifier.send("READY=1")
            while reason is None:
                if seconds is not None and self.clock.now() - t0 >= seconds:
                    reason = "seconds"
                elif steps is not None and n >= steps:
                    reason = "steps"
                else:
                    self.step()
                    n += 1
                    if self.watchdog is not None:
                        self.watchdog.beat()
                    self.notifier.watchdog()
        except Terminated:
            reason = "sigterm"
        except KeyboardInterrupt:
            reason = "interrupted"
        finally:
            self.shutdown()
            if in_main:
                signal.signal(signal.SIGTERM, old_term)
        self.log(f"stopped ({reason}) after {n} steps")
        trips = len(self.watchdog.trips) if self.watchdog is not None else 0
        return RunSummary(reason, n, self.clock.now() - t0, trips)

    def shutdown(self):
        """Motors stopped FIRST, then PWM stopped, then GPIO.cleanup(); safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self.watchdog is not None:
            self.watchdog.cancel()
        self.motors.stop()
        self.shutdown_log.append("motors stopped")
        self.motors.close()
        self.shutdown_log.append("pwm stopped")
        self.notifier.send("STOPPING=1")
        if self.cleanup:
            self.gpio.cleanup()
            self.shutdown_log.append("gpio cleanup")


class StopGo(ControlLoop):
    """The paper's stop-go car: drive forward at ``cruise`` (0..1) while the way is clear.

    ``sensor`` is an :class:`~qavoid.pi.hcsr04.HCSR04`; ``gate`` a :class:`SafetyGate`
    (default 20 cm stop, 25 cm go, 3 clear readings). When it is not GO the car brakes (EN
    HIGH, IN1 = IN2 = HIGH), or keeps the bridge disabled if it has not moved yet. ``history`` holds ``(t_s, reading,
    state)`` per step.
    """

    def __init__(self, gpio, sensor, motors, *, cruise=0.6, gate=None, **loop_options):
        super().__init__(gpio, motors, **loop_options)
        if not 0.0 < cruise <= 1.0:
            raise ValueError(f"cruise must be in (0, 1], got {cruise!r}")
        self.sensor, self.cruise = sensor, cruise
        self.gate = SafetyGate() if gate is None else gate
        self.history = []
        self._has_driven = False

    def step(self):
        """One cycle: one ping, update the gate, then drive forward at ``cruise`` on GO, else brake.

        A watchdog trip since the last step first forces the gate back to STOP. When the gate is
        not GO the motors brake, or stay disabled (``stop()``) if the car has not driven yet.
        Appends ``(t_s, reading, state)`` to ``history``, logs a line when the state changes, and
        returns the new state: ``"GO"``, ``"STOP"`` or ``"FAULT"``.
        """
        reading = self.sensor.read()
        if self._trip_pending.is_set():
            self._trip_pending.clear()
            self.gate.force_stop()
        before = self.gate.state
        state = self.gate.update(reading)
        if state == GO:
            self.motors.drive(self.cruise)
            self._has_driven = True
        elif self._has_driven:
            self.motors.brake()         # the truth table's fast stop
        else:
            self.motors.stop()          # never moved yet: keep the bridge disabled
        self.history.append((reading.t_s, reading, state))
        if state != before:
            d = ("none" if reading.distance_m is None else "over 4 m" if reading.status == "far"
                 else f"{reading.distance_m * 100:.1f} cm")
            self.log(f"{state:5s} reading={d} status={reading.status}")
        return state
