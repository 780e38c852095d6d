"""A line follower in the gpiozero style: the sensor's callbacks set a flag, a busy loop steers.

Robot on a two-pin motor board (left 10/9, right 8/7), LineSensor on 25. The main loop polls the
flag with no sleep and no call to time (it only calls the robot when the flag changes); a Timer
ends the run after argv[1] seconds.
"""
import sys
import threading

from gpiozero import LineSensor, Robot

robot = Robot(left=(10, 9), right=(8, 7))
sensor = LineSensor(25)
state = {"on_line": True, "done": False}
sensor.when_line = lambda: state.update(on_line=True)
sensor.when_no_line = lambda: state.update(on_line=False)
threading.Timer(float(sys.argv[1]), lambda: state.update(done=True)).start()

steering = None
while not state["done"]:
    if state["on_line"] != steering:
        steering = state["on_line"]
        if steering:
            robot.value = (0.6, 0.25)     # over the line: veer right
        else:
            robot.value = (0.25, 0.6)     # off it: veer left
robot.stop()
