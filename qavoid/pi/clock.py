"""Clocks for the Pi code: real time by default, an optional virtual clock for fast, exact tests.

Every piece of qavoid.pi that needs time (the simulated board, the drivers, the watchdog) asks a
clock object, never the ``time`` module directly, so one switch makes a whole run virtual:

* :class:`RealClock` reads ``time.perf_counter`` and sleeps with ``time.sleep``. Periodic jobs run
  on a daemon thread.
* :class:`VirtualClock` holds its own time, in seconds. ``sleep(dt)`` moves it forward by exactly
  ``dt`` and returns at once when nothing else runs; every ``now()`` moves it forward by
  ``tick_s`` (5 us by default, about what a GPIO read or a clock read costs in Python on a Pi 3),
  so a busy-wait loop such as ``while GPIO.input(ECHO) == 0: pass`` still ends, and measures to
  about 0.2 cm. With several threads it is a discrete-event scheduler: time moves only when every
  participant thread waits, to the earliest deadline (see the class). Periodic jobs (``every``)
  run on the thread that advances the clock, at their exact virtual times.

Both clocks offer ``now``, ``peek``, ``sleep``, ``sleep_until``, ``wait(cond, timeout)``,
``spawn(target, name)`` and ``every``, so code written against one runs on the other.

The original ``time`` functions are captured here at import, so patching ``time.sleep`` etc.
(which :func:`qavoid.pi.sim.install` does in virtual-clock mode) never affects these clocks.
"""
import heapq
import itertools
import math
import threading
import time
from _thread import allocate_lock as _allocate_lock

_perf_counter = time.perf_counter
_sleep = time.sleep
_time = time.time
# the host's own clock, taken before the simulator's virtual clock can stand in for time's
# functions: what the simulator itself uses to watch real time go by
real_perf_counter, real_sleep = _perf_counter, _sleep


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

    def peek(self):
        """The same as :meth:`now` (reading real time costs nothing extra)."""
        return _perf_counter()

    def wait(self, cond, timeout=None):
        """``cond.wait(timeout)``: block on a held ``threading.Condition`` for up to ``timeout`` seconds."""
        return cond.wait(timeout)

    def spawn(self, target, name):
        """Start a daemon thread running ``target()``; returns the thread."""
        thread = threading.Thread(target=target, name=name, daemon=True)
        thread.start()
        return thread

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
    """Simulated time in seconds, starting at ``start_s``; it moves only when every thread waits.

    ``tick_s`` is the time every ``now()`` call costs, standing in for the few microseconds a real
    GPIO call or clock read takes. ``epoch_s`` is what ``time.time()`` reports at virtual time 0.

    **Threads.** The clock is a small discrete-event scheduler over real threads. It knows a set
    of *participant* threads: the one that created it, threads started with :meth:`spawn`, and
    (while :func:`qavoid.pi.sim.install` has patched ``threading``) every ``threading.Thread`` the
    script starts, ``threading.Timer`` included. A participant is *running* unless it is blocked
    in :meth:`sleep` or :meth:`wait`. Time stands still while any participant runs; when none
    does, it jumps to the earliest deadline and wakes that thread. So a callback, a Timer and the
    main loop all see consistent virtual times, and a notify (``Condition.notify``, an edge, a
    thread ending) hands the "running" token over before the woken thread is released, so the
    clock can never run ahead of it. A thread that is not a participant may still sleep; it takes
    part for the duration of the call only.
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
        self._threads = {threading.get_ident(): True}   # participant ident -> running?
        self._starting = 0         # threads started but not yet running their target (count as running)
        self._sleepers = []        # heap of (deadline_s, seq, _Waiter)
        self._seq = itertools.count()

    def now(self):
        """Spend one ``tick_s`` and return the new time in seconds (float).

        Periodic jobs that fall due run first, threads whose deadline passed are woken, and the
        advance listeners are called.
        """
        with self._lock:
            self._advance_to(self._t + self.tick_s)
            return self._t

    def peek(self):
        """The current time without spending a tick."""
        return self._t

    def sleep(self, dt_s):
        """Wait ``dt_s`` seconds of virtual time (negative counts as 0).

        Alone, the call returns at once with the time moved forward by exactly ``dt_s``; with
        other participant threads it returns when the scheduler reaches that time (they run
        first if their deadlines come earlier). Periodic jobs that fall due on the way run at
        their exact times. ``advance`` is the same method.
        """
        with self._lock:
            deadline = self._t + max(float(dt_s), 0.0)
        self._block(_Waiter(self), deadline)

    def sleep_until(self, t_s):
        """Wait until virtual time ``t_s`` (seconds); returns at once if it has passed."""
        self._block(_Waiter(self), max(float(t_s), self._t))

    advance = sleep

    def wait(self, cond, timeout=None):
        """``cond.wait(timeout)`` (a ``threading.Condition`` the caller holds) in virtual time.

        Returns False on timeout, True when notified, like ``Condition.wait``.
        """
        if not cond._is_owned():
            raise RuntimeError("cannot wait on un-acquired lock")
        w = _Waiter(self)
        cond._waiters.append(w)         # Condition.notify calls w.release()
        saved = cond._release_save()
        got = False
        try:
            with self._lock:
                deadline = math.inf if timeout is None else self._t + max(float(timeout), 0.0)
            got = self._block(w, deadline)
        finally:
            cond._acquire_restore(saved)
            if not got:
                try:
                    cond._waiters.remove(w)
                except ValueError:
                    pass
        return got

    def spawn(self, target, name):
        """Start a daemon thread running ``target()`` as a participant (see the class docstring)."""
        thread = threading.Thread(target=target, name=name, daemon=True)
        self.run_as_participant(thread)
        thread.start()
        return thread

    def run_as_participant(self, thread):
        """Make ``thread`` (not started yet) a participant from the moment ``start()`` is called.

        Sets ``thread._qavoid_finished`` to True (under the clock's lock) when its run ends.
        """
        if hasattr(thread, "_qavoid_finished"):
            return
        run = thread.run

        def participant_run():
            with self._lock:
                self._starting -= 1
                self._threads[threading.get_ident()] = True
            try:
                run()
            finally:
                self.detach(thread)

        with self._lock:
            self._starting += 1
        thread._qavoid_finished = False
        thread.run = participant_run

    def detach(self, thread=None):
        """The calling thread stops being a participant (``thread``'s end is recorded for :meth:`join`)."""
        with self._lock:
            self._threads.pop(threading.get_ident(), None)
            if thread is not None:
                thread._qavoid_finished = True
                for w in list(getattr(thread, "_qavoid_joiners", ())):
                    self._wake(w, False)
            self._run_if_idle()

    def join(self, thread, timeout=None):
        """``thread.join(timeout)`` in virtual time, for a thread made a participant; returns None."""
        if getattr(thread, "_qavoid_finished", None) is None:
            raise ValueError(f"thread {thread.name!r} is not a participant of this clock")
        with self._lock:
            deadline = math.inf if timeout is None else self._t + max(float(timeout), 0.0)
            if not thread._qavoid_finished:
                w = _Waiter(self)
                thread.__dict__.setdefault("_qavoid_joiners", []).append(w)
        if not thread._qavoid_finished:
            self._block(w, deadline)
            thread._qavoid_joiners.remove(w)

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

    # -- the scheduler ------------------------------------------------------------------------
    def _block(self, w, deadline):
        """Block the calling thread until ``w`` is woken (True) or ``deadline`` passes (False)."""
        me = threading.get_ident()
        self._lock.acquire()
        temporary = me not in self._threads
        try:
            if not w.done:
                self._threads[me] = False
                if deadline < math.inf:
                    heapq.heappush(self._sleepers, (deadline, next(self._seq), w))
                self._run_if_idle()
            saved = self._lock._release_save()     # let go of every level the caller holds
            try:
                if me == threading.main_thread().ident:
                    # wake every 50 ms of real time: a signal the kernel handed to another thread
                    # does not interrupt this wait, and Python runs its handler only in the main
                    # thread, between bytecodes; so look for one now and then (Ctrl-C raises here)
                    while not w.lock.acquire(timeout=0.05):
                        pass
                else:
                    w.lock.acquire()
            except BaseException:                  # Ctrl-C while blocked
                self._lock._acquire_restore(saved)
                w.done = True
                self._threads[me] = True
                raise
            self._lock._acquire_restore(saved)
            if temporary:
                self._threads.pop(me, None)
            return not w.timed_out
        finally:
            self._lock.release()

    def _wake(self, w, timed_out):
        if w.done:
            return
        w.done, w.timed_out = True, timed_out
        if w.ident in self._threads:
            self._threads[w.ident] = True
        w.lock.release()

    def _idle(self):
        return self._starting == 0 and not any(self._threads.values())

    def _run_if_idle(self):
        while self._idle() and self._sleepers:
            deadline, _, w = heapq.heappop(self._sleepers)
            if not w.done:
                self._advance_to(deadline)
                self._wake(w, True)

    def _advance_to(self, target):
        if target >= self._next_due and not self._firing:
            self._fire_jobs(target)
        self._t = max(self._t, target)
        while self._sleepers and self._sleepers[0][0] <= self._t:
            self._wake(heapq.heappop(self._sleepers)[2], True)
        for fn in self._listeners:
            fn(self._t)

    def _fire_jobs(self, target):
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


class _Waiter:
    """One blocked thread: ``release()`` (what ``Condition.notify`` calls) wakes it."""

    __slots__ = ("clock", "ident", "lock", "done", "timed_out")

    def __init__(self, clock):
        self.clock, self.ident = clock, threading.get_ident()
        self.lock = _allocate_lock()
        self.lock.acquire()
        self.done = self.timed_out = False

    def release(self):
        with self.clock._lock:
            self.clock._wake(self, False)


class _VirtualTimer:
    def __init__(self, next_s, period_s, fn):
        self.next_s, self.period_s, self.fn, self.alive = next_s, period_s, fn, True

    def cancel(self):
        self.alive = False


REAL = RealClock()
