"""Virtual time for a whole script: what ``install`` patches under a VirtualClock, and what it refuses.

:func:`patch` points everything a script can wait on at the clock, and :func:`restore` undoes it:

* ``time.sleep``, ``time.time``, ``time.monotonic``, ``time.perf_counter`` (and their ``_ns``
  forms);
* ``threading.Condition.wait``, and so ``Event.wait``, ``Semaphore.acquire``, ``Barrier.wait``,
  ``queue.Queue.get/put`` and ``threading.Timer``, with or without a timeout;
* ``threading.Thread.start`` (every thread the script starts becomes a participant of the
  clock's scheduler) and ``Thread.join`` (its timeout is virtual);
* ``signal.pause`` (gpiozero's recipes end with it): the thread waits without holding virtual
  time back until a signal handler raises (Ctrl-C: KeyboardInterrupt); unlike the real one, a
  handler that returns does not end the wait;
* the clocks ``threading`` and ``queue`` captured at import (their timeouts are computed on them).

Edge callbacks and ``wait_for_edge`` timeouts run on the board's clock already. What cannot be
pointed at the clock is refused before the script starts by :func:`check_script`: asyncio's and
selectors' event loops, ``select``, ``multiprocessing`` (other processes have their own clock),
``sched`` (it captured ``time.monotonic`` at import), ``signal.alarm``/``setitimer``/
``sigtimedwait`` (kernel timers), ``time.clock_gettime`` and ``datetime``'s ``now``/``today``/
``utcnow`` (real time, which would give wrong durations). A plain ``Lock.acquire(timeout=...)``
is not virtualised either (it waits in real time). A busy loop that never reads a clock or a pin
would stop virtual time, since the clock moves only when every thread waits: :class:`StallMonitor`
(which the CLI starts) notices, warns once, and lets virtual time follow real time while it spins.
"""
import ast
import builtins
import sys
import threading
import time

_real_open = builtins.open      # the monitor reads /proc/self/task on the host, never the simulated files

_TIME_NAMES = ("sleep", "time", "perf_counter", "monotonic", "time_ns", "perf_counter_ns",
               "monotonic_ns")
REFUSED_MODULES = {"asyncio": "its event loop waits on the real clock",
                   "selectors": "its select() waits on the real clock",
                   "select": "select() waits on the real clock",
                   "multiprocessing": "other processes do not share the virtual clock",
                   "sched": "it captured time.monotonic at import",
                   "trio": "its event loop waits on the real clock",
                   "twisted": "its reactor waits on the real clock"}
REFUSED_ATTRS = {("signal", "alarm"), ("signal", "setitimer"),
                 ("signal", "sigtimedwait"), ("time", "clock_gettime"),
                 ("time", "clock_gettime_ns"), ("datetime", "now"), ("datetime", "today"),
                 ("datetime", "utcnow")}
_saved = None


def check_script(path):
    """Reasons (a list of str, empty if none) why ``path``'s waits cannot all run on a virtual clock.

    Reads the script's source (without running it) for imports of :data:`REFUSED_MODULES` and
    uses of the names in :data:`REFUSED_ATTRS` (as ``module.name`` or ``from module import name``).
    """
    with open(path, encoding="utf-8") as f:
        tree = ast.parse(f.read(), filename=path)
    reasons = []
    for node in ast.walk(tree):
        where = f"{path}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            mods = [node.module]
            for a in node.names:
                if (node.module.split(".")[-1], a.name) in REFUSED_ATTRS:
                    reasons.append(f"{where}: {node.module}.{a.name} reads or waits on the real clock")
        elif isinstance(node, ast.Attribute) and isinstance(node.value, (ast.Name, ast.Attribute)):
            base = node.value.id if isinstance(node.value, ast.Name) else node.value.attr
            if (base, node.attr) in REFUSED_ATTRS:
                reasons.append(f"{where}: {base}.{node.attr} reads or waits on the real clock")
            continue
        else:
            continue
        for m in mods:
            top = m.split(".")[0]
            if top in REFUSED_MODULES:
                reasons.append(f"{where}: imports {m}: {REFUSED_MODULES[top]}")
    return reasons


def patch(clock):
    """Point ``time``, ``threading`` and ``queue`` at ``clock`` (a VirtualClock) until :func:`restore`."""
    global _saved
    restore()
    cond_wait, start, join = threading.Condition.wait, threading.Thread.start, threading.Thread.join
    saved = {(time, n): getattr(time, n) for n in _TIME_NAMES}
    saved.update({(threading.Condition, "wait"): cond_wait, (threading.Thread, "start"): start,
                  (threading.Thread, "join"): join, (threading, "_time"): threading._time})
    queue = sys.modules.get("queue")
    if queue is not None:
        saved[(queue, "time")] = queue.time
    import signal
    if hasattr(signal, "pause"):
        saved[(signal, "pause")] = real_pause = signal.pause

        def virtual_pause():
            if threading.get_ident() not in clock._threads:
                return real_pause()
            cond = threading.Condition(threading.Lock())
            with cond:
                while True:               # only an exception (from a signal handler) ends it
                    clock.wait(cond, None)

        signal.pause = virtual_pause

    def virtual_wait(cond, timeout=None):
        if threading.get_ident() in clock._threads:
            return clock.wait(cond, timeout)
        return cond_wait(cond, timeout)

    def virtual_start(thread):
        clock.run_as_participant(thread)
        return start(thread)

    def virtual_join(thread, timeout=None):
        if getattr(thread, "_qavoid_finished", None) is not None and \
                threading.get_ident() in clock._threads:
            clock.join(thread, timeout)
            if not thread._qavoid_finished:
                return None
            timeout = None        # its run() has returned: the real end is moments away
        return join(thread, timeout)

    time.sleep = clock.sleep
    time.perf_counter = time.monotonic = threading._time = clock.now
    time.time = lambda: clock.epoch_s + clock.now()
    time.perf_counter_ns = time.monotonic_ns = lambda: int(clock.now() * 1e9)
    time.time_ns = lambda: int((clock.epoch_s + clock.now()) * 1e9)
    threading.Condition.wait = virtual_wait
    threading.Thread.start = virtual_start
    threading.Thread.join = virtual_join
    if queue is not None:
        queue.time = clock.now
    _saved = saved


def restore():
    """Undo :func:`patch` (a no-op if nothing is patched)."""
    global _saved
    if _saved is None:
        return
    for (owner, name), value in _saved.items():
        setattr(owner, name, value)
    _saved = None


class StallMonitor:
    """Keeps a virtual clock from freezing silently under a busy loop that calls nothing it sees.

    The clock moves only when every participant thread waits, or by a tick per clock or GPIO
    call. A loop such as ``while not done: pass`` (polling a flag a callback sets) makes neither
    happen, and virtual time would stand still for ever. A real-time daemon thread (not a
    participant) looks every ``period_s`` of real time: when the clock has not moved for
    ``after_s`` while a participant thread runs *the script's own code* (its innermost frame is
    outside qavoid and the standard library and site-packages) and uses the CPU, virtual time
    follows real time from then on, for as long as that lasts, and one warning on ``stream`` says
    where and what to do. ``stalls`` counts the stalls seen; ``credited_s`` the virtual seconds
    added.
    """

    def __init__(self, clock, after_s=0.2, period_s=0.02, stream=None):
        import os
        import sysconfig
        self.clock, self.after_s, self.period_s = clock, float(after_s), float(period_s)
        self.stream = sys.stderr if stream is None else stream
        self.stalls, self.credited_s, self.warned = 0, 0.0, False
        paths = sysconfig.get_paths()
        here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        self._library = tuple({os.path.abspath(paths[k]) + os.sep for k in
                               ("stdlib", "platstdlib", "purelib", "platlib") if k in paths}
                              | {here + os.sep})
        self._stop = threading.Event()
        self._thread = None

    def start(self):
        """Start watching (a daemon thread that is not a participant of the clock)."""
        from ..clock import real_perf_counter
        self._real = real_perf_counter
        self._thread = threading.Thread(target=self._run, name="qavoid-stall-monitor", daemon=True)
        # started with the original Thread.start, so that it never joins the virtual clock
        _saved_start = _saved[(threading.Thread, "start")] if _saved else threading.Thread.start
        _saved_start(self._thread)
        return self

    def stop(self):
        """Stop watching; waits for the thread to end."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(1.0)

    def _user_frame(self, ident):
        frame = sys._current_frames().get(ident)
        if frame is None:
            return None
        f = frame.f_code.co_filename
        if f.startswith("<") or f.startswith(self._library):
            return None
        return frame

    @staticmethod
    def _cpu_ticks(native_id):
        try:
            with _real_open(f"/proc/self/task/{native_id}/stat", "rb") as fh:
                fields = fh.read().rsplit(b")", 1)[1].split()
            return int(fields[11]) + int(fields[12])      # utime + stime, clock ticks
        except (OSError, IndexError, ValueError):
            return None

    def _busy(self, ident, since):
        """The frame of participant ``ident`` if it runs the script's own code on the CPU, else None.

        CPU use is read from ``/proc/self/task/N/stat`` over windows of at least 0.1 s (where
        that file does not exist, running user code counts as busy).
        """
        frame = self._user_frame(ident)
        if frame is None:
            return None
        native = {t.ident: t.native_id for t in threading.enumerate()}.get(ident)
        ticks = self._cpu_ticks(native) if native is not None else None
        if ticks is None:
            return frame
        now = self._real()
        base = since.get(ident)
        if base is None or base[2] is None and now - base[1] < 0.1:
            if base is None:
                since[ident] = (ticks, now, None)
            return None
        if now - base[1] >= 0.1:
            since[ident] = base = (ticks, now, ticks > base[0])
        return frame if base[2] else None

    def _run(self):
        clock = self.clock
        last_t, last_move = clock._t, self._real()
        ticks, spinner = {}, None
        while not self._stop.wait(self.period_s):
            now = self._real()
            if clock._t != last_t:
                last_t, last_move = clock._t, now
                continue
            if now - last_move < self.after_s:
                continue
            for ident in [i for i, r in list(clock._threads.items()) if r]:
                frame = self._busy(ident, ticks)
                if frame is not None:
                    spinner = ident
                    break
            if spinner is None:
                continue
            self.stalls += 1
            if not self.warned:
                self.warned = True
                where = f"{frame.f_code.co_filename}:{frame.f_lineno}"
                print(f"qavoid.pi.sim: virtual time has stood still for {now - last_move:.1f} s of "
                      f"real time while {where} runs without calling time, sleep or GPIO (a busy "
                      "loop polling a variable?). From now on virtual time follows real time while "
                      "that lasts. To keep the run on virtual time, add a short time.sleep(0.01) "
                      "to the loop (or wait on a threading.Event); or run without --virtual-clock.",
                      file=self.stream, flush=True)
            self._follow(spinner, ticks)
            spinner, last_t, last_move = None, clock._t, self._real()

    def _follow(self, spinner, ticks):
        """Virtual time follows real time while thread ``spinner`` spins (checked every 50 ms).

        Time moves one sleeper's deadline at a time, each woken thread running until it waits
        again before time moves on, so a thread that samples every 10 ms still samples every
        10 ms of virtual time, and the spinning thread has the real time to react in between.
        """
        from ..clock import real_sleep as _sleep
        clock = self.clock
        r0, v0 = self._real(), clock._t
        next_check = r0 + 0.05
        while not self._stop.is_set():
            now = self._real()
            if now >= next_check:
                next_check = now + 0.05
                if not clock._threads.get(spinner) or self._busy(spinner, ticks) is None:
                    return
            with clock._lock:
                target = v0 + (now - r0)
                if clock._sleepers and clock._sleepers[0][0] <= target:
                    target = max(clock._sleepers[0][0], clock._t)
                if target > clock._t:
                    self.credited_s += target - clock._t
                    clock._advance_to(target)
            give_up = self._real() + 0.01
            while self._real() < give_up and any(
                    r for i, r in list(clock._threads.items()) if i != spinner):
                _sleep(0.0002)
            _sleep(0.0005)
