"""Blink an LED with gpiozero, in the style of its documentation's first recipe (LED on BCM 17)."""
from time import monotonic, sleep

from gpiozero import LED

led = LED(17)
t0 = monotonic()
led.on()
sleep(0.5)
led.off()
led.blink(on_time=0.1, off_time=0.2, n=3, background=False)
print(f"lit={led.is_lit} after {monotonic() - t0:.2f} s")
