# Sets BCM 18 up as an output and exits without GPIO.cleanup(), as many scripts do.
import RPi.GPIO as GPIO

GPIO.setmode(GPIO.BCM)
GPIO.setup(18, GPIO.OUT)
GPIO.output(18, GPIO.HIGH)
