"""The fail-safe primitives of the Pi's stop path: do every step, catch every stop signal, hold signals off.

* :func:`run_all` calls a list of steps in order and runs every one even if an earlier one raised
  (``KeyboardInterrupt`` included); the first exception is re-raised after the last step. The
  shutdown and the two-bridge stop are built from it, so one failing pin write or bridge never
  keeps the others from being made safe.
* :data:`STOP_SIGNALS` are the signals that ask a car program to stop: SIGINT (Ctrl-C), SIGTERM
  (systemd, ``kill``), SIGHUP (the ssh session dropped), SIGQUIT (Ctrl-\\), SIGABRT (systemd's
  ``WatchdogSec=`` kill), SIGUSR1 and SIGUSR2. Python's default for every one but SIGINT ends the
  process *without* running ``finally`` blocks, and a dead process leaves its output pins latched
  (a soft-PWM enable pin can stay HIGH): so each must be caught.
* :class:`StopSignals` installs one handler for all of them for a ``with`` block and restores the
  previous handlers after it.
* :func:`signals_masked` blocks them in the calling thread (``signal.pthread_sigmask``) for a
  ``with`` block, so that no signal interrupts the shutdown half-way.
* :class:`Terminated` is what a stop signal raises in the main thread: a ``KeyboardInterrupt``
  subclass, so that every signal takes the same way out as Ctrl-C.
"""
import contextlib
import signal
import threading

STOP_SIGNALS = tuple(getattr(signal, name) for name in
                     ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGABRT", "SIGUSR1", "SIGUSR2")
                     if hasattr(signal, name))       # Windows has only SIGINT, SIGTERM, SIGABRT


class Terminated(KeyboardInterrupt):
    """Raised in the main thread by a stop signal; ``signum`` is the signal's number."""

    def __init__(self, signum):
        super().__init__(f"signal {signal_name(signum)}")
        self.signum = signum


def signal_name(signum):
    """``"SIGTERM"`` for 15, etc.; ``"signal N"`` for a number Python has no name for."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def run_all(steps):
    """Call every callable in ``steps`` in order, whatever the earlier ones raise.

    Exceptions (any ``BaseException``: a Ctrl-C that lands inside one step must not skip the
    next) are collected; after the last step the first one is re-raised. Returns None.
    """
    errors = []
    for step in steps:
        try:
            step()
        except BaseException as exc:          # noqa: B036 - on purpose: see the docstring
            errors.append(exc)
    if errors:
        raise errors[0]


@contextlib.contextmanager
def signals_masked(signals=STOP_SIGNALS):
    """Block ``signals`` in the calling thread for the ``with`` body, then restore the old mask.

    A signal sent meanwhile stays pending and is delivered (to the Python handler in force) when
    the mask is restored. The kernel may instead deliver a process-wide signal to another thread
    that does not block it; CPython then still runs the Python handler in the main thread, so the
    handlers of :class:`~qavoid.pi.control.ControlLoop` also check whether a shutdown is under
    way. Does nothing where ``pthread_sigmask`` does not exist (Windows).
    """
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, signals)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class StopSignals:
    """For a ``with`` block: every signal in ``signals`` calls ``handler(signum, frame)``.

    Only in the main thread (Python allows handlers nowhere else; elsewhere the block does
    nothing). A signal whose handler is ``SIG_IGN`` on entry is left ignored: a program started
    with ``nohup`` asked to outlive its terminal, and a car that stops when the ssh session drops
    would surprise that user. The previous handlers are restored on exit, each one even if
    another fails. ``installed`` lists the signals handled.
    """

    def __init__(self, handler, signals=STOP_SIGNALS):
        self.handler, self.signals = handler, tuple(signals)
        self.installed = []
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            return self
        for s in self.signals:
            old = signal.getsignal(s)
            if old == signal.SIG_IGN:
                continue
            # remember the old handler before replacing it, so that a signal arriving in between
            # can never leave our handler installed for ever
            self._old[s] = old
            signal.signal(s, self.handler)
            self.installed.append(s)
        return self

    def __exit__(self, *exc):
        restore = [lambda s=s, h=h: signal.signal(s, signal.SIG_DFL if h is None else h)
                   for s, h in self._old.items()]
        self._old, self.installed = {}, []
        run_all(restore)
        return False


class LateSignals:
    """After a car was stopped by a signal: a repeat of it, moments later, must not change the end.

    People press Ctrl-C twice, and a service manager may repeat its SIGTERM; once ``run()`` has
    returned, the car is stopped and clean, and Python's default for a signal (end the process
    with "killed by signal N", or KeyboardInterrupt for SIGINT) would only turn a clean exit into
    a failed one. :meth:`install` gives each stop signal whose handler is still Python's default
    a handler that records it in ``record`` and does nothing else, for ``grace_s`` seconds of
    real time; one that comes later gets the default back and is delivered again, so a program
    that goes on after its car stopped can still be stopped. Handlers the program installed
    itself, and ignored signals, are left alone. If the program exits within the grace time,
    the signals are ignored (``SIG_IGN``) from its ``atexit`` handlers on: Python puts the
    default handlers back while it shuts down, and a repeat arriving then would kill it.
    """

    def __init__(self, record, grace_s=2.0, signals=STOP_SIGNALS):
        self.record, self.grace_s, self.signals = record, float(grace_s), tuple(signals)
        self.installed = []
        self._until = None

    def install(self):
        """Put the recorders in place (main thread only; elsewhere nothing happens). Returns self."""
        import time
        if threading.current_thread() is not threading.main_thread():
            return self
        import atexit
        self._until = time.monotonic() + self.grace_s
        self._clock = time.monotonic
        atexit.register(self._ignore_at_exit)
        for s in self.signals:
            h = signal.getsignal(s)
            if h == signal.SIG_DFL or (s == signal.SIGINT and h is signal.default_int_handler):
                signal.signal(s, self._handler)
                self.installed.append((s, h))
        return self

    def restore(self):
        """Give every signal its default handler back now."""
        for s, h in self.installed:
            if signal.getsignal(s) == self._handler:
                signal.signal(s, h)
        self.installed = []

    def _ignore_at_exit(self):
        if self.installed and self._clock() <= self._until:
            for s, _ in self.installed:
                if signal.getsignal(s) == self._handler:
                    signal.signal(s, signal.SIG_IGN)

    def _handler(self, signum, frame):
        if self._clock() <= self._until:
            self.record(signal_name(signum))
            return
        self.restore()                  # too late to be a repeat: the default again
        signal.raise_signal(signum)
