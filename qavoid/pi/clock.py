"""Clocks for the Pi code: real time by default, an optional virtual clock for fast, exact tests.

Every piece of qavoid.pi that needs time (the simulated board, the drivers, the watchdog) asks a
clock object, never the ``time`` module directly, so one switch makes a whole run virtual:

* :class:`RealClock` reads ``time.perf_counter`` and sleeps with ``time.sleep``. Periodic jobs run
  on a daemon thread.
* :class:`VirtualClock` holds its own time, in seconds. ``sleep(dt)`` moves it forward by exactly
  ``dt`` and returns at once; every ``now()`` moves it forward by ``tick_s`` (5 us by default,
  about what a GPIO read or a clock read costs in Python on a Pi 3), so a busy-wait loop such as
  ``while GPIO.input(ECHO) == 0: pass`` still ends, and measures to about 0.2 cm. Periodic jobs
  (``every``) run on the thread that advances the clock, at their exact virtual times. The
  virtual clock is meant for single-threaded programs plus its own periodic jobs.

The original ``time`` functions are captured here at import, so patching ``time.sleep`` etc.
(which :func:`qavoid.pi.sim.install` does in virtual-clock mode) never affects these clocks.
"""
import math
import threading
import time

_perf_counter = time.perf_counter
_sleep = time.sleep
_time = time.time


class RealClock:
    """Wall-clock time: ``now()`` is ``time.perf_counter()`` in seconds."""

    virtual = False

    def now(self):
        """Seconds from ``time.perf_counter()`` (monotonic, arbitrary origin)."""
        return _perf_counter()

    def sleep(self, dt_s):
        """Block for ``dt_s`` seconds with ``time.sleep``; return at once if ``dt_s <= 0``."""
        if dt_s > 0:
            _sleep(dt_s)

    def sleep_until(self, t_s):
        """Block until ``now()`` reaches ``t_s`` seconds; return at once if that time has passed."""
        self.sleep(t_s - self.now())

    def every(self, period_s, fn):
        """Call ``fn(now)`` every ``period_s`` seconds on a daemon thread; returns a handle with ``cancel()``."""
        return _ThreadTimer(self, period_s, fn)


class _ThreadTimer:
    def __init__(self, clock, period_s, fn):
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(clock, period_s, fn),
                                        name="qavoid-timer", daemon=True)
        self._thread.start()

    def _run(self, clock, period_s, fn):
        while not self._stop.wait(period_s):
            fn(clock.now())

    def cancel(self, join_timeout_s=1.0):
        """Stop the timer; wait up to ``join_timeout_s`` for a call in progress to return.

        Bounded, so that a shutdown never hangs on a timer job stuck in a hung GPIO call.
        """
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(join_timeout_s)


class VirtualClock:
    """Simulated time in seconds, starting at ``start_s``; advances only when asked.

    ``tick_s`` is the time every ``now()`` call costs, standing in for the few microseconds a real
    GPIO call or clock read takes. ``epoch_s`` is what ``time.time()`` reports at virtual time 0.
    """

    virtual = True

    def __init__(self, start_s=0.0, tick_s=5e-6, epoch_s=None):
        if tick_s < 0:
            raise ValueError(f"tick_s must be >= 0, got {tick_s!r}")
        self._t = float(start_s)
        self.tick_s = float(tick_s)
        self.epoch_s = _time() if epoch_s is None else float(epoch_s)
        self._timers = []          # _VirtualTimer objects
        self._next_due = math.inf  # earliest next_s of a live timer (cancelled ones may linger)
        self._listeners = []       # fn(now) after every advance
        self._lock = threading.RLock()
        self._firing = False

    def now(self):
        """Spend one ``tick_s`` and return the new time in seconds (float).

        Periodic jobs that fall due run first, and the advance listeners are called.
        """
        with self._lock:
            self._advance_to(self._t + self.tick_s)
            return self._t

    def peek(self):
        """The current time without spending a tick."""
        return self._t

    def sleep(self, dt_s):
        """Move time forward by exactly ``dt_s`` seconds (negative counts as 0) and return at once.

        Periodic jobs that fall due on the way run at their exact times. ``advance`` is the same
        method.
        """
        with self._lock:
            self._advance_to(self._t + max(float(dt_s), 0.0))

    def sleep_until(self, t_s):
        """Move time forward to ``t_s`` seconds (it stays put if ``t_s`` has passed) and return at once."""
        with self._lock:
            self._advance_to(max(float(t_s), self._t))

    advance = sleep

    def every(self, period_s, fn):
        """Call ``fn(now)`` every ``period_s`` of virtual time, on the advancing thread."""
        if period_s <= 0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        timer = _VirtualTimer(self._t + period_s, period_s, fn)
        with self._lock:
            self._timers.append(timer)
            self._next_due = min(self._next_due, timer.next_s)
        return timer

    def on_advance(self, fn):
        """Call ``fn(now)`` after every advance (the simulated board uses it to deliver edge events)."""
        self._listeners.append(fn)

    def _advance_to(self, target):
        if target < self._next_due or self._firing:     # the common case: no job due
            self._t = max(self._t, target)
            for fn in self._listeners:
                fn(self._t)
            return
        # fire periodic jobs at their exact times on the way to target
        while True:
            due = [tm for tm in self._timers if tm.alive and tm.next_s <= target]
            if not due or self._firing:
                break
            tm = min(due, key=lambda x: x.next_s)
            self._t = max(self._t, tm.next_s)
            tm.next_s += tm.period_s
            self._firing = True
            try:
                tm.fn(self._t)
            finally:
                self._firing = False
        self._timers = [tm for tm in self._timers if tm.alive]
        self._next_due = min((tm.next_s for tm in self._timers), default=math.inf)
        self._t = max(self._t, target)
        for fn in self._listeners:
            fn(self._t)


class _VirtualTimer:
    def __init__(self, next_s, period_s, fn):
        self.next_s, self.period_s, self.fn, self.alive = next_s, period_s, fn, True

    def cancel(self):
        self.alive = False


REAL = RealClock()
