"""Measure qavoid.pi: real-time accuracy of an unmodified busy-loop script, StopGo reaction times, sim speed.

    python benchmarks/bench_pi.py [--readings 40]

1. The CamJam-style loop (tests/pi_scripts/hcsr04_loop.py) through ``python -m qavoid.pi.sim`` in
   real time at 150 cm: error statistics at normal priority and, where allowed, with SCHED_FIFO.
2. StopGo on a virtual clock: the delay from a sensor fault (at 50 random times) to the brakes,
   and from the box being removed to GO.
3. Speed: virtual seconds of StopGo simulated per real second.
4. The latching board: the cost of one pin write with and without the durable state file
   (``Board.persist``), measured alternately in one run.
Prints numbers; asserts nothing.
"""
import argparse
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import numpy as np

from qavoid import pi
from qavoid.pi import sim

ROOT = pathlib.Path(__file__).resolve().parent.parent
LOOP = ROOT / "tests" / "pi_scripts" / "hcsr04_loop.py"


def fifo():
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))


def loop_errors(n, preexec=None, d_cm=150.0):
    proc = subprocess.Popen([sys.executable, "-m", "qavoid.pi.sim", "--hcsr04",
                             f"trig=18,echo=24,distance_cm={d_cm}", str(LOOP)],
                            stdout=subprocess.PIPE, text=True, preexec_fn=preexec,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    values = []
    while len(values) < n:
        m = re.search(r"Measured Distance = ([\d.]+) cm", proc.stdout.readline())
        if m:
            values.append(float(m.group(1)))
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=10)
    return np.abs(np.array(values) - d_cm)


def report_errors(name, err):
    print(f"  {name:22s} n={len(err):3d}  median {np.median(err):6.2f} cm  p90 {np.percentile(err, 90):6.2f} cm"
          f"  max {err.max():7.2f} cm  within 2 cm: {np.mean(err <= 2.0) * 100:5.1f} %")


def fault_reaction(seed=0, n=50):
    rng = np.random.default_rng(seed)
    delays = []
    for t_fault in rng.uniform(0.5, 1.5, n):
        board = sim.Board(clock=sim.VirtualClock())
        sonar, bridge, car = pi.attach_sim_car(board, world=sim.Corridor(obstacles_m=[]))
        G = sim.make_gpio(board)
        w = pi.Wiring()
        board.clock.every(0.001, lambda now, t=t_fault: setattr(sonar, "fault", "no_echo") if now >= t else None)
        pi.StopGo(G, w.sensor(G), w.motors(G)).run(seconds=t_fault + 0.3)
        delays.append(next(t for t, m, _ in bridge.a.trace if m == "brake") - t_fault)
    return np.array(delays)


def resume_and_speed(seconds=30.0):
    board = sim.Board(clock=sim.VirtualClock())
    sonar, bridge, car = pi.attach_sim_car(board)
    G = sim.make_gpio(board)
    w = pi.Wiring()
    board.clock.every(0.01, lambda now: car.world.obstacles_m.clear() if now >= 5.0 else None)
    sg = pi.StopGo(G, w.sensor(G), w.motors(G))
    t0 = time.perf_counter()
    sg.run(seconds=seconds)
    wall = time.perf_counter() - t0
    go = [t for (t, _, s), (_, _, p) in zip(sg.history[1:], sg.history) if s == pi.GO and p != pi.GO]
    return go[-1] - 5.0, seconds / wall


def write_cost(persist, n=5000):
    """Microseconds per ``Board.write`` (a pin toggling), with the state kept in a file or not."""
    import tempfile
    board = sim.Board()
    board.set_function(17, 0)
    folder = tempfile.mkdtemp()
    if persist:
        board.persist(os.path.join(folder, "state.json"))
    t0 = time.perf_counter()
    for i in range(n):
        board.write(17, i & 1)
    dt = (time.perf_counter() - t0) / n * 1e6
    board.persist(None)
    return dt


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--readings", type=int, default=40)
    args = p.parse_args()
    print(f"1. busy-loop script, real time, 150 cm, {args.readings} readings (load average {os.getloadavg()[0]:.2f})")
    report_errors("normal priority", loop_errors(args.readings))
    try:
        report_errors("SCHED_FIFO", loop_errors(args.readings, preexec=fifo))
    except subprocess.SubprocessError as exc:
        print(f"  SCHED_FIFO not allowed here ({exc})")
    d = fault_reaction()
    print(f"2. fault -> brakes (50 random fault times): median {np.median(d) * 1e3:.1f} ms, "
          f"max {d.max() * 1e3:.1f} ms")
    resume, speed = resume_and_speed()
    print(f"   box removed -> GO: {resume * 1e3:.0f} ms (3 clear readings at the 60 ms cycle)")
    print(f"3. StopGo on a virtual clock: {speed:.0f} simulated seconds per real second")
    plain, durable = [], []
    for _ in range(5):                  # alternated: the host's load swings
        plain.append(write_cost(False))
        durable.append(write_cost(True))
    print(f"4. one pin write: {np.median(plain):.1f} us, {np.median(durable):.1f} us with the state "
          f"written at every change (medians of 5 alternated runs)")


if __name__ == "__main__":
    main()
