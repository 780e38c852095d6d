"""The cost of going through a Dask scheduler: the quick grid on local processes and on ``local:N``, side by side.

    python benchmarks/bench_cluster.py               # ReproduceConfig.quick(), 2 workers each way
    python benchmarks/bench_cluster.py --rounds 2    # A B, then B A: the best of each, less noise

Both ways train the same runs (qavoid.reproduce.run_grid, empty cache each time) with the same
number of single-threaded workers: ``jobs=N`` local processes, then ``scheduler="local:N"``, a
LocalCluster of N worker processes. The wall times include starting the workers (processes,
or the cluster), so the difference is what ``--scheduler`` costs on one machine. The script
also checks that both gave the same numbers. Needs the ``cluster`` extra.
"""
import argparse
import os
import re
import tempfile
import time

from qavoid.reproduce import ReproduceConfig, run_grid


def _numbers(results):
    """The runs' results without their times (keys ``*_s``), which differ from run to run."""
    return [{k: v for k, v in r.items() if not re.search(r"_s$", k)} for r in results]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="workers each way (default: all cores)")
    ap.add_argument("--rounds", type=int, default=1, help="rounds, each way once per round, alternating the order")
    args = ap.parse_args()
    config = ReproduceConfig.quick()
    ways = [("local processes", dict(jobs=args.workers)),
            (f"local:{args.workers} (Dask)", dict(scheduler=f"local:{args.workers}"))]
    timings, outcomes = {name: [] for name, _ in ways}, {}
    for round_ in range(args.rounds):
        for name, options in ways if round_ % 2 == 0 else ways[::-1]:  # a load that drifts hits both
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                results, stats = run_grid(config, tmp, log=lambda line: None, **options)
                timings[name].append(time.perf_counter() - t0)
                outcomes[name] = _numbers(results)
                cpu = sum(r["train_cpu_s"] + r["eval_cpu_s"] for r in results)
            print(f"  {name:<22} {timings[name][-1]:6.1f} s wall for {stats['total']} runs ({cpu:5.1f} CPU s in "
                  f"the runs), {len(stats['failed'])} failed")
    (local, dask), (t_local, t_dask) = outcomes.values(), (min(t) for t in timings.values())
    print(f"quick grid ({len(config.runs())} runs, {config.iterations:,} iterations each) on {args.workers} "
          f"worker(s), best of {args.rounds}: local processes {t_local:.1f} s, local:{args.workers} {t_dask:.1f} s, ratio "
          f"{t_dask / t_local:.2f}; identical numbers: {local == dask}")


if __name__ == "__main__":
    main()
