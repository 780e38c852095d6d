"""Edge detection for the simulated RPi.GPIO, with one record per line kept as event_gpio.c keeps it.

The record of a line (``gpios`` in event_gpio.c) holds ``edge``, ``bouncetime`` (-666 = none),
``lastcall`` (time of the last accepted edge) and whether ``add_event_detect`` put the line on the
event thread (``thread_added``). ``add_event_detect`` and ``wait_for_edge`` both create it or reuse
it, and it survives until ``remove_event_detect`` or ``cleanup``, so:

* a debounced ``wait_for_edge`` remembers the time of its edge: a second debounced wait ignores a
  bounce that comes within ``bouncetime`` of the first edge;
* ``wait_for_edge`` on a line whose record has the same edge and a bouncetime other than -666
  and other than the one asked for, or on a line with callbacks, raises "Conflicting edge
  detection events already exist for this GPIO channel";
* ``add_event_detect`` on a line already on the event thread, or whose record has another edge,
  or the same edge with another bouncetime, raises "Conflicting edge detection already enabled
  for this GPIO channel";
* ``wait_for_edge`` for another edge than the record's switches the record to that edge.

An edge is accepted when there is no bouncetime, or it comes more than ``bouncetime`` ms after
``lastcall``, or there was no accepted edge yet; then ``lastcall`` becomes its time. One test
serves the event thread and a running ``wait_for_edge`` (in C both epoll sets see the edge and
the first to test it wins; here they share the result). The level present when detection starts
is not an edge (C ignores the first epoll wakeup).

Edges are found at their timestamps, with the board's levels in place of sysfs: output writes are
announced by the board (``before_change`` first, so edges computed up to that moment come first),
and lines whose level changes by itself (a device such as the HC-SR04's ECHO, or a PWM wave) are
found with ``Board.next_change`` whenever time has passed. ``event_detected`` is a latch, one flag
per line. Callbacks run one after another on a single daemon thread; an exception in a callback
is printed with its traceback and swallowed.

RPi.GPIO 0.7.1 finds edges through sysfs: a new record exports its line
(``/sys/class/gpio/gpioN`` appears, see :mod:`qavoid.pi.sim.kernel`) and removing it unexports
it. On kernel 6.6+ the export of the BCM number fails (the chip's base moved to 512), so a new
record fails: "Failed to add edge detection" / "Error waiting for edge", as on a real Pi.
With ``debounce="stable"`` (rpi-lgpio, over lgpio) an edge is reported only once the line has
stayed at its new level for ``bouncetime`` ms, at that later time, instead of RPi.GPIO's
"drop edges within ``bouncetime`` of the last reported one"; no sysfs is used.
"""
import math
import threading
import traceback
import weakref

RISING, FALLING, BOTH = 31, 32, 33      # RPi.GPIO edge constants (30 + 1/2/3)
NO_BOUNCE = -666                 # the C library's "bouncetime not given"
_MAX_EDGES_PER_SCAN = 100_000    # a bound for PWM waves over long virtual jumps
MSG_CONFLICT_ADD = "Conflicting edge detection already enabled for this GPIO channel"
MSG_CONFLICT_WAIT = "Conflicting edge detection events already exist for this GPIO channel"


_ENGINES = weakref.WeakSet()    # every engine alive, for close_all


def close_all():
    """End every simulated process's edge detection and its thread (what a process exit does)."""
    for engine in list(_ENGINES):
        engine.close()


class Record:
    """The edge-detection record of one BCM line (event_gpio.c's ``struct gpios``)."""

    def __init__(self, bcm, edge, bouncetime):
        self.bcm, self.edge, self.bouncetime = bcm, edge, bouncetime
        self.lastcall = None            # board time (s) of the last accepted edge; None = never
        self.thread_added = False       # on the event thread (add_event_detect)
        self.callbacks, self.flag = [], False
        self.waits = []                 # [hit count] of running wait_for_edge calls
        self.level = self.scan_t = None
        self.pending = None             # (t, level) of a change waiting to be stable (lgpio)

    def watched(self):
        return self.thread_added or bool(self.waits)


class EdgeEngine:
    """All edge detection of one simulated RPi.GPIO "process" on ``board``.

    ``channel_of(bcm)`` gives the channel number a callback receives (the current numbering).
    The caller checks arguments; this class raises only the two "conflicting" RuntimeErrors.
    """

    def __init__(self, board, channel_of, debounce="timestamp", sysfs=True, calls="channel"):
        self.board, self.channel_of = board, channel_of
        self.debounce, self.sysfs = debounce, sysfs
        self.calls = calls         # "channel": cb(channel); "lgpio": cb(bcm, level, t_s)
        self.records = {}          # bcm -> Record
        self.closed = False
        _ENGINES.add(self)
        self._queue = []           # (callback, bcm, level, t) for the callback thread
        self._cond = threading.Condition(board.lock)
        self._thread = None
        board.before_change.append(self.poll)
        board.after_change.append(self._after_change)
        if board.clock.virtual:
            board.clock.on_advance(self._on_advance)

    # -- the API behind add_event_detect & co -------------------------------------------------
    def add(self, bcm, edge, bouncetime, callback=None):
        """``add_event_detect``: put ``bcm`` on the event thread (RuntimeError on a conflict)."""
        with self.board.lock:
            rec = self.records.get(bcm)
            if rec is None:
                rec = self.records[bcm] = self._new_record(bcm, edge, bouncetime,
                                                           "Failed to add edge detection")
            elif rec.edge != edge or rec.thread_added or (
                    bouncetime != NO_BOUNCE and rec.bouncetime != bouncetime):
                raise RuntimeError(MSG_CONFLICT_ADD)
            self._start_watching(rec)
            rec.thread_added = True
            if callback is not None:
                rec.callbacks.append(callback)
            if self._thread is None:       # the thread ends when nothing is detected any more
                self._thread = self.board.clock.spawn(self._callback_loop, "qavoid-gpio-events")

    def add_callback(self, bcm, callback):
        """Add a callback to the line's record; False if the line has none."""
        with self.board.lock:
            if bcm not in self.records:
                return False
            self.records[bcm].callbacks.append(callback)
            return True

    def remove(self, bcm=None):
        """Delete the record of ``bcm`` (of every line if None): detection, callbacks, flag, lastcall."""
        with self.board.lock:
            gone = list(self.records) if bcm is None else [bcm] if bcm in self.records else []
            for b in gone:
                del self.records[b]
                if self.sysfs:
                    self.board.unexport(b)      # gpio_unexport, whoever exported it
            self._cond.notify_all()        # a callback thread with nothing left to watch ends

    def _new_record(self, bcm, edge, bouncetime, failure):
        """``new_gpio``: export the line through sysfs (RPi.GPIO) and make its record."""
        if self.sysfs:
            base = self.board.gpio_base
            if base != 0:       # "bcm" written to export is not a line of a chip based at 512
                raise RuntimeError(failure)
            self.board.export(bcm)      # EBUSY (already exported) is ignored, as in C
        return Record(bcm, edge, bouncetime)

    def close(self):
        """End of the simulated process: forget every record (unexporting it) and end the thread."""
        self.remove()
        with self.board.lock:
            self.closed = True
            self._cond.notify_all()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(2.0)

    def take_flag(self, bcm):
        """The ``event_detected`` latch: True once per reported edge, then False."""
        with self.board.lock:
            self.scan(self.board.clock.now())
            rec = self.records.get(bcm)
            if rec is None or not rec.flag:
                return False
            rec.flag = False
            return True

    def wait(self, bcm, edge, bouncetime, timeout_s, restarted=None):
        """``wait_for_edge``: block until an accepted ``edge`` on ``bcm`` (True) or ``timeout_s`` (False).

        ``timeout_s`` is seconds (``inf``: no timeout). ``restarted()``, if given, returns the
        board time of the last signal received during the wait (or None): RPi.GPIO 0.7.1 restarts
        ``epoll_wait`` with the full timeout after EINTR, so the deadline moves to that time plus
        ``timeout_s``. The waiting thread sleeps (through the
        board's clock) until the line's next known change, the deadline, or a pin write by
        another thread, whichever comes first.
        """
        clock = self.board.clock
        with self.board.lock:
            rec = self.records.get(bcm)
            if rec is not None and rec.callbacks:
                raise RuntimeError(MSG_CONFLICT_WAIT)
            if rec is None:
                rec = self.records[bcm] = self._new_record(bcm, edge, bouncetime,
                                                           "Error waiting for edge")
            elif rec.edge == edge:
                if rec.bouncetime != NO_BOUNCE and rec.bouncetime != bouncetime:
                    raise RuntimeError(MSG_CONFLICT_WAIT)
            else:
                rec.edge, rec.bouncetime = edge, bouncetime
            t = clock.now()
            self._start_watching(rec, t)
            hits = [0]
            rec.waits.append(hits)
            deadline = t + timeout_s
            try:
                while True:
                    now = clock.now()
                    t_signal = restarted() if restarted is not None else None
                    if t_signal is not None:
                        deadline = max(deadline, t_signal + timeout_s)
                    self.scan(min(now, deadline))
                    if hits[0]:
                        return True
                    if now >= deadline:
                        return False
                    wake = min(self.board.next_change(bcm, now), deadline, self._confirm_at(rec))
                    clock.wait(self._cond, None if wake == math.inf else max(wake - now, 0.0) + 1e-6)
            finally:
                rec.waits.remove(hits)

    # -- finding edges ------------------------------------------------------------------------
    def _start_watching(self, rec, t=None):
        """Take the line's present level as the baseline (it is not an edge) unless already watched."""
        if rec.watched():
            return
        t = self.board.clock.now() if t is None else t
        self.scan(t)
        rec.level, rec.scan_t = self.board.level(rec.bcm, t), t

    def scan(self, t_end):
        """Find every edge on watched lines up to ``t_end``: computed ones, then output-driven ones."""
        for rec in list(self.records.values()):
            if not rec.watched():
                continue
            seen = self._stable_seen if self._stable(rec) else self._level_seen
            for _ in range(_MAX_EDGES_PER_SCAN):
                tc = self.board.next_change(rec.bcm, rec.scan_t)
                if tc > t_end:
                    break
                seen(rec, self.board.level(rec.bcm, tc), tc)
                rec.scan_t = tc
            rec.scan_t = max(rec.scan_t, t_end)
            seen(rec, self.board.level(rec.bcm, t_end), t_end)
            if self._stable(rec):
                self._confirm(rec, t_end)

    def _stable(self, rec):
        return self.debounce == "stable" and rec.bouncetime != NO_BOUNCE

    def _confirm_at(self, rec):
        """When the pending change of ``rec`` will have been stable for its bouncetime (lgpio)."""
        if rec.pending is None:
            return math.inf
        return rec.pending[0] + rec.bouncetime / 1000.0

    def _stable_seen(self, rec, level, t):
        """lgpio's debounce: a change counts once the line stays at it for ``bouncetime``."""
        self._confirm(rec, t)
        if rec.pending is not None and rec.pending[1] == level:
            return
        if rec.pending is None and level == rec.level:
            return
        rec.pending = None if level == rec.level else (t, level)

    def _confirm(self, rec, t):
        if rec.pending is not None and t >= self._confirm_at(rec):
            t_ok, level = self._confirm_at(rec), rec.pending[1]
            rec.pending = None
            bounce, rec.bouncetime = rec.bouncetime, NO_BOUNCE
            try:
                self._level_seen(rec, level, t_ok)
            finally:
                rec.bouncetime = bounce

    def poll(self, t):
        """Catch up to ``t`` if anything is being detected (cheap otherwise)."""
        if self.records:
            self.scan(t)

    def _level_seen(self, rec, level, t):
        if level == rec.level:
            return
        rec.level = level
        if not (rec.edge == BOTH or (rec.edge == RISING) == (level == 1)):
            return
        if (rec.bouncetime != NO_BOUNCE and rec.lastcall is not None and rec.lastcall <= t
                and (t - rec.lastcall) * 1000.0 <= rec.bouncetime):
            return
        rec.lastcall = t
        for hits in rec.waits:
            hits[0] += 1
        if rec.thread_added:
            rec.flag = True
            for cb in rec.callbacks:
                self._queue.append((cb, rec.bcm, level, t))
        self._cond.notify_all()

    def _after_change(self, t):
        self.poll(t)
        self._cond.notify_all()

    def _on_advance(self, t):
        if self.records:
            self.scan(t)

    def _callback_loop(self):
        clock = self.board.clock
        while True:
            with self.board.lock:
                while not self._queue:
                    threaded = [r for r in self.records.values() if r.thread_added]
                    if not threaded or self.closed:
                        self._thread = None
                        return
                    # wake at the next change a device or PWM will make (or on a pin write)
                    now = clock.peek()
                    wake = min(min(self.board.next_change(r.bcm, now), self._confirm_at(r))
                               for r in threaded)
                    timeout = max(wake - now, 0.0) + 1e-6
                    clock.wait(self._cond, timeout if clock.virtual else min(timeout, 0.05))
                    self.scan(clock.peek())
                batch, self._queue = self._queue, []
            for cb, bcm, level, t in batch:   # outside the lock: callbacks may call GPIO functions
                with self.board.lock:          # removed meanwhile: C looks the callback up at delivery
                    rec = self.records.get(bcm)
                    if rec is None or cb not in rec.callbacks:
                        continue
                try:
                    if self.calls == "lgpio":
                        cb(bcm, level, t)
                    else:
                        cb(self.channel_of(bcm))
                except Exception:
                    traceback.print_exc()
