#!/usr/bin/env python3
"""The paper's stop-go car (section 3.4): drive forward, stop under 20 cm, go again when clear.

The same file runs on a Raspberry Pi (real RPi.GPIO) and on a laptop (the simulation):

    python examples/pi/stop_go.py                 # on a Pi: drives the car until Ctrl-C / SIGTERM
    python examples/pi/stop_go.py --sim           # anywhere: a simulated car in front of a box
    python examples/pi/stop_go.py --fast          # simulation on a virtual clock, 8 s in a blink

In simulation (no devices attached yet) the car starts 1 m from a box; the box is taken away
after half the run, so you see GO -> STOP -> GO. Under ``python -m qavoid.pi.sim --hcsr04 ...``
the devices given on that command line are used instead. On exit, by any route (the time
budget, an error, Ctrl-C, SIGTERM, SIGHUP, SIGQUIT, SIGABRT, SIGUSR1/2, a second signal during
the shutdown), the motors are stopped first, then the PWM, then GPIO.cleanup(); in simulation
the final pin states are printed. Exit status: 0 for the time budget, Ctrl-C and SIGTERM (the
ways a user or systemd ask it to stop), 128 + the signal's number for the other stop signals,
1 for anything else.
"""
import argparse
import math
import os
import sys

from qavoid import pi
from qavoid.pi import sim


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sim", action="store_true", help="use the simulated GPIO even on a Pi")
    p.add_argument("--fast", action="store_true", help="simulation on a virtual clock (implies --sim)")
    p.add_argument("--seconds", type=float, default=None,
                   help="stop after this many seconds (default: run until Ctrl-C/SIGTERM; 8 with --fast)")
    p.add_argument("--cruise", type=float, default=0.6, help="forward duty, 0..1 (default 0.6)")
    p.add_argument("--stop-cm", type=float, default=20.0, help="stop under this distance (default 20)")
    p.add_argument("--go-cm", type=float, default=25.0, help="go again over this distance (default 25)")
    p.add_argument("--clear", type=int, default=3, help="clear readings needed to go again (default 3)")
    p.add_argument("--watchdog-ms", type=float, default=250.0, help="stop the motors if the loop stalls this long")
    return p.parse_args(argv)


def get_gpio(args):
    if args.fast:
        return sim.install(clock=sim.VirtualClock())
    if args.sim:
        os.environ["QAVOID_GPIO"] = "sim"
    return pi.gpio()


def main(argv=None):
    args = parse_args(argv)
    seconds = 8.0 if args.fast and args.seconds is None else args.seconds
    GPIO = get_gpio(args)
    simulated = getattr(GPIO, "_sim", None)
    wiring = pi.Wiring()
    world = None
    if simulated is not None and not simulated.board.devices:
        _, _, car = pi.attach_sim_car(simulated.board, wiring)
        world = car.world
        clock = simulated.board.clock
        t_clear = clock.now() + (seconds or 8.0) / 2
        clock.every(0.05, lambda now: world.obstacles_m.clear() if now >= t_clear else None)
    clock = pi.hcsr04.clock_for(GPIO)
    t0 = clock.now()

    def log(line):
        print(f"[{clock.now() - t0:7.3f} s] {line}", flush=True)

    gate = pi.SafetyGate(stop_m=args.stop_cm / 100, go_m=args.go_cm / 100, clear_needed=args.clear)
    car = pi.StopGo(GPIO, wiring.sensor(GPIO), wiring.motors(GPIO), cruise=args.cruise, gate=gate,
                    watchdog_s=args.watchdog_ms / 1000, log=log)
    log(f"stop-go on {'simulated' if simulated else 'real'} GPIO: stop < {args.stop_cm:.0f} cm, "
        f"go > {args.go_cm:.0f} cm, cruise {args.cruise:.2f}")
    summary = car.run(seconds=seconds)
    try:
        report(car, simulated, wiring, world, log)
    except KeyboardInterrupt:       # a late second Ctrl-C: the car is already stopped and clean
        pass
    return summary.exit_status


def report(car, simulated, wiring, world, log):
    log("shutdown: " + " -> ".join(car.shutdown_log))
    if simulated is not None:
        b = simulated.board
        duty = {bcm: (d or 0.0) for _, bcm, _, d in b.pwm_trace}
        latch = {bcm: lvl for _, bcm, lvl in b.trace}
        log(f"motors: ENA duty {duty.get(wiring.ena, 0):.0f}% IN1={latch.get(wiring.in1)} IN2={latch.get(wiring.in2)}; "
            f"ENB duty {duty.get(wiring.enb, 0):.0f}% IN3={latch.get(wiring.in3)} IN4={latch.get(wiring.in4)}")
        outputs = [p.bcm for p in b.pins if p.function == car.gpio.OUT]      # none after GPIO.cleanup()
        log(f"pins: outputs left {outputs}, numbering mode {car.gpio.getmode()}")
        if world is not None:
            gap = world.front_distance_m()
            log(f"car at {world.x:.3f} m, gap ahead {'clear' if math.isinf(gap) else f'{gap * 100:.1f} cm'}")


if __name__ == "__main__":
    sys.exit(main())
