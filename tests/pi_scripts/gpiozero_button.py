"""A gpiozero Button on BCM 2 (to GND, internal pull-up): wait for a press, count presses by callback."""
from time import monotonic, sleep

from gpiozero import Button, LED

button = Button(2)
led = LED(17)
presses = []
button.when_pressed = lambda: presses.append(round(monotonic() - t0, 2))
button.when_released = led.off
t0 = monotonic()
if button.wait_for_press(timeout=5):
    print(f"pressed at {monotonic() - t0:.2f} s")
    led.on()
sleep(4)
print("presses", presses, "held now", button.is_pressed, "led", led.is_lit)
