"""gpiozero's PWMOutputDevice on BCM 18: 25 % at 100 Hz, then 75 %, then off."""
from time import sleep

from gpiozero import PWMOutputDevice

out = PWMOutputDevice(18, frequency=100)
out.value = 0.25
sleep(0.5)
out.value = 0.75
sleep(0.5)
print("value", out.value, "frequency", out.frequency)
out.off()
