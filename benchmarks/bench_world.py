"""Speed of the World: one car's step, N=256 cars' batched step, and ray casting (prints numbers).

Run ``python benchmarks/bench_world.py`` (``--quick`` for fewer repeats). Targets on the
2-core reference machine (issue "The urban World"): one car >= 20,000 steps/s, batched
>= 300,000 car-steps/s at N=256, and the grid-indexed ray cast >= 5x the all-pairs formula
on a ~700-segment town (that part is ``bench_geometry.py``, run from here too). With moving
obstacles (``traffic=10, pedestrians=10`` per car), the batched step should keep at least 50%
of the static batched step's car-steps/s; both are measured in the same run, alternately, per
second of wall time and per second of the process's CPU time (the fairer figure on a shared,
loaded machine). A pool of ``towns=16`` random towns should keep at least 90% of one random
town's batched car-steps/s (CPU time, alternately).

Actions are uniformly random, so cars crash often and the reset path is included.
"""

import argparse
import os
import platform
import sys
import time

import numpy as np

from qavoid import BatchWorld, World

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_geometry  # noqa: E402  (same folder)


def single_car_steps_per_s(steps, layout="train", sensors=7, repeats=3):
    world = World(layout=layout, sensors=sensors, seed=0)
    actions = np.random.default_rng(0).integers(0, 4, steps).tolist()
    best = 0.0
    for _ in range(repeats):
        world.reset(seed=0)
        t = time.perf_counter()
        for a in actions:
            _, _, terminated, truncated, _ = world.step(a)
            if terminated or truncated:
                world.reset()
        best = max(best, steps / (time.perf_counter() - t))
    return best


def batched_car_steps_per_s(calls, n_cars=256, layout="train", sensors=7, repeats=3, cpu=False, **options):
    """Best car-steps per second of wall time (``cpu=True``: of this process's CPU time)."""
    world = BatchWorld(layout=layout, sensors=sensors, n_cars=n_cars, seed=0, **options)
    actions = np.random.default_rng(0).integers(0, 4, (calls, n_cars))
    clock = time.process_time if cpu else time.perf_counter
    best = 0.0
    for _ in range(repeats):
        world.reset(seed=0)
        t = clock()
        for a in actions:
            world.step(a)
        best = max(best, calls * n_cars / (clock() - t))
    return best


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    steps, calls = (3_000, 30) if args.quick else (30_000, 300)
    print(f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    for layout in ("train", "test"):
        s = single_car_steps_per_s(steps, layout)
        b = batched_car_steps_per_s(calls, 256, layout)
        print(f"{layout:5s}: World.step one car {s:10,.0f} steps/s (target 20,000)   "
              f"BatchWorld N=256 {b:10,.0f} car-steps/s (target 300,000)")
    # static and traffic steps alternately, five times, the best of each kept, so the shared
    # machine's load hits both alike; CPU time as well as wall time, since on a loaded machine
    # wall time also counts the waits
    for clock, cpu in (("wall", False), ("CPU", True)):
        static, moving = [], []
        for _ in range(5):
            static.append(batched_car_steps_per_s(calls, 256, "train", repeats=1, cpu=cpu))
            moving.append(batched_car_steps_per_s(calls, 256, "train", repeats=1, cpu=cpu,
                                                  traffic=10, pedestrians=10))
        print(f"train: BatchWorld N=256 static {max(static):10,.0f} car-steps per {clock} s, with "
              f"traffic=10, pedestrians=10 {max(moving):10,.0f}: {100 * max(moving) / max(static):.0f}% "
              f"(target 50%)")
    # a pool of 16 random towns against one (layout seeds 0-15 against 0): each car in its own
    # town, one merged Scene; target: at least 90% of the one town's car-steps/s
    one, pool = [], []
    for _ in range(5):
        one.append(batched_car_steps_per_s(calls, 256, "random", repeats=1, cpu=True, towns=1))
        pool.append(batched_car_steps_per_s(calls, 256, "random", repeats=1, cpu=True, towns=16))
    print(f"random: BatchWorld N=256 towns=1 {max(one):10,.0f} car-steps per CPU s, towns=16 "
          f"{max(pool):10,.0f}: {100 * max(pool) / max(one):.0f}% (target 90%)")
    print("ray casting (bench_geometry):")
    bench_geometry.print_report(bench_geometry.run(quick=args.quick))


if __name__ == "__main__":
    main()
