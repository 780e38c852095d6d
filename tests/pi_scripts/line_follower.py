"""A one-sensor line follower in the style of a robot kit's worksheet (plain RPi.GPIO, BCM pins).

Two-pin motor board: left motor on 10 (forwards) / 9 (backwards), right motor on 8 / 7, software
PWM on the "forwards" pins; IR line sensor on 25 (0 = black line). It follows the line's right
edge: over the line it veers right, off it it veers left. Runs for argv[1] seconds (default:
until Ctrl-C), then stops the motors and cleans up.
"""
import sys
import time

import RPi.GPIO as GPIO

LEFT_FWD, LEFT_BACK, RIGHT_FWD, RIGHT_BACK, LINE = 10, 9, 8, 7, 25
FREQUENCY = 20            # Hz
FAST, SLOW = 70, 20       # duty, percent

GPIO.setmode(GPIO.BCM)
GPIO.setwarnings(False)
GPIO.setup([LEFT_FWD, LEFT_BACK, RIGHT_FWD, RIGHT_BACK], GPIO.OUT, initial=GPIO.LOW)
GPIO.setup(LINE, GPIO.IN)
left, right = GPIO.PWM(LEFT_FWD, FREQUENCY), GPIO.PWM(RIGHT_FWD, FREQUENCY)
left.start(0)
right.start(0)

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else float("inf")
start = time.time()
try:
    while time.time() - start < seconds:
        if GPIO.input(LINE) == 0:        # black: on the line, veer right
            left.ChangeDutyCycle(FAST)
            right.ChangeDutyCycle(SLOW)
        else:                            # white: off the line, veer left
            left.ChangeDutyCycle(SLOW)
            right.ChangeDutyCycle(FAST)
        time.sleep(0.01)
except KeyboardInterrupt:
    pass
finally:
    left.stop()
    right.stop()
    GPIO.cleanup()
print(f"followed for {time.time() - start:.1f} s")
