"""Reproduce the paper's experiment: Table 1's grid, trained in worker processes, cached, reported.

``python -m qavoid reproduce`` (or :func:`reproduce`) trains every run of the grid, both
agents x 3/5/7 sensors and, for the MLP agent, Table 1's batch sizes and replay buffers,
over several seeds, evaluates each on the test layout as section 3.3 does, and writes:

==================  ===================================================================
``report.md``       Table 2 beside the paper's, the full grid, the settings, the deviations
``fig4.png``        moving-average training loss for 3/5/7 sensors and a zoom (Fig. 4)
``best_agent.gif``  the best agent driving the test layout; ``frames/*.png`` its frames
``results.json``    every number of every run
``runs/``           the cache: ``<key>.json`` (numbers and loss curve) and ``<key>.npz`` (model)
==================  ===================================================================

A run's ``key`` is a hash of everything that decides its outcome: its grid settings, the
agent's full hyperparameters (defaults included) and the World's options. A run whose
``runs/<key>.json`` exists is not trained again, so an interrupted grid resumes where it
stopped, and changing an agent default retrains only what it affects.

The grid's settings and each run's key are :mod:`qavoid.experiment`'s, the checks of a cached
run :mod:`qavoid.run_cache`'s (their names are importable from here too); the summaries and
report :mod:`qavoid.results`' and :mod:`qavoid.report`'s.
"""
import math
import contextlib
import os
import re
import sys
import time

import numpy as np

from qavoid.experiment import CACHE_VERSION, ReproduceConfig, RunSpec, parse_world_options  # noqa: F401
from qavoid.report import write_report
from qavoid.results import PAPER_TABLE2, best_result, grid_checks
from qavoid.run_cache import check_record, load_cached, write_json  # noqa: F401


# ---- one run --------------------------------------------------------------------------------

def make_agent(spec, world, **mlpq_fields):
    """The agent of ``spec`` for ``world``, with the agent's defaults and the grid's settings.

    The MLP is the paper's grid's: :class:`~qavoid.mlpq.MLPQConfig`'s defaults on the World's
    reward scale (not :meth:`MLPQ.for_world`'s driver recipe, which Table 2 does not use), with
    ``mlpq_fields`` (the CLI's hyperparameter options) on top.
    """
    if spec.agent == "mlpq":
        from qavoid.mlpq import MLPQ, WORLD_REWARD_SCALE

        fields = {"reward_scale": WORLD_REWARD_SCALE, **mlpq_fields}
        return MLPQ(world.obs_dim, world.n_actions, hidden=spec.hidden, batch_size=spec.batch_size,
                    buffer_size=spec.buffer_size, seed=spec.seed, **fields)
    if spec.agent == "qtable":
        from qavoid.qtable import QTable

        return QTable.for_world(world, seed=spec.seed)
    from qavoid.policies import BASELINES

    if spec.agent in BASELINES:
        return BASELINES[spec.agent].for_world(world)
    raise ValueError(f"agent must be 'qtable', 'mlpq' or a baseline {sorted(BASELINES)}, got {spec.agent!r}")


def loss_curve(loss, bin_size):
    """Mean of the finite losses in consecutive bins: ``(iterations,)`` -> ``(ceil(iterations / bin_size),)``.

    Bins without any learning step (before ``learning_starts``) are NaN. This is what the
    cache stores instead of all 100,000 per-iteration values.
    """
    loss = np.asarray(loss, dtype=np.float64)
    n = -(-len(loss) // bin_size)
    padded = np.full(n * bin_size, np.nan)
    padded[:len(loss)] = loss
    blocks = padded.reshape(n, bin_size)
    finite = np.isfinite(blocks)
    counts = finite.sum(axis=1)
    sums = np.where(finite, blocks, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def run_one(spec, runs_dir):
    """Train, save and evaluate one run; write ``runs_dir/<key>.json`` and ``<key>.npz``; return the result."""
    from qavoid.evaluation import evaluate
    from qavoid.training import train
    from qavoid.world import World

    key = spec.key()
    options = dict(spec.world_options)
    world = World(layout=spec.train_layout, sensors=spec.sensors, seed=spec.seed, **options)
    agent = make_agent(spec, world)
    t0, c0 = time.perf_counter(), time.process_time()
    model_path, history, curve = None, None, {}
    if not spec.is_baseline:
        checks = {} if spec.curve_every is None else dict(
            curve_every=spec.curve_every, curve_steps=min(1_000, spec.eval_steps),
            curve_world=World(layout=spec.test_layout, sensors=spec.sensors, seed=spec.eval_seed, **options))
        history = train(agent, world, spec.iterations, seed=spec.seed, progress=False, **checks)
        model_path = os.path.join(runs_dir, f"{key}.npz")
        agent.save(model_path)
        curve = {name[len("curve_"):]: getattr(history, name).tolist()
                 for name in ("curve_iteration", "curve_crashes_per_km", "curve_net_km_per_1000",
                              "curve_reverse_share", "curve_cells_visited")}
    train_s, train_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    report = evaluate(agent, World(layout=spec.test_layout, sensors=spec.sensors, seed=spec.eval_seed, **options),
                      steps=spec.eval_steps)
    eval_s, eval_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    bin_size = max(1, spec.iterations // 1000)
    losses = loss_curve(np.abs(history.loss), bin_size) if history is not None else []
    result = {
        "key": key, "label": spec.label(), "spec": spec.settings()["run"], "settings": spec.settings(),
        "report": report.to_dict(), "train_s": train_s, "eval_s": eval_s,
        "train_cpu_s": train_cpu_s, "eval_cpu_s": eval_cpu_s,
        "train_crashes": int(history.crashes.sum()) if history is not None else 0,
        "train_episodes": int(len(history.episode_return)) if history is not None else 0,
        "loss_bin": bin_size, "loss_curve": [None if not math.isfinite(v) else float(v) for v in losses],
        "drive_curve": curve, "model": None if model_path is None else os.path.basename(model_path),
    }
    write_json(os.path.join(runs_dir, f"{key}.json"), result)
    return result

def run_reporting_errors(args):
    """A worker's task: :func:`run_one` of ``args = (spec, runs_dir)``, as ``(result, None)``, or
    ``(None, message)`` naming the run and the exception when it raised."""
    spec, runs_dir = args
    try:
        return run_one(spec, runs_dir), None
    except Exception as exc:  # report and go on: one broken run must not lose the grid
        return None, f"{spec.label()}: {type(exc).__name__}: {exc}"


# The small matrix products here gain nothing from BLAS threads, and BLAS threads in several
# processes on few cores slow learning down 10x or worse: workers run single-threaded.
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def single_threaded_workers():
    """The BLAS thread variables set to 1 while worker processes start (their numpy reads them at
    import), the caller's values put back after."""
    saved = {v: os.environ.get(v) for v in _THREAD_VARS}
    os.environ.update({v: "1" for v in _THREAD_VARS})
    try:
        yield
    finally:
        for v, value in saved.items():
            if value is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = value


# ---- the grid ----------------------------------------------------------------------------

def run_grid(config, out_dir, jobs=None, log=print, scheduler=None):
    """Run every run of ``config`` not yet cached in ``out_dir/runs``; return ``(results, stats)``.

    ``jobs`` worker processes (default ``os.cpu_count()``; 1 runs in this process), or, with
    ``scheduler`` (a dask scheduler's address or ``"local:N"``), the workers of that Dask
    cluster (:mod:`qavoid.cluster`). ``log`` receives one progress line per finished run.
    ``stats`` holds ``total``, ``cached``, ``trained``, ``failed`` (a list of messages),
    ``wall_s``, ``jobs`` (workers) and ``scheduler``.
    """
    if scheduler is not None:
        from qavoid.cluster import check_scheduler, parse_scheduler

        parse_scheduler(scheduler)  # a bad address fails now, not after the cache is read
        if jobs is not None:
            raise ValueError(f"jobs sets local worker processes and cannot go with scheduler {scheduler!r} "
                             f"(the cluster's workers run the grid), got jobs={jobs!r}")
        check_scheduler(scheduler)  # so does one where no Dask scheduler answers: in seconds
    from qavoid import checks

    jobs = checks.integer("jobs", (os.cpu_count() or 1) if jobs is None else jobs, 1)
    runs_dir = os.path.join(out_dir, "runs")
    os.makedirs(runs_dir, exist_ok=True)
    specs = config.runs()
    results, pending = {}, []
    for spec in specs:
        key = spec.key()
        cached = load_cached(runs_dir, spec, log)
        if cached is not None:
            results[key] = cached
        else:
            pending.append(spec)
    n_cached = len(results)
    where = f"on {min(jobs, max(1, len(pending)))} worker(s)" if scheduler is None else f"through {scheduler}"
    log(f"[reproduce] {len(specs)} runs: {n_cached} cached (skipped), {len(pending)} to train {where}")
    pending.sort(key=lambda s: -s.cost())  # slowest first: the last minutes are not one long run
    failed = []
    t0 = time.perf_counter()
    total_cost = sum(s.cost() for s in pending) or 1.0
    done_cost = 0.0
    cost_of = {s.label(): s.cost() for s in pending}

    def finished(i, result, error):
        nonlocal done_cost
        elapsed = time.perf_counter() - t0
        if error is not None:
            failed.append(error)
            log(f"[reproduce] {i:>3}/{len(pending)} FAILED {error}")
            return
        results[result["key"]] = result
        done_cost += cost_of.get(result["label"], 0.0)
        eta = elapsed * (total_cost - done_cost) / max(done_cost, 1e-9)
        log(progress_line(i, len(pending), result, elapsed, eta))

    if pending and scheduler is not None:
        from qavoid.cluster import run_on_cluster

        jobs = run_on_cluster(pending, runs_dir, scheduler, finished, log)
    elif scheduler is not None:
        jobs = 0  # everything was cached: no cluster was needed
    elif pending and jobs == 1:
        for i, spec in enumerate(pending, 1):
            finished(i, *run_reporting_errors((spec, runs_dir)))
    elif pending:
        import multiprocessing

        with single_threaded_workers():
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(min(jobs, len(pending))) as pool:
                tasks = [(spec, runs_dir) for spec in pending]
                for i, (result, error) in enumerate(pool.imap_unordered(run_reporting_errors, tasks), 1):
                    finished(i, result, error)
    ordered = [results[s.key()] for s in specs if s.key() in results]
    stats = {"total": len(specs), "cached": n_cached, "trained": len(pending) - len(failed),
             "failed": failed, "wall_s": time.perf_counter() - t0, "jobs": jobs,
             "scheduler": scheduler}
    return ordered, stats


#: a line of :func:`progress_line`, its groups: i, n, the label (padded to 41), elapsed and eta (whole seconds)
PROGRESS_LINE = re.compile(r"^\[reproduce\]\s+(\d+)/(\d+) (.{41}) crashes .*\| elapsed\s+(\d+) s, eta\s+(\d+) s$")


def progress_line(i, n, result, elapsed, eta):
    """The line :func:`run_grid` logs when the ``i``-th of ``n`` runs to train finishes: the run's
    test ``Report`` in brief (crashes, net km, reversing, cells, F1), its training time, and the
    grid's ``elapsed`` seconds and estimate ``eta`` of the seconds left."""
    r = result["report"]
    return (f"[reproduce] {i:>3}/{n} {result['label']:<41} crashes {r['crashes']:>5}  "
            f"net {r['net_forward_km']:6.2f} km  reversing {100 * r['reverse_share']:3.0f}%  "
            f"cells {r['cells_visited']:>3}  F1 {r['f1']:.4f}  train {result['train_s']:6.1f} s  "
            f"| elapsed {elapsed:6.0f} s, eta {eta:5.0f} s")


# ---- the whole job --------------------------------------------------------------------------

def run_finished(config, out_dir, jobs=None, log=print, scheduler=None):
    """:func:`run_grid` into ``out_dir`` (made if missing); ``RuntimeError`` if no run finished.

    What :func:`reproduce` and :func:`qavoid.traffic_study.traffic_study` write their reports from.
    """
    os.makedirs(out_dir, exist_ok=True)
    results, stats = run_grid(config, out_dir, jobs=jobs, log=log, scheduler=scheduler)
    if not results:
        raise RuntimeError(f"no run finished; failures: {stats['failed']}")
    return results, stats


def reproduce(config=None, out_dir="qavoid-results", jobs=None, log=print, scheduler=None):
    """Run the grid (cached), then write report.md, fig4.png, drive_curves.png, the GIF, PNG frames, results.json.

    ``jobs`` and ``scheduler`` choose where the runs train, as in :func:`run_grid`.

    Returns a dict with the paths written, ``stats`` from :func:`run_grid`, the summary rows
    and the best run.
    """
    from qavoid import figures

    config = ReproduceConfig() if config is None else config
    t0 = time.perf_counter()
    results, stats = run_finished(config, out_dir, jobs=jobs, log=log, scheduler=scheduler)
    rows, checks, drive = grid_checks(results, config)
    best = best_result(results)
    paths = {"report": os.path.join(out_dir, "report.md"), "fig4": os.path.join(out_dir, "fig4.png"),
             "gif": os.path.join(out_dir, "best_agent.gif"), "frames": os.path.join(out_dir, "frames"),
             "results": os.path.join(out_dir, "results.json")}
    with output_lock(out_dir):  # several runs into one folder write their sets one after another
        figures.fig4(results, config, paths["fig4"])
        frame_files = figures.best_agent_animation(best, config, out_dir, paths["gif"], paths["frames"])
        stats["total_s"] = time.perf_counter() - t0
        paths["drive_curves"] = os.path.join(out_dir, "drive_curves.png")
        figures.drive_curves(results, config, paths["drive_curves"])
        write_report(paths["report"], config, rows, results, best, stats, checks, frame_files, drive)
        write_json(paths["results"], {
            "config": config.to_dict(), "paper_table2": {f"{a}_{s}": v for (a, s), v in PAPER_TABLE2.items()},
            "summary": rows, "best": best["key"], "targets": [{"check": t, "passed": bool(p)} for t, p in checks],
            "drive_checks": [{"check": t, "passed": bool(p)} for t, p in drive],
            "stats": stats, "runs": results})
    log(f"[reproduce] wrote {out_dir}: report.md, fig4.png, drive_curves.png, best_agent.gif, "
        f"{len(frame_files)} PNG frames, results.json ({stats['cached']} of {stats['total']} runs "
        f"cached, {stats['trained']} trained, {len(stats['failed'])} failed, {stats['total_s']:.1f} s)")
    return {"paths": paths, "stats": stats, "rows": rows, "best": best, "targets": checks, "drive_checks": drive}


#: The lock file in an output folder: held while a run writes its report, figures and frames.
OUTPUT_LOCK = ".qavoid-output.lock"


def output_lock(out_dir):
    """An exclusive lock on ``out_dir`` for writing the outputs (:func:`qavoid.atomic.exclusive`).

    Every file is written atomically anyway; the lock makes the set consistent: with several
    runs into one ``--out``, report.md, the figures, the GIF and ``frames/`` all come from the
    same run (the last to finish), never a mix.
    """
    from qavoid.atomic import exclusive

    return exclusive(os.path.join(out_dir, OUTPUT_LOCK))


def log_stderr(line):
    """Progress printer for the CLI: one line to stderr, flushed."""
    print(line, file=sys.stderr, flush=True)
