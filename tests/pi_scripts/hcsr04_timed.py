# Reads an HC-SR04 on trig 17 / echo 18 every 0.25 s for argv[1] seconds, printing "t_s distance_cm".
import sys
import time

import RPi.GPIO as GPIO

TRIG, ECHO = 17, 18
GPIO.setmode(GPIO.BCM)
GPIO.setup(TRIG, GPIO.OUT, initial=GPIO.LOW)
GPIO.setup(ECHO, GPIO.IN)
start = time.time()
try:
    while time.time() - start < float(sys.argv[1]):
        GPIO.output(TRIG, True)
        time.sleep(0.00001)
        GPIO.output(TRIG, False)
        rise = fall = time.time()
        while GPIO.input(ECHO) == 0:
            rise = time.time()
        while GPIO.input(ECHO) == 1:
            fall = time.time()
        print(f"{rise - start:.2f} {(fall - rise) * 34300 / 2:.1f}")
        time.sleep(0.25)
finally:
    GPIO.cleanup()
