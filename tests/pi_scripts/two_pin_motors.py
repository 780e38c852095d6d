# A two-pin motor board (CamJam EduKit 3 wiring: left 10/9, right 8/7, no enable pins), driven with
# software PWM on the direction pins at 20 Hz for 2 s: left forwards at 30 %, right backwards at 60 %.
import time

import RPi.GPIO as GPIO

GPIO.setmode(GPIO.BCM)
GPIO.setup([10, 9, 8, 7], GPIO.OUT, initial=GPIO.LOW)
left_forwards, right_backwards = GPIO.PWM(10, 20), GPIO.PWM(7, 20)
left_forwards.start(30)
right_backwards.start(60)
time.sleep(2)
