"""Solutions to chapter 6's exercises, run through the same checks as the chapter's cells.

Run from anywhere: python docs/solutions/06-raspberry-pi.py (it puts docs/ on sys.path for `checks`).
"""
import time
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # docs/, where checks/ lives

from checks.ch06 import check_ping_cm, check_stop_m  # noqa: E402

v = 0.6 * 0.5                   # m/s: no dead-band, 0.5 m/s at full duty
stop_m = 0.20 + v * (0.060 + 0.050)   # rest gap >= stop_m - v (T_cycle + tau_brake), solved for 20 cm
check_stop_m(stop_m)


def ping_cm(GPIO, trig, echo, timeout_s=0.05):
    """One HC-SR04 ping: distance in cm, or None when ECHO does not rise and fall within timeout_s."""
    GPIO.output(trig, GPIO.HIGH)
    time.sleep(10e-6)
    GPIO.output(trig, GPIO.LOW)
    start = deadline = time.perf_counter() + timeout_s
    while GPIO.input(echo) == 0:       # wait for the echo to rise ...
        start = time.perf_counter()
        if start > deadline:
            return None
    end = start
    while GPIO.input(echo) == 1:       # ... and time how long it stays high
        end = time.perf_counter()
        if end > deadline:
            return None
    return (end - start) * 34300 / 2   # there and back at 343 m/s


check_ping_cm(ping_cm)
