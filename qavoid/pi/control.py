"""The paper's stop-go controller, made fail-safe: a hysteresis gate, a watchdog, a guarded loop.

* :class:`SafetyGate` is the state machine. States: ``GO``, ``STOP`` (obstacle) and ``FAULT``
  (no valid reading). One reading under ``stop_m`` (20 cm, the paper's threshold) stops; going
  again needs ``clear_needed`` (3) consecutive readings over ``go_m`` (25 cm). A faulty reading
  (no echo, stuck ECHO, a missing or NaN distance) or one under 2 cm means FAULT/STOP at once,
  never "clear"; the ~38 ms "nothing in range" pulse counts as far away.
* :class:`Watchdog` stops the motors from a timer if the control loop has not called
  ``beat()`` for ``timeout_s`` (250 ms).
* :class:`ControlLoop` runs ``step()`` until a time or step budget or a stop signal, and on
  every way out stops the motors first (see its docstring for the guarantee).
* :class:`StopGo` is the paper's car: forward at ``cruise`` when the gate says GO, brake
  otherwise.
"""
import signal
import threading
from dataclasses import dataclass

from .failsafe import LateSignals, StopSignals, Terminated, run_all, signal_name, signals_masked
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


@dataclass
class RunSummary:
    """What a run did.

    ``reason`` is "seconds", "steps", "interrupted" (Ctrl-C / SIGINT) or the stop signal's name
    in lower case ("sigterm", "sighup", "sigquit", "sigabrt", "sigusr1", "sigusr2").
    ``signals`` names every stop signal received during the run, in order (a second Ctrl-C
    during the shutdown is recorded here, not raised); a repeat that comes within two seconds after
    ``run()`` returned is appended too (see :class:`~qavoid.pi.failsafe.LateSignals`), so the
    tuple may grow after the summary is made.
    """
    reason: str
    steps: int
    seconds: float
    watchdog_trips: int
    signals: tuple = ()

    @property
    def exit_status(self):
        """A process exit status for this ending: 0 for a budget, Ctrl-C or SIGTERM (the ways a user
        or systemd ask a car to stop), 128 + the signal's number for another stop signal (the
        shell's convention for "ended by signal N")."""
        if self.reason in ("seconds", "steps", "interrupted", "sigterm"):
            return 0
        return 128 + getattr(signal, self.reason.upper())


class ControlLoop:
    """Base for the car programs: a guarded loop around ``step()`` with the fail-safe shutdown.

    A subclass defines ``step()``, one sense-decide-act cycle.

    ``gpio`` is the RPi.GPIO module, ``motors`` an :class:`~qavoid.pi.l298n.L298N`.
    ``watchdog_s=None`` disables the watchdog. ``log`` (a callable taking a str) gets one line per
    state change. ``shutdown_log`` lists the shutdown steps in the order they ran ("motors
    stopped", "pwm stopped", "gpio cleanup"; a step that raised as "<step> FAILED <error>").

    **The stop guarantee** (docs chapter 06, "The stop guarantee"):

    * On every way out of :meth:`run` (the budget, an exception in ``step()``, Ctrl-C, SIGTERM,
      SIGHUP, SIGQUIT, SIGABRT, SIGUSR1, SIGUSR2) the motors are stopped before anything else. A
      stop signal stops them in its handler, before the loop even unwinds; the shutdown stops them
      again as its first step.
    * The first stop signal raises :class:`~qavoid.pi.failsafe.Terminated` once; any later one,
      and any that arrives during the shutdown, is only recorded in ``RunSummary.signals``: it
      can never interrupt the shutdown.
    * :meth:`shutdown` runs its steps with the stop signals masked, each even if an earlier one
      raised, ``GPIO.cleanup()`` last; it is idempotent and re-entrant.
    * A run ended by a stop signal stays ended cleanly: for two seconds after :meth:`run`
      returns, a repeated stop signal whose handler is Python's default is only recorded in the
      summary's ``signals`` (it would otherwise kill the process and change its exit status);
      after that the default applies again. A budget run restores the handlers exactly.
    * An exception in one bridge or one pin write does not keep the others from stopping.
    * The watchdog's stop takes no lock, so a GPIO call hung inside ``motors.drive`` (holding
      the bridge's lock) does not delay it; the hung drive undoes itself when it returns.

    Outside software's reach: a GPIO call that hangs *holding the GIL* stops every Python
    thread, the watchdog's too, and SIGKILL or a power cut leaves the pins latched. Fit the
    hardware fail-safes of chapter 06 as well.
    """

    def __init__(self, gpio, motors, *, watchdog_s=0.25, clock=None, log=None, cleanup=True):
        self.gpio, self.motors = gpio, motors
        self.clock = clock_for(gpio) if clock is None else clock
        self.log = log or (lambda line: None)
        self.cleanup = cleanup
        self.watchdog = None if watchdog_s is None else Watchdog(self.clock, watchdog_s, self._on_trip)
        self.notifier = Notifier(clock=self.clock)
        self.shutdown_log = []
        self.signals = []               # names of the stop signals received during run()
        self._trip_pending = threading.Event()
        self._interrupted = False       # a stop signal has raised Terminated in this run
        self._stopping = False          # a shutdown has begun: signals are only recorded
        self._shutdown_lock = threading.Lock()   # taken once, by the one shutdown that runs
        self.late_signals = None        # the LateSignals after a run a signal ended
        self._shut_down = False

    def _on_trip(self):
        try:
            self.motors.stop()          # from the timer thread, lock-free: motors off first, think later
        except Exception as exc:        # the timer thread must live on; the loop will see the trip
            self.log(f"watchdog: stopping the motors raised {exc!r}")
        finally:
            self._trip_pending.set()
        self.log(f"watchdog: control loop silent for > {self.watchdog.timeout_s * 1000:.0f} ms, motors stopped")

    def _on_signal(self, signum, frame):
        """Handler of every stop signal during :meth:`run`: motors off at once, then raise once."""
        self.signals.append(signal_name(signum))
        if self._stopping or self._interrupted:
            return                      # the shutdown is under way, or the loop is unwinding to it
        self._interrupted = True
        try:
            self.motors.stop()
        except Exception as exc:        # still raise: the shutdown tries again, step by step
            self.log(f"{signal_name(signum)}: stopping the motors raised {exc!r}")
        raise Terminated(signum)

    def run(self, seconds=None, steps=None):
        """Run until ``seconds`` of clock time or ``steps`` steps (None = forever) or a stop signal.

        Always ends with :meth:`shutdown`. Exceptions other than Ctrl-C and the stop signals are
        re-raised after it (so a service manager sees the failure). Stop signals are handled only
        when run in the main thread; the previous handlers are restored on return. Returns a
        :class:`RunSummary`.
        """
        handlers = StopSignals(self._on_signal)
        self.signals, self._interrupted = [], False
        t0 = self.clock.now()
        n, reason = 0, None
        try:
            handlers.__enter__()        # inside the try: a signal that lands half-way is handled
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
        except Terminated as stop:
            reason = "interrupted" if stop.signum == signal.SIGINT else signal_name(stop.signum).lower()
        except KeyboardInterrupt:
            reason = "interrupted"
        finally:
            # No call comes before this line in the finally, and CPython (3.11+) runs Python
            # signal handlers only at calls and backward jumps, so none can raise before it: from
            # here on a stop signal is only recorded and the shutdown below cannot be skipped.
            self._stopping = True
            try:
                self.shutdown()
            finally:
                handlers.__exit__(None, None, None)
        self.log(f"stopped ({reason}) after {n} steps")
        trips = len(self.watchdog.trips) if self.watchdog is not None else 0
        summary = RunSummary(reason, n, self.clock.now() - t0, trips, tuple(self.signals))
        if reason not in ("seconds", "steps"):
            self.late_signals = LateSignals(
                lambda name: setattr(summary, "signals", summary.signals + (name,))).install()
        return summary

    def shutdown(self):
        """Motors stopped FIRST, then the watchdog cancelled, the PWM stopped, STOPPING=1, GPIO.cleanup().

        Every step runs even if an earlier one raised (the first error is re-raised at the end),
        with the stop signals masked in this thread. Idempotent: a second call returns at once.
        Re-entrant: a call while a shutdown is under way (from a signal handler or another
        thread) stops the motors, lock-free, and returns, leaving the rest to the first call.
        ``GPIO.cleanup()`` is tried twice if it raises (a cleanup stopped half-way resets the
        rest the second time); it is skipped only when the loop was made with ``cleanup=False``.
        """
        self._stopping = True
        with signals_masked():
            if not self._shutdown_lock.acquire(blocking=False):
                if not self._shut_down:
                    self.motors.stop()
                return
            try:
                run_all([self._logged("motors stopped", self.motors.stop),
                         self._cancel_watchdog,
                         self._logged("pwm stopped", self.motors.close),
                         lambda: self.notifier.send("STOPPING=1"),
                         self._logged("gpio cleanup", self._cleanup)])
            finally:
                self._shut_down = True      # the lock stays taken: later calls return at once

    def _logged(self, name, step):
        def logged():
            try:
                step()
            except BaseException as exc:    # noqa: B036 - recorded, then re-raised by run_all
                self.shutdown_log.append(f"{name} FAILED {exc!r}")
                raise
            self.shutdown_log.append(name)
        return logged

    def _cancel_watchdog(self):
        if self.watchdog is not None:
            self.watchdog.cancel()

    def _cleanup(self):
        if not self.cleanup:
            return
        try:
            self.gpio.cleanup()
        except BaseException:               # noqa: B036 - once more, then report the first error
            self.gpio.cleanup()
            raise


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
