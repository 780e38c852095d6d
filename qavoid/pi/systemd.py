"""Tiny sd_notify for systemd services (stdlib only): READY, WATCHDOG keep-alives, STOPPING.

Under ``Type=notify`` / ``WatchdogSec=`` systemd sets ``NOTIFY_SOCKET`` and ``WATCHDOG_USEC``;
outside systemd (a laptop, the tests) every call here does nothing.
"""
import os
import socket

from .clock import REAL


class Notifier:
    """Send sd_notify messages; ``watchdog(now)`` sends at most one keep-alive per half interval."""

    def __init__(self, env=None, clock=REAL):
        env = os.environ if env is None else env
        self.address = env.get("NOTIFY_SOCKET")
        usec = env.get("WATCHDOG_USEC")
        self.interval_s = int(usec) / 1e6 if usec and usec.isdigit() else None
        self.clock = clock
        self._last = None

    @property
    def enabled(self):
        return bool(self.address)

    def send(self, message):
        if not self.address:
            return False
        addr = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:                # a lost notification must never break the loop or its shutdown
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
                s.sendto(message.encode(), addr)
        except OSError:
            return False
        return True

    def watchdog(self, now=None):
        if self.interval_s is None:
            return False
        now = self.clock.now() if now is None else now
        if self._last is None or now - self._last >= self.interval_s / 2:
            self._last = now
            return self.send("WATCHDOG=1")
        return False
