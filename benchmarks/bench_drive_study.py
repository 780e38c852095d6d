"""What the drive study adds to `qavoid reproduce`: the grid alone and the grid with the study, side by side.

    python benchmarks/bench_drive_study.py                       # --iterations 20000 --seeds 1
    python benchmarks/bench_drive_study.py --iterations 100000 --seeds 3   # the full grid, twice

Both runs use the same reduced grid, in this process's machine, one after the other, each into
its own fresh directory: first the paper's grid alone (``drive_study=False,
curve_points=0``: no progress-reward cells, no baselines, no greedy checks during training), then
the default (the drive study: Table 2's cells under ``reward="progress"``, the three baselines,
and ``curve_points`` greedy checks in Table 2's training runs). It prints the wall time and the CPU
time summed over the runs (the latter is what a shared machine cannot inflate much), and the
ratio of each. The budget: the study adds at most 35%.
"""
import argparse
import json
import os
import platform
import tempfile
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as in reproduce's workers

from qavoid.reproduce import ReproduceConfig, reproduce  # noqa: E402


def timed(config, jobs):
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        reproduce(config, out_dir=out, jobs=jobs, log=lambda *a: None)
        wall = time.perf_counter() - t
        with open(os.path.join(out, "results.json")) as f:
            runs = json.load(f)["runs"]
    cpu = sum(r["train_cpu_s"] + r["eval_cpu_s"] for r in runs)
    return wall, cpu, len(runs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=20_000)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    base = dict(iterations=args.iterations, seeds=args.seeds)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"{args.iterations:,} iterations, {args.seeds} seed(s), {args.jobs} jobs")
    grid = timed(ReproduceConfig(**base, drive_study=False, curve_points=0), args.jobs)
    study = timed(ReproduceConfig(**base), args.jobs)
    for name, (wall, cpu, n) in (("paper grid only", grid), ("with the drive study", study)):
        print(f"  {name:<22} {n:3d} runs  wall {wall:7.1f} s  CPU {cpu:7.1f} s")
    print(f"  the drive study adds {100 * (study[0] / grid[0] - 1):+.1f}% wall time, "
          f"{100 * (study[1] / grid[1] - 1):+.1f}% CPU time (budget: +35%)")


if __name__ == "__main__":
    main()
