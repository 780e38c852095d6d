"""gpiozero's DistanceSensor (HC-SR04 on trigger 23, echo 24): print the distance every second."""
import sys
from time import sleep

from gpiozero import DistanceSensor

sensor = DistanceSensor(echo=24, trigger=23, max_distance=2)
for _ in range(int(sys.argv[1]) if len(sys.argv) > 1 else 3):
    print(f"distance {sensor.distance * 100:.1f} cm")
    sleep(1)
