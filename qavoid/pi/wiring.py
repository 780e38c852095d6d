"""The car's wiring (BCM numbers) and a one-call simulated car built on that wiring.

Default wiring (physical header pins in brackets), used by the examples and the docs:

=========== ======= ==============================================================
signal      BCM     connects to
=========== ======= ==============================================================
TRIG        23 [16] HC-SR04 Trig
ECHO        24 [18] HC-SR04 Echo through the 1 k / 2 k divider (5 V -> 3.3 V)
ENA         18 [12] L298N ENA (jumper removed), left motor speed, 50 Hz PWM
IN1, IN2    17, 27  L298N IN1, IN2 [11, 13], left motor direction
ENB         13 [33] L298N ENB (jumper removed), right motor speed, 50 Hz PWM
IN3, IN4    22, 25  L298N IN3, IN4 [15, 22], right motor direction
=========== ======= ==============================================================
"""
from dataclasses import dataclass

from .hcsr04 import HCSR04
from .l298n import L298N


@dataclass(frozen=True)
class Wiring:
    """BCM pin numbers of one HC-SR04 and one L298N (A = left motor, B = right motor)."""
    trig: int = 23
    echo: int = 24
    ena: int = 18
    in1: int = 17
    in2: int = 27
    enb: int = 13
    in3: int = 22
    in4: int = 25

    def sensor(self, gpio, **options):
        """An :class:`~qavoid.pi.hcsr04.HCSR04` on these pins."""
        return HCSR04(gpio, self.trig, self.echo, **options)

    def motors(self, gpio, **options):
        """An :class:`~qavoid.pi.l298n.L298N` on these pins (sets BCM mode if unset)."""
        if gpio.getmode() is None:
            gpio.setmode(gpio.BCM)
        return L298N(gpio, self.ena, self.in1, self.in2, self.enb, self.in3, self.in4, **options)


def attach_sim_car(board, wiring=Wiring(), world=None, *, distance_scale=1.0, **sonar_options):
    """Put a simulated HC-SR04, L298N and car on ``board``, wired as ``wiring``.

    ``world`` is what the car drives in: a :class:`qavoid.World` (reset it first) or, by default,
    a :class:`~qavoid.pi.sim.devices.Corridor` with a box 1 m ahead. Returns ``(sonar, l298n, car)``.
    """
    from .sim.devices import Corridor, SimCar, SimHCSR04
    from .sim.motors import SimL298N
    world = Corridor() if world is None else world
    bridge = SimL298N(board, wiring.ena, wiring.in1, wiring.in2, wiring.enb, wiring.in3, wiring.in4)
    car = SimCar(world, bridge.a, bridge.b, distance_scale=distance_scale)
    sonar = SimHCSR04(board, wiring.trig, wiring.echo, distance=car, **sonar_options)
    return sonar, bridge, car
