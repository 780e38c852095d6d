"""Checks for chapter 6 (the Raspberry Pi car): the stop distance, and a ping with a deadline."""
import time

from checks import check, missing
from qavoid import pi
from qavoid.pi import sim

CRUISE = 0.6
# the simulated car's speed at cruise 0.6: the corridor car's 0.5 m/s times the duty (SimMotor has
# no dead-band), and the motor's braking time constant (SimMotor.brake_tau_s, 50 ms)
SPEED_MPS = CRUISE * sim.Corridor().max_speed_mps
TAU_BRAKE_S = 0.05


@check("stop_m")
def check_stop_m(stop_m, seconds=5.0):
    """Drive the simulated car at the box with SafetyGate(stop_m); it must rest 20 to 23 cm from it."""
    if missing(stop_m, "stop_m"):
        return False, missing(stop_m, "stop_m")
    board = sim.Board(clock=sim.VirtualClock())
    sonar, bridge, car = pi.attach_sim_car(board)
    gpio = sim.make_gpio(board)
    wiring = pi.Wiring()
    gate = pi.SafetyGate(stop_m=stop_m, go_m=stop_m + 0.05)
    pi.StopGo(gpio, wiring.sensor(gpio), wiring.motors(gpio), gate=gate, cruise=CRUISE).run(seconds=seconds)
    rest = car.world.front_distance_m()
    if rest < 0.20:
        return False, (f"stop_m = {stop_m * 100:.1f} cm rests {rest * 100:.1f} cm from the box, under 20 cm: "
                       f"the car goes on for up to a ping cycle, then brakes; add v * (T_cycle + tau_brake) "
                       f"= {SPEED_MPS:.2f} m/s * (0.060 + {TAU_BRAKE_S:.3f}) s")
    if rest >= 0.23:
        return False, f"stop_m = {stop_m * 100:.1f} cm rests {rest * 100:.1f} cm away: safe, but further than needed"
    return True, f"stop_m = {stop_m * 100:.1f} cm: the car rests {rest * 100:.1f} cm from the box"


@check("ping_cm")
def check_ping_cm(ping_cm):
    """Run ``ping_cm(GPIO, trig, echo, timeout_s)`` on the simulation: 75 cm from a good sensor, None from a dead one."""
    board = sim.Board(clock=sim.VirtualClock())
    sonar = sim.SimHCSR04(board, trig=23, echo=24, distance=0.75)
    gpio = sim.install(board)  # time.sleep and time.perf_counter now run on the simulated clock
    try:
        gpio.setmode(gpio.BCM)
        gpio.setup(23, gpio.OUT, initial=gpio.LOW)
        gpio.setup(24, gpio.IN)
        good = ping_cm(gpio, 23, 24, 0.05)
        time.sleep(0.06)  # the HC-SR04 wants 60 ms between pings
        sonar.fault = "no_echo"
        t0 = time.perf_counter()
        dead = ping_cm(gpio, 23, 24, 0.05)
        waited = time.perf_counter() - t0
    finally:
        sim.uninstall()
    if missing(good, "ping_cm(...) on a good sensor 75 cm away"):
        return False, missing(good, "ping_cm(...) on a good sensor 75 cm away")
    if abs(good - 75.0) >= 0.5:
        return False, f"the sensor is 75 cm away, you read {good:.1f} cm: d = echo width * 34300 cm/s / 2"
    if dead is not None or waited >= 0.06:
        return False, (f"a dead sensor (no echo) gave {dead!r} after {waited * 1000:.0f} ms: return None "
                       f"once timeout_s (50 ms) has passed, in both wait loops")
    return True, f"good sensor {good:.1f} cm; dead sensor None after {waited * 1000:.0f} ms"
