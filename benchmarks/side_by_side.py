"""World and geometry speed of two checkouts, measured in one run, turn about (prints a table).

Run ``python benchmarks/side_by_side.py BEFORE [AFTER]``: BEFORE and AFTER are folders
holding a ``qavoid`` package (AFTER defaults to this repository), e.g. a checkout made with
``git worktree add /tmp/before <commit>``. Each round runs both in fresh processes, in
alternating order, with the same measuring code (this file and ``bench_geometry.py``); a
figure is the best over the rounds, in CPU time (``time.process_time``), so that on a
shared machine waiting for a core is left out and the least disturbed round counts.
``--rounds`` sets the rounds (default 5), ``--quick`` shortens each.
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))

# name, unit, higher is better
FIGURES = [
    ("World.step train", "steps/s", True),
    ("World.step test", "steps/s", True),
    ("BatchWorld N=256 train", "car-steps/s", True),
    ("cast 1 car x 21 rays", "us", False),
    ("collide_boxes 1 car", "us", False),
    ("cast 256 cars x 21 rays", "us", False),
    ("cast_fan 256 cars x 17 rays", "us", False),
    ("collide_boxes 256 cars", "us", False),
]


def _cpu_rate(run, count, repeats):
    """Best over ``repeats`` of ``count`` / (CPU seconds of ``run()``)."""
    best = 0.0
    for _ in range(repeats):
        t = time.process_time()
        run()
        best = max(best, count / max(time.process_time() - t, 1e-9))
    return best


def measure(quick):
    """The figures of the ``qavoid`` on ``sys.path``, as a dict (run in a child process)."""
    import numpy as np

    import bench_geometry
    from qavoid import BatchWorld, World

    steps, calls, repeats = (3_000, 20, 2) if quick else (20_000, 100, 3)
    out = {}
    for layout in ("train", "test"):
        world = World(layout=layout, sensors=7, seed=0)
        actions = np.random.default_rng(0).integers(0, 4, steps).tolist()

        def drive():
            world.reset(seed=0)
            for a in actions:
                _, _, terminated, truncated, _ = world.step(a)
                if terminated or truncated:
                    world.reset()
        out[f"World.step {layout}"] = _cpu_rate(drive, steps, repeats)
    batch = BatchWorld(layout="train", sensors=7, n_cars=256, seed=0)
    batch_actions = np.random.default_rng(0).integers(0, 4, (calls, 256))

    def drive_batch():
        batch.reset(seed=0)
        for a in batch_actions:
            batch.step(a)
    out["BatchWorld N=256 train"] = _cpu_rate(drive_batch, calls * 256, repeats)
    g = bench_geometry.run(quick=quick)
    for name, key in (("cast 1 car x 21 rays", "cast_1x21_us"), ("collide_boxes 1 car", "collide_1_us"),
                      ("cast 256 cars x 21 rays", "cast_256x21_us"),
                      ("cast_fan 256 cars x 17 rays", "fan_256x17_us"),
                      ("collide_boxes 256 cars", "collide_256_us")):
        out[name] = g[key][1]                     # (wall, cpu): the CPU time
    out["max_abs_diff"] = g["max_abs_diff"]
    return out


def _child(folder, quick):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.path.abspath(folder), HERE]))
    code = (f"import json, sys; sys.path[:0] = [{os.path.abspath(folder)!r}, {HERE!r}]; "
            f"import side_by_side, qavoid; "
            f"assert qavoid.__file__.startswith({os.path.abspath(folder)!r}), qavoid.__file__; "
            f"print(json.dumps(side_by_side.measure({quick!r})))")
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=HERE, check=True,
                          capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", help="folder holding the qavoid package to compare against")
    parser.add_argument("after", nargs="?", default=os.path.dirname(HERE),
                        help="folder holding the qavoid package to measure (default: this repository)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    folders = {"before": args.before, "after": args.after}
    best = {"before": {}, "after": {}}
    for r in range(args.rounds):
        for side in (("before", "after") if r % 2 == 0 else ("after", "before")):
            got = _child(folders[side], args.quick)
            for name, unit, higher in FIGURES:
                old = best[side].get(name)
                best[side][name] = got[name] if old is None else (max if higher else min)(old, got[name])
            best[side]["max_abs_diff"] = max(best[side].get("max_abs_diff", 0.0), got["max_abs_diff"])
        print(f"round {r + 1}/{args.rounds} done", file=sys.stderr, flush=True)
    model = ""
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    print(f"machine: {model or platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"Python {platform.python_version()}; best of {args.rounds} rounds, CPU time")
    print(f"before: {os.path.abspath(args.before)}\nafter:  {os.path.abspath(args.after)}")
    print(f"{'figure':30s} {'before':>12s} {'after':>12s}  {'unit':12s} after/before speed")
    for name, unit, higher in FIGURES:
        b, a = best["before"][name], best["after"][name]
        speed = a / b if higher else b / a
        print(f"{name:30s} {b:12,.1f} {a:12,.1f}  {unit:12s} {100 * speed:5.0f}%")
    print(f"ray casts vs all-pairs, max |difference|: before {best['before']['max_abs_diff']:.1e} m, "
          f"after {best['after']['max_abs_diff']:.1e} m")


if __name__ == "__main__":
    main()
