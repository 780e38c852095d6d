"""gpiozero's Robot on a two-pin motor board: left motor 10/9, right motor 8/7 (the kit wiring).

Drives forward at half speed for argv[1] seconds (default 2), then stops.
"""
import sys
from time import sleep

from gpiozero import Robot

robot = Robot(left=(10, 9), right=(8, 7))
robot.forward(0.5)
sleep(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0)
print("value", robot.value)
robot.stop()
