"""Edge detection for the simulated RPi.GPIO: finds edges at their timestamps, debounces, runs callbacks.

Like event_gpio.c, with the board's timestamps in place of sysfs and epoll:

* Edges come from two places: output writes (the board announces them, with ``before_change``
  so that edges computed up to that moment are found first) and lines whose level changes by
  itself (a device such as the HC-SR04's ECHO, or a PWM wave), found with ``Board.next_change``
  whenever time has passed: on any GPIO call, on every virtual-clock advance, or, in real time,
  by the callback thread waking at the next known change.
* Debounce is timestamp based: an edge within ``bouncetime`` ms of the last *reported* edge is
  dropped. The level present at registration is not an edge (no spurious first event).
* ``event_detected`` is a latch, one flag per line. Callbacks run one after another on a single
  daemon thread (never on the thread that made the edge); an exception in a callback is printed
  with its traceback and swallowed.
"""
import math
import threading
import traceback

RISING, FALLING, BOTH = 31, 32, 33      # RPi.GPIO edge constants (30 + 1/2/3)
NO_BOUNCE = -666                 # the C library's "bouncetime not given"
_MAX_EDGES_PER_SCAN = 100_000    # a bound for PWM waves over long virtual jumps


class Detect:
    """Edge detection on one BCM line: what to report, the latch flag, the callbacks."""

    def __init__(self, bcm, edge, bouncetime, level, t):
        self.bcm, self.edge, self.bouncetime = bcm, edge, bouncetime
        self.level, self.scan_t, self.last_report_t = level, t, None
        self.callbacks, self.flag, self.hits = [], False, 0


class EdgeEngine:
    """All edge detection of one simulated RPi.GPIO "process" on ``board``.

    ``channel_of(bcm)`` gives the channel number a callback receives (the current numbering).
    The caller checks arguments; this class raises only the two "conflicting" RuntimeErrors.
    """

    def __init__(self, board, channel_of):
        self.board, self.channel_of = board, channel_of
        self.detects = {}          # bcm -> Detect from add_event_detect
        self._waits = []           # temporary Detect of running wait_for_edge calls
        self._queue = []           # (callback, bcm) for the callback thread
        self._cond = threading.Condition(board.lock)
        self._thread = None
        board.before_change.append(self.poll)
        board.after_change.append(self._after_change)
        if board.clock.virtual:
            board.clock.on_advance(self._on_advance)

    # -- the API behind add_event_detect & co -------------------------------------------------
    def add(self, bcm, edge, bouncetime, callback=None):
        with self.board.lock:
            if bcm in self.detects:
                raise RuntimeError("Conflicting edge detection already enabled for this GPIO channel")
            t = self.board.clock.now()
            self.scan(t)
            self.detects[bcm] = rec = Detect(bcm, edge, bouncetime, self.board.level(bcm, t), t)
            if callback is not None:
                rec.callbacks.append(callback)
            if self._thread is None:       # the thread ends when nothing is detected any more
                self._thread = threading.Thread(target=self._callback_loop, name="qavoid-gpio-events",
                                                daemon=True)
                self._thread.start()

    def add_callback(self, bcm, callback):
        """Add a callback to an existing detection; False if there is none."""
        with self.board.lock:
            if bcm not in self.detects:
                return False
            self.detects[bcm].callbacks.append(callback)
            return True

    def remove(self, bcm=None):
        """Stop detecting on ``bcm`` (all lines if None)."""
        with self.board.lock:
            if bcm is None:
                self.detects.clear()
            else:
                self.detects.pop(bcm, None)

    def take_flag(self, bcm):
        """The ``event_detected`` latch: True once per reported edge, then False."""
        with self.board.lock:
            self.scan(self.board.clock.now())
            rec = self.detects.get(bcm)
            if rec is None or not rec.flag:
                return False
            rec.flag = False
            return True

    def wait(self, bcm, edge, bouncetime, timeout_s):
        """Block until an ``edge`` on ``bcm`` (True) or ``timeout_s`` passes (False; inf = no timeout).

        On a virtual clock the waiting thread moves time itself, to the line's next change or the
        deadline; if neither is known it waits (in real time) for another thread to write a pin.
        """
        clock = self.board.clock
        with self.board.lock:
            existing = self.detects.get(bcm)
            if existing is not None and (existing.callbacks or (
                    bouncetime != NO_BOUNCE and existing.bouncetime != bouncetime)):
                raise RuntimeError("Conflicting edge detection events already exist for this GPIO channel")
            t = clock.now()
            self.scan(t)
            waiter = Detect(bcm, edge, bouncetime, self.board.level(bcm, t), t)
            self._waits.append(waiter)
        deadline = t + timeout_s
        try:
            while True:
                with self.board.lock:
                    now = clock.now()
                    self.scan(min(now, deadline))
                    if waiter.hits:
                        return True
                    if now >= deadline:
                        return False
                    wake = min(self.board.next_change(bcm, now), deadline)
                    if clock.virtual and wake < math.inf:
                        clock.sleep_until(wake + 1e-9)
                    else:
                        self._cond.wait(None if wake == math.inf else max(wake - now, 0.0) + 1e-5)
        finally:
            with self.board.lock:
                self._waits.remove(waiter)

    # -- finding edges ------------------------------------------------------------------------
    def scan(self, t_end):
        """Find every edge on detected lines up to ``t_end``: computed ones, then output-driven ones."""
        for rec in list(self.detects.values()) + self._waits:
            for _ in range(_MAX_EDGES_PER_SCAN):
                tc = self.board.next_change(rec.bcm, rec.scan_t)
                if tc > t_end:
                    break
                self._level_seen(rec, self.board.level(rec.bcm, tc), tc)
                rec.scan_t = tc
            rec.scan_t = max(rec.scan_t, t_end)
            self._level_seen(rec, self.board.level(rec.bcm, t_end), t_end)

    def poll(self, t):
        """Catch up to ``t`` if anything is being detected (cheap otherwise)."""
        if self.detects or self._waits:
            self.scan(t)

    def _level_seen(self, rec, level, t):
        if level == rec.level:
            return
        rec.level = level
        if not (rec.edge == BOTH or (rec.edge == RISING) == (level == 1)):
            return
        if (rec.bouncetime != NO_BOUNCE and rec.last_report_t is not None
                and (t - rec.last_report_t) * 1000.0 <= rec.bouncetime):
            return
        rec.last_report_t = t
        rec.flag = True
        rec.hits += 1
        for cb in rec.callbacks:
            self._queue.append((cb, rec.bcm))
        self._cond.notify_all()

    def _after_change(self, t):
        self.poll(t)
        self._cond.notify_all()

    def _on_advance(self, t):
        if self.detects or self._waits:
            with self.board.lock:
                self.scan(t)

    def _callback_loop(self):
        clock = self.board.clock
        while True:
            with self.board.lock:
                while not self._queue:
                    if not self.detects:
                        self._thread = None
                        return
                    if clock.virtual:
                        self._cond.wait(0.05)
                    else:       # real time: wake at the next change a device or PWM will make
                        now = clock.now()
                        wake = min(self.board.next_change(r.bcm, now) for r in self.detects.values())
                        self._cond.wait(min(max(wake - now, 0.0) + 1e-5, 0.05))
                    if not clock.virtual and self.detects:
                        self.scan(clock.now())
                batch, self._queue = self._queue, []
            for cb, bcm in batch:     # outside the lock: callbacks may call GPIO functions
                try:
                    cb(self.channel_of(bcm))
                except Exception:
                    traceback.print_exc()
