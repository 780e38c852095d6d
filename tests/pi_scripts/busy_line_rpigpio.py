"""A line follower that polls as fast as it can (no sleep in the loop), plain RPi.GPIO.

In the style of a kit worksheet: two-pin motor board (left 10/9, right 8/7) with software PWM at
20 Hz on all four pins, IR line sensor on 25 (0 = black). Every pass reads the sensor and sets all
four duty cycles, the same ones again and again while nothing changes. Runs for argv[1] seconds.
"""
import sys
import time

import RPi.GPIO as GPIO

PINS = (10, 9, 8, 7)
GPIO.setmode(GPIO.BCM)
GPIO.setwarnings(False)
GPIO.setup(25, GPIO.IN)
for pin in PINS:
    GPIO.setup(pin, GPIO.OUT)
left_fwd, left_back, right_fwd, right_back = (GPIO.PWM(pin, 20) for pin in PINS)
for p in (left_fwd, left_back, right_fwd, right_back):
    p.start(0)


def drive(left, right):
    left_fwd.ChangeDutyCycle(left)
    left_back.ChangeDutyCycle(0)
    right_fwd.ChangeDutyCycle(right)
    right_back.ChangeDutyCycle(0)


end = time.time() + float(sys.argv[1])
try:
    while time.time() < end:
        if GPIO.input(25) == 0:       # over the line: veer right
            drive(60, 25)
        else:                         # off it: veer left
            drive(25, 60)
finally:
    GPIO.cleanup()
