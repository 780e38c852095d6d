"""Time the reproduction: one run of each agent kind (and MLP batch size), and the full grid's estimate.

    python benchmarks/bench_reproduce.py                 # full-size runs (100,000 iterations)
    python benchmarks/bench_reproduce.py --iterations 20000   # shorter runs, scaled up linearly

(Short runs underestimate the MLP: its first learning_starts = 1,000 transitions take no
learning step, a larger share of a short run.)

Each run is qavoid.reproduce.run_one, exactly what a grid worker does (train, save, evaluate
17,492 steps), measured in this process with one BLAS thread. The grid estimate adds the
measured CPU time of every run of ReproduceConfig() and divides by the number of workers,
assuming they scale perfectly (two workers on two cores); `--grid` instead runs the real
grid into a temporary directory and reports its wall time.
"""
import argparse
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as in reproduce's workers

import tempfile  # noqa: E402
import time  # noqa: E402

from qavoid.reproduce import ReproduceConfig, RunSpec, reproduce, run_one  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=100_000, help="training iterations per timed run")
    ap.add_argument("--eval-steps", type=int, default=17_492, help="evaluation steps per timed run")
    ap.add_argument("--sensors", type=int, default=7)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="workers for the grid estimate")
    ap.add_argument("--grid", action="store_true", help="also run the real full grid and time it")
    args = ap.parse_args()

    config = ReproduceConfig()
    scale = config.iterations / args.iterations
    runs = config.runs()
    # one timed run per kind of run in the grid: agent, MLP batch size and reward (the buffer
    # size and the seed change little of the cost); baselines are evaluated only
    kinds = sorted({(s.agent, s.batch_size, s.reward) for s in runs}, key=str)
    per_run = {}
    print(f"one run of each kind: {args.sensors} sensors, {args.iterations:,} iterations + {args.eval_steps:,} eval "
          f"steps{'' if scale == 1 else f' (training scaled x{scale:g} to {config.iterations:,} iterations)'}")
    with tempfile.TemporaryDirectory() as tmp:
        for agent, batch, reward in kinds:
            baseline = agent not in ("qtable", "mlpq")
            spec = RunSpec(agent=agent, sensors=args.sensors, seed=0, iterations=0 if baseline else args.iterations,
                           eval_steps=args.eval_steps, hidden=config.hidden if agent == "mlpq" else None,
                           batch_size=batch, buffer_size=50_000 if agent == "mlpq" else None,
                           world_options=(("reward", reward),) if reward != "paper" else ())
            result = run_one(spec, tmp)
            train_s, train_cpu = result.get("train_s", 0.0) * scale, result.get("train_cpu_s", 0.0) * scale
            per_run[(agent, batch, reward)] = train_cpu + result["eval_cpu_s"]
            per_it = f"({train_cpu / config.iterations * 1e6:6.1f} us/iteration)" if train_cpu else " " * 22
            print(f"  {spec.label():<40} train {train_s:7.1f} s wall, {train_cpu:7.1f} s CPU {per_it}  "
                  f"eval {result['eval_cpu_s']:5.1f} s CPU ({result['eval_cpu_s'] / args.eval_steps * 1e6:5.1f} us/step)")
    core_s = sum(per_run[(s.agent, s.batch_size, s.reward)] for s in runs)
    print(f"full grid: {len(runs)} runs, {core_s:7.0f} CPU seconds (greedy driving checks not counted) -> about "
          f"{core_s / args.jobs / 60:5.1f} min on {args.jobs} otherwise idle core(s) (aim: 30 min)")
    print("  (CPU time, not wall clock: on a shared machine the wall clock also counts other programs)")
    if args.grid:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            reproduce(config, tmp, jobs=args.jobs)
            print(f"full grid measured: {(time.perf_counter() - t0) / 60:.1f} min on {args.jobs} worker(s)")


if __name__ == "__main__":
    main()
