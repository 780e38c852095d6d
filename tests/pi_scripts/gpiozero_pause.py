"""gpiozero's first Button recipe as its documentation writes it: the LED follows the button."""
from signal import pause

from gpiozero import LED, Button

led = LED(17)
button = Button(2)

button.when_pressed = led.on
button.when_released = led.off

pause()
