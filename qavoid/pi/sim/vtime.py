"""Virtual time for a whole script: what ``install`` patches under a VirtualClock, and what it refuses.

:func:`patch` points everything a script can wait on at the clock, and :func:`restore` undoes it:

* ``time.sleep``, ``time.time``, ``time.monotonic``, ``time.perf_counter`` (and their ``_ns``
  forms);
* ``threading.Condition.wait``, and so ``Event.wait``, ``Semaphore.acquire``, ``Barrier.wait``,
  ``queue.Queue.get/put`` and ``threading.Timer``, with or without a timeout;
* ``threading.Thread.start`` (every thread the script starts becomes a participant of the
  clock's scheduler) and ``Thread.join`` (its timeout is virtual);
* the clocks ``threading`` and ``queue`` captured at import (their timeouts are computed on them).

Edge callbacks and ``wait_for_edge`` timeouts run on the board's clock already. What cannot be
pointed at the clock is refused before the script starts by :func:`check_script`: asyncio's and
selectors' event loops, ``select``, ``multiprocessing`` (other processes have their own clock),
``sched`` (it captured ``time.monotonic`` at import), ``signal.alarm``/``setitimer``/``pause``/
``sigtimedwait`` (kernel timers), ``time.clock_gettime`` and ``datetime``'s ``now``/``today``/
``utcnow`` (real time, which would give wrong durations). A plain ``Lock.acquire(timeout=...)``
and a busy loop that never reads a clock or a pin are not virtualised either (the first waits in
real time; the second stops virtual time, since the clock moves only when every thread waits).
"""
import ast
import sys
import threading
import time

_TIME_NAMES = ("sleep", "time", "perf_counter", "monotonic", "time_ns", "perf_counter_ns",
               "monotonic_ns")
REFUSED_MODULES = {"asyncio": "its event loop waits on the real clock",
                   "selectors": "its select() waits on the real clock",
                   "select": "select() waits on the real clock",
                   "multiprocessing": "other processes do not share the virtual clock",
                   "sched": "it captured time.monotonic at import",
                   "trio": "its event loop waits on the real clock",
                   "twisted": "its reactor waits on the real clock"}
REFUSED_ATTRS = {("signal", "alarm"), ("signal", "setitimer"), ("signal", "pause"),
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
