"""A pytest fixture for the Pi tests: no thread a test started may outlive it.

Importing ``no_threads_left`` into a test module makes it apply to every test there (it is
autouse). After the test, the simulated "processes" end as a real process exit ends them (the
installed simulation is uninstalled and every simulated RPi.GPIO's edge-detection thread is
closed); then every thread the test started must have ended within 3 s, or the test fails
naming them.
"""
import threading
import time

import pytest


@pytest.fixture(autouse=True)
def no_threads_left():
    before = set(threading.enumerate())
    yield
    from qavoid.pi import sim
    from qavoid.pi.sim import events
    sim.uninstall()
    events.close_all()
    deadline = time.monotonic() + 3.0
    while True:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not extra or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert not extra, f"threads left running after the test: {[t.name for t in extra]}"
