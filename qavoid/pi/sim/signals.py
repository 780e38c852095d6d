"""Signals held back during a blocking call, as RPi.GPIO 0.7.1's C ``wait_for_edge`` holds them.

The C function waits with the GIL released and retries ``epoll_wait`` on EINTR, so no Python
signal handler runs until it returns: :class:`DeferredSignals` records the signals that come
during the ``with`` body and calls their handlers, in order, once it ends.
"""
import signal
import threading


class DeferredSignals:
    """RPi.GPIO 0.7.1's ``wait_for_edge``: Python signal handlers wait until the call returns.

    In the main thread, every signal with a Python handler gets a recorder for the ``with`` body
    (the wait goes on); on exit the handlers are put back and called for what was recorded, in
    order, so a default SIGINT handler raises KeyboardInterrupt right after the wait, as the C
    module's caller sees it. ``last_t()`` is the clock time of the last recorded signal (None if
    none): 0.7.1 restarts its timeout after each one.
    """

    def __init__(self, clock):
        self.clock, self.got, self._old, self._t = clock, [], {}, None

    def last_t(self):
        return self._t

    def _record(self, signum, frame):
        self.got.append(signum)
        self._t = self.clock.peek()

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in signal.valid_signals():
                try:
                    h = signal.getsignal(s)
                except (ValueError, OSError):
                    continue
                if callable(h):
                    self._old[s] = h
                    signal.signal(s, self._record)
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        got, self.got = self.got, []
        for i, s in enumerate(got):
            handler = self._old.get(s)
            if not callable(handler):
                continue
            try:
                handler(s, None)
            except BaseException:
                for later in got[i + 1:]:       # still pending: delivered at the next check
                    signal.raise_signal(later)
                if exc[0] is None:
                    raise
        return False
