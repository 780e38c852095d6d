#!/usr/bin/env python3
"""Drive the Pi car with a trained MLPQ model (.npz), with the stop-go safety gate on top.

    python examples/pi/run_policy.py --model model.npz            # on a Pi, one HC-SR04 ahead
    python examples/pi/run_policy.py --model model.npz --fast     # simulation, virtual clock
    python examples/pi/run_policy.py --fast                        # no model: a small untrained one

The model must take one reading per sensor. This example wires one HC-SR04 straight ahead, so
a model trained with ``World(sensors=[0.0])`` fits; for more sensors pass ``--sensor TRIG,ECHO,DEG``
once per sensor, in the model's sensor order. Readings are scaled as in training
(``distance / 30 m``). Whatever the model says, the car never drives forward, left or right with
something under 20 cm in front of the front sensor; any sensor fault stops it. Every way out
(the time budget, an error, Ctrl-C or any stop signal) stops the motors first, then cleans up;
the exit status is ``RunSummary.exit_status``.
"""
import argparse
import os
import sys
import tempfile

from qavoid import pi
from qavoid.pi import sim


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", help="MLPQ .npz file (default: a fresh untrained one-sensor model)")
    p.add_argument("--sensor", action="append", default=[], metavar="TRIG,ECHO,DEG",
                   help="an HC-SR04 (BCM pins) and its angle in degrees; repeat in the model's order")
    p.add_argument("--sim", action="store_true", help="use the simulated GPIO even on a Pi")
    p.add_argument("--fast", action="store_true", help="simulation on a virtual clock (implies --sim)")
    p.add_argument("--seconds", type=float, default=None, help="run time (default: until Ctrl-C; 5 with --fast)")
    p.add_argument("--cruise", type=float, default=0.6, help="wheel duty for FORWARD, 0..1")
    return p.parse_args(argv)


def default_model(path):
    from qavoid.mlpq import MLPQ
    MLPQ(1, 4, hidden=(16,), seed=0).save(path)
    return path


def main(argv=None):
    args = parse_args(argv)
    seconds = 5.0 if args.fast and args.seconds is None else args.seconds
    if args.fast:
        GPIO = sim.install(clock=sim.VirtualClock())
    else:
        if args.sim:
            os.environ["QAVOID_GPIO"] = "sim"
        GPIO = pi.gpio()
    wiring = pi.Wiring()
    specs = [tuple(float(x) for x in s.split(",")) for s in args.sensor] or [(wiring.trig, wiring.echo, 0.0)]
    simulated = getattr(GPIO, "_sim", None)
    if simulated is not None and not simulated.board.devices:
        if len(specs) != 1:
            raise SystemExit("the built-in simulated car has one sensor; use python -m qavoid.pi.sim for more")
        pi.attach_sim_car(simulated.board, wiring)
    model = args.model or default_model(os.path.join(tempfile.mkdtemp(), "untrained.npz"))
    agent = pi.load_agent(model)
    sensors = [pi.HCSR04(GPIO, int(t), int(e)) for t, e, _ in specs]
    clock = pi.hcsr04.clock_for(GPIO)
    t0 = clock.now()
    runner = pi.PolicyRunner(GPIO, agent, sensors, wiring.motors(GPIO),
                             sensor_angles_deg=[a for _, _, a in specs], cruise=args.cruise,
                             log=lambda line: print(f"[{clock.now() - t0:7.3f} s] {line}", flush=True))
    summary = runner.run(seconds=seconds)       # motors stopped first on every way out
    try:
        applied = [h[3] for h in runner.history]
        counts = {name: sum(a == i for a in applied) for i, name in enumerate(pi.policy.ACTION_NAMES)}
        counts["vetoed"] = sum(a is None for a in applied)
        print(f"{summary.steps} steps ({summary.reason}); actions driven: "
              + ", ".join(f"{k} {v}" for k, v in counts.items()))
        print("shutdown: " + " -> ".join(runner.shutdown_log))
    except KeyboardInterrupt:       # a late second Ctrl-C: the car is already stopped and clean
        pass
    return summary.exit_status


if __name__ == "__main__":
    sys.exit(main())
