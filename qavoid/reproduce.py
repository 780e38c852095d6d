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
"""
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

CACHE_VERSION = 1  # bump when the meaning of a cached result changes

#: The paper's Table 2 (section 3.3): (agent, sensors) -> counts and scores over 17,492 test steps.
#: The MLP rows are "Hidden layer [256], Batch Size = 100". Note the paper's own accounting:
#: for Q-learning TP + FP = 17,492 and FN comes on top; for the MLP rows the sums vary
#: (17,487 + 46, 17,492 + 32, 17,494 + 4), so the paper's 17,492 is not a partition of its steps.
PAPER_TABLE2 = {
    ("qtable", 3): {"tp": 17131, "fp": 361, "fn": 399, "precision": 0.9793, "recall": 0.9772, "f1": 0.9782},
    ("qtable", 5): {"tp": 17268, "fp": 224, "fn": 227, "precision": 0.9871, "recall": 0.9870, "f1": 0.9871},
    ("qtable", 7): {"tp": 17330, "fp": 162, "fn": 171, "precision": 0.9907, "recall": 0.9902, "f1": 0.9904},
    ("mlpq", 3): {"tp": 17451, "fp": 36, "fn": 46, "precision": 0.9979, "recall": 0.9973, "f1": 0.9976},
    ("mlpq", 5): {"tp": 17462, "fp": 30, "fn": 32, "precision": 0.9982, "recall": 0.9981, "f1": 0.9982},
    ("mlpq", 7): {"tp": 17486, "fp": 8, "fn": 4, "precision": 0.9995, "recall": 0.9996, "f1": 0.9995},
}
PAPER_EVAL_STEPS = 17_492

AGENT_NAMES = {"qtable": "Q-learning (table)", "mlpq": "Q-learning with MLP"}


@dataclass(frozen=True)
class ReproduceConfig:
    """Settings of the experiment grid (the CLI's ``reproduce`` options are these fields)."""

    iterations: int = field(default=100_000, metadata={"help": "training iterations (car transitions) per run; Table 1: 100,000"})
    seeds: int = field(default=3, metadata={"help": "seeds per grid cell (0..seeds-1); results give mean and spread"})
    sensors: tuple = field(default=(3, 5, 7), metadata={"help": "sensor counts (Table 1: 3, 5, 7)"})
    hidden: tuple = field(default=(256,), metadata={"help": "MLP hidden layer widths (Table 1: [256])"})
    batch_sizes: tuple = field(default=(40, 100, 400), metadata={"help": "MLP minibatch sizes (Table 1: 40, 100, 400)"})
    buffer_sizes: tuple = field(default=(10_000, 50_000), metadata={"help": "replay buffer sizes (Table 1: 10,000, 50,000)"})
    eval_steps: int = field(default=17_492, metadata={"help": "test steps per evaluation (Table 2: 17,492)"})
    eval_seed: int = field(default=1, metadata={"help": "seed of the test World"})
    train_layout: str = field(default="train", metadata={"help": "layout trained on (the paper's Fig. 3)"})
    test_layout: str = field(default="test", metadata={"help": "layout evaluated on (the paper's Fig. 5)"})
    table2_batch_size: int = field(default=100, metadata={"help": "MLP batch size of the Table 2 rows (paper: 100)"})
    table2_buffer_size: int = field(default=50_000, metadata={"help": "MLP buffer of the Table 2 rows (paper: not stated)"})
    gif_steps: int = field(default=300, metadata={"help": "steps of the best agent recorded in the GIF"})
    world_options: tuple = field(default=(), metadata={
        "help": "World options NAME=VALUE for training and test Worlds, e.g. reward_reverse=0 (default: none)"})

    def __post_init__(self):
        ints = ("iterations", "seeds", "eval_steps", "gif_steps", "table2_batch_size", "table2_buffer_size")
        for name in ints:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        for name in ("sensors", "hidden", "batch_sizes", "buffer_sizes"):  # world_options: below
            v = tuple(getattr(self, name))
            if not v or any(isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < 1 for x in v):
                raise ValueError(f"{name} must be a non-empty sequence of integers >= 1, got {v!r}")
            object.__setattr__(self, name, tuple(int(x) for x in v))
        object.__setattr__(self, "world_options", parse_world_options(self.world_options))
        bad = [s for s in self.sensors if s not in (3, 5, 7)]
        if bad:
            raise ValueError(f"sensors must be chosen from 3, 5, 7, got {self.sensors!r}")
        if self.table2_batch_size not in self.batch_sizes or self.table2_buffer_size not in self.buffer_sizes:
            raise ValueError(f"table2_batch_size {self.table2_batch_size} and table2_buffer_size "
                             f"{self.table2_buffer_size} must be in batch_sizes {self.batch_sizes} and "
                             f"buffer_sizes {self.buffer_sizes}")

    @classmethod
    def quick(cls, **overrides):
        """A small grid that finishes in well under a minute on two cores (a smoke test, not results)."""
        settings = dict(iterations=3_000, seeds=2, batch_sizes=(100,), buffer_sizes=(50_000,),
                        eval_steps=2_000, gif_steps=60)
        settings.update(overrides)
        return cls(**settings)

    def runs(self):
        """Every :class:`RunSpec` of the grid: QTable per sensors x seed, MLPQ per sensors x batch x buffer x seed."""
        specs = []
        for sensors in self.sensors:
            for seed in range(self.seeds):
                common = dict(sensors=sensors, seed=seed, iterations=self.iterations,
                              train_layout=self.train_layout, test_layout=self.test_layout,
                              eval_steps=self.eval_steps, eval_seed=self.eval_seed,
                              world_options=self.world_options)
                specs.append(RunSpec(agent="qtable", **common))
                for batch in self.batch_sizes:
                    for buffer in self.buffer_sizes:
                        specs.append(RunSpec(agent="mlpq", hidden=self.hidden, batch_size=batch,
                                             buffer_size=buffer, **common))
        return specs

    def to_dict(self):
        """The fields as a JSON-able dict."""
        d = dataclasses.asdict(self)
        d["world_options"] = dict(self.world_options)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


@dataclass(frozen=True)
class RunSpec:
    """One training run and its evaluation. MLP fields are ``None`` for the Q-table."""

    agent: str
    sensors: int
    seed: int
    iterations: int
    train_layout: str = "train"
    test_layout: str = "test"
    eval_steps: int = 17_492
    eval_seed: int = 1
    hidden: tuple = None
    batch_size: int = None
    buffer_size: int = None
    world_options: tuple = ()  # ((name, value), ...) for World(**options)

    def label(self):
        """Short text naming the run, e.g. ``mlpq s7 b100 buf50000 seed0``."""
        if self.agent == "mlpq":
            return f"mlpq   s{self.sensors} b{self.batch_size} buf{self.buffer_size} seed{self.seed}"
        return f"qtable s{self.sensors} seed{self.seed}"

    def agent_settings(self):
        """The agent's full hyperparameters, the agent's own defaults filled in (JSON-able)."""
        if self.agent == "mlpq":
            from qavoid.mlpq import MLPQConfig

            return MLPQConfig(hidden=self.hidden, batch_size=self.batch_size, buffer_size=self.buffer_size,
                              seed=self.seed).to_dict()
        import inspect

        from qavoid.qtable import DEFAULT_EDGES_M, QTable

        params = inspect.signature(QTable.__init__).parameters
        settings = {name: p.default for name, p in params.items()
                    if p.default is not inspect.Parameter.empty and name not in ("discretiser", "seed")}
        settings.update(bins=list(DEFAULT_EDGES_M), seed=self.seed)
        return settings

    def settings(self):
        """Everything that decides the run's outcome, as a JSON-able dict (what :meth:`key` hashes)."""
        from qavoid.world import DEFAULT_OPTIONS

        spec = dataclasses.asdict(self)
        spec["hidden"] = None if self.hidden is None else list(self.hidden)
        # omitted when empty, so that runs with the World's defaults keep the keys they had
        # before this field existed
        spec["world_options"] = dict(self.world_options)
        if not self.world_options:
            del spec["world_options"]
        return {"cache_version": CACHE_VERSION, "run": spec, "agent": self.agent_settings(),
                "world": dict(DEFAULT_OPTIONS)}

    def key(self):
        """16 hex digits of the SHA-256 of :meth:`settings`: the run's cache file name."""
        text = json.dumps(self.settings(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def cost(self):
        """Rough relative run time, to start the slowest runs first (learning steps dominate)."""
        per_step = 1.0 if self.agent == "qtable" else 2.0 + self.batch_size / 60
        return self.iterations * per_step


def parse_world_options(options):
    """World options as a sorted tuple of ``(name, value)``, from ``"name=value"`` strings or pairs.

    Values are read as numbers where they look like numbers. Unknown names raise ValueError
    (the World's own list of options is the reference).
    """
    from qavoid.world import DEFAULT_OPTIONS

    if isinstance(options, dict):
        options = tuple(options.items())
    pairs = []
    for item in options:
        if isinstance(item, str):
            name, sep, text = item.partition("=")
            if not sep or not name:
                raise ValueError(f"world option must look like NAME=VALUE, got {item!r}")
            try:
                value = int(text)
            except ValueError:
                try:
                    value = float(text)
                except ValueError:
                    value = text
        else:
            name, value = item
        if name not in DEFAULT_OPTIONS:
            raise ValueError(f"unknown World option {name!r}; valid options are {sorted(DEFAULT_OPTIONS)}")
        pairs.append((name, value))
    return tuple(sorted(pairs))


# ---- one run --------------------------------------------------------------------------------

def make_agent(spec, world):
    """The agent of ``spec`` for ``world``, with the agent's defaults and the grid's settings."""
    if spec.agent == "mlpq":
        from qavoid.mlpq import MLPQ

        return MLPQ(world.obs_dim, world.n_actions, hidden=spec.hidden, batch_size=spec.batch_size,
                    buffer_size=spec.buffer_size, seed=spec.seed)
    if spec.agent == "qtable":
        from qavoid.qtable import QTable

        return QTable.for_world(world, seed=spec.seed)
    raise ValueError(f"agent must be 'qtable' or 'mlpq', got {spec.agent!r}")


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
    history = train(agent, world, spec.iterations, seed=spec.seed, progress=False)
    train_s, train_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    model_path = os.path.join(runs_dir, f"{key}.npz")
    agent.save(model_path)
    t0, c0 = time.perf_counter(), time.process_time()
    report = evaluate(agent, World(layout=spec.test_layout, sensors=spec.sensors, seed=spec.eval_seed, **options),
                      steps=spec.eval_steps)
    eval_s, eval_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    bin_size = max(1, spec.iterations // 1000)
    curve = loss_curve(np.abs(history.loss), bin_size)
    result = {
        "key": key, "label": spec.label(), "spec": spec.settings()["run"], "settings": spec.settings(),
        "report": report.to_dict(), "train_s": train_s, "eval_s": eval_s,
        "train_cpu_s": train_cpu_s, "eval_cpu_s": eval_cpu_s,
        "train_crashes": int(history.crashes.sum()), "train_episodes": int(len(history.episode_return)),
        "loss_bin": bin_size, "loss_curve": [None if not math.isfinite(v) else float(v) for v in curve],
        "model": os.path.basename(model_path),
    }
    _write_json(os.path.join(runs_dir, f"{key}.json"), result)
    return result


def _write_json(path, data):
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, sort_keys=True)
    os.replace(tmp, path)  # atomic: a half-written result never looks cached


def _load_cached(path):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None  # missing or unreadable: train it again


def _worker(args):
    spec, runs_dir = args
    try:
        return run_one(spec, runs_dir), None
    except Exception as exc:  # report and go on: one broken run must not lose the grid
        return None, f"{spec.label()}: {type(exc).__name__}: {exc}"


# The small matrix products here gain nothing from BLAS threads, and BLAS threads in several
# processes on few cores slow learning down 10x or worse: workers run single-threaded.
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


# ---- the grid ----------------------------------------------------------------------------

def run_grid(config, out_dir, jobs=None, log=print):
    """Run every run of ``config`` not yet cached in ``out_dir/runs``; return ``(results, stats)``.

    ``jobs`` worker processes (default ``os.cpu_count()``; 1 runs in this process). ``log``
    receives one progress line per finished run. ``stats`` holds ``total``, ``cached``,
    ``trained``, ``failed`` (a list of messages) and ``wall_s``.
    """
    jobs = (os.cpu_count() or 1) if jobs is None else jobs
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    runs_dir = os.path.join(out_dir, "runs")
    os.makedirs(runs_dir, exist_ok=True)
    specs = config.runs()
    results, pending = {}, []
    for spec in specs:
        key = spec.key()
        cached = _load_cached(os.path.join(runs_dir, f"{key}.json"))
        if cached is not None and os.path.exists(os.path.join(runs_dir, f"{key}.npz")):
            results[key] = cached
        else:
            pending.append(spec)
    n_cached = len(results)
    log(f"[reproduce] {len(specs)} runs: {n_cached} cached (skipped), {len(pending)} to train "
        f"on {min(jobs, max(1, len(pending)))} worker(s)")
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
        r = result["report"]
        log(f"[reproduce] {i:>3}/{len(pending)} {result['label']:<32} crashes {r['crashes']:>5}  "
            f"F1 {r['f1']:.4f}  train {result['train_s']:6.1f} s  | elapsed {elapsed:6.0f} s, "
            f"eta {eta:5.0f} s")

    if pending and jobs == 1:
        for i, spec in enumerate(pending, 1):
            finished(i, *_worker((spec, runs_dir)))
    elif pending:
        import multiprocessing

        saved = {v: os.environ.get(v) for v in _THREAD_VARS}
        os.environ.update({v: "1" for v in _THREAD_VARS})  # read by workers' numpy at import
        try:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(min(jobs, len(pending))) as pool:
                tasks = [(spec, runs_dir) for spec in pending]
                for i, (result, error) in enumerate(pool.imap_unordered(_worker, tasks), 1):
                    finished(i, result, error)
        finally:
            for v, value in saved.items():
                if value is None:
                    os.environ.pop(v, None)
                else:
                    os.environ[v] = value
    ordered = [results[s.key()] for s in specs if s.key() in results]
    stats = {"total": len(specs), "cached": n_cached, "trained": len(pending) - len(failed),
             "failed": failed, "wall_s": time.perf_counter() - t0, "jobs": jobs}
    return ordered, stats


# ---- summaries --------------------------------------------------------------------------------

SCORES = ("tp", "fp", "fn", "precision", "recall", "f1", "crashes", "crashes_per_km", "reverse_share",
          "net_forward_km")


def summarise(results, config):
    """Group results by grid cell; mean, standard deviation and n over seeds of every score.

    Returns a list of dicts with ``agent, sensors, hidden, batch_size, buffer_size, n,
    seeds`` and, per score in :data:`SCORES` plus ``train_s``, ``<score>_mean`` and
    ``<score>_std`` (sample standard deviation, ddof=1; 0.0 with a single seed).
    """
    cells = {}
    for r in results:
        s = r["spec"]
        cell = (s["agent"], s["sensors"], tuple(s["hidden"] or ()), s["batch_size"], s["buffer_size"])
        cells.setdefault(cell, []).append(r)
    rows = []
    for (agent, sensors, hidden, batch, buffer), rs in sorted(cells.items(), key=lambda kv: _cell_order(kv[0])):
        row = {"agent": agent, "sensors": sensors, "hidden": list(hidden) or None, "batch_size": batch,
               "buffer_size": buffer, "n": len(rs), "seeds": sorted(r["spec"]["seed"] for r in rs)}
        for name in SCORES + ("train_s",):
            values = np.array([r["report"][name] if name in r["report"] else r[name] for r in rs], dtype=float)
            row[f"{name}_mean"] = float(values.mean())
            row[f"{name}_std"] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
        rows.append(row)
    return rows


def _cell_order(cell):
    agent, sensors, hidden, batch, buffer = cell
    return (agent != "qtable", sensors, batch or 0, buffer or 0)


def table2_rows(rows, config):
    """The Table 2 cells: QTable per sensors, MLPQ at the Table 2 batch and buffer, per sensors."""
    out = []
    for row in rows:
        if row["agent"] == "qtable" or (row["batch_size"] == config.table2_batch_size
                                        and row["buffer_size"] == config.table2_buffer_size):
            out.append(row)
    return out


def best_result(results):
    """The run with the fewest test crashes among those that really drive; None without results.

    "Really drive" means reversing on at most a quarter of the steps, so at least half the
    distance is net forward progress: a car shuffling on the spot crashes least of all and
    would otherwise win. If no run qualifies, the fewest crashes overall. Ties: the higher
    F1, then MLPQ, then more sensors.
    """
    if not results:
        return None
    driving = [r for r in results if r["report"]["reverse_share"] <= 0.25] or results
    return min(driving, key=lambda r: (r["report"]["crashes"], -r["report"]["f1"],
                                       r["spec"]["agent"] != "mlpq", -r["spec"]["sensors"]))


def targets(rows, config):
    """The issue's learning-quality targets checked on the Table 2 cells: list of (text, passed)."""
    t2 = {(r["agent"], r["sensors"]): r for r in table2_rows(rows, config)}
    scale = config.eval_steps / PAPER_EVAL_STEPS  # the targets are counts over 17,492 steps
    checks = []
    if ("mlpq", 7) in t2:
        c = t2[("mlpq", 7)]["crashes_mean"]
        checks.append((f"7 sensors: MLPQ crashes <= {12 * scale:.1f} (paper 8 + 4): ours {c:.1f}", c <= 12 * scale))
    if ("qtable", 7) in t2:
        c = t2[("qtable", 7)]["crashes_mean"]
        checks.append((f"7 sensors: QTable crashes <= {333 * scale:.1f} (paper 162 + 171): ours {c:.1f}",
                       c <= 333 * scale))
    for s in config.sensors:
        if ("mlpq", s) in t2 and ("qtable", s) in t2:
            m, q = t2[("mlpq", s)]["crashes_mean"], t2[("qtable", s)]["crashes_mean"]
            checks.append((f"{s} sensors: MLPQ crashes less than QTable: {m:.1f} vs {q:.1f}", m < q))
    for agent in ("qtable", "mlpq"):
        cs = [t2[(agent, s)]["crashes_mean"] for s in sorted(config.sensors) if (agent, s) in t2]
        if len(cs) > 1:
            ok = all(b <= a * 1.1 + 1 for a, b in zip(cs, cs[1:]))  # within noise: 10% + 1 crash
            checks.append((f"{agent}: more sensors do not do worse (crashes by sensors "
                           f"{', '.join(f'{c:.1f}' for c in cs)}; 10% + 1 tolerance)", ok))
    return checks


# ---- the whole job --------------------------------------------------------------------------

def reproduce(config=None, out_dir="qavoid-results", jobs=None, log=print):
    """Run the grid (cached), then write report.md, fig4.png, the GIF, PNG frames and results.json.

    Returns a dict with the paths written, ``stats`` from :func:`run_grid`, the summary rows
    and the best run.
    """
    from qavoid import figures

    config = ReproduceConfig() if config is None else config
    os.makedirs(out_dir, exist_ok=True)
    t0 = time.perf_counter()
    results, stats = run_grid(config, out_dir, jobs=jobs, log=log)
    if not results:
        raise RuntimeError(f"no run finished; failures: {stats['failed']}")
    rows = summarise(results, config)
    best = best_result(results)
    paths = {"report": os.path.join(out_dir, "report.md"), "fig4": os.path.join(out_dir, "fig4.png"),
             "gif": os.path.join(out_dir, "best_agent.gif"), "frames": os.path.join(out_dir, "frames"),
             "results": os.path.join(out_dir, "results.json")}
    figures.fig4(results, config, paths["fig4"])
    frame_files = figures.best_agent_animation(best, config, out_dir, paths["gif"], paths["frames"])
    stats["total_s"] = time.perf_counter() - t0
    checks = targets(rows, config)
    write_report(paths["report"], config, rows, results, best, stats, checks, frame_files)
    _write_json(paths["results"], {
        "config": config.to_dict(), "paper_table2": {f"{a}_{s}": v for (a, s), v in PAPER_TABLE2.items()},
        "summary": rows, "best": best["key"], "targets": [{"check": t, "passed": bool(p)} for t, p in checks],
        "stats": stats, "runs": results})
    log(f"[reproduce] wrote {out_dir}: report.md, fig4.png, best_agent.gif, "
        f"{len(frame_files)} PNG frames, results.json ({stats['cached']} of {stats['total']} runs "
        f"cached, {stats['trained']} trained, {len(stats['failed'])} failed, {stats['total_s']:.1f} s)")
    return {"paths": paths, "stats": stats, "rows": rows, "best": best, "targets": checks}


def log_stderr(line):
    """Progress printer for the CLI: one line to stderr, flushed."""
    print(line, file=sys.stderr, flush=True)


# ---- report.md ------------------------------------------------------------------------------

def _pm(row, name, fmt):
    mean, std = row[f"{name}_mean"], row[f"{name}_std"]
    return f"{mean:{fmt}} ± {std:{fmt}}" if row["n"] > 1 else f"{mean:{fmt}}"


def flattering_f1(every_k_steps):
    """F1 of an agent that crashes once every ``k`` steps (half into obstacles, half into borders)."""
    tp, crashes = every_k_steps - 1, 1.0
    p = tp / (tp + crashes / 2)
    return 2 * p * p / (p + p)


def deviations(config):
    """The numbered "Deviations from the paper" list: (what, paper, ours, reason) per item."""
    from qavoid.mlpq import MLPQConfig
    from qavoid.qtable import DEFAULT_EDGES_M, QTable
    import inspect

    q = {n: p.default for n, p in inspect.signature(QTable.__init__).parameters.items()}
    m = MLPQConfig()
    edges = ", ".join(f"{e:g}" for e in DEFAULT_EDGES_M)
    return [
        ("Learning rate", "α = 0.9 (Table 1)",
         f"Q-table alpha = {q['alpha']:g}; MLP {m.optimiser} step size lr = {m.lr:g}",
         "0.9 is no usable step size for a gradient optimiser, and for the table it lets one noisy "
         "transition overwrite what many taught (the paper's own Algorithm 1 text uses 0.1)"),
        ("Discount factor", "γ = 0.1 (Table 1)",
         f"Q-table gamma = {q['gamma']:g}; MLP gamma = {m.gamma:g}",
         "with γ = 0.1 a crash 3 steps (3 m) ahead is worth 0.1% of one now, so the car cannot learn to "
         "turn early; its turning circle is several metres"),
        ("Learning library", "TensorFlow", "hand-written numpy MLP (qavoid.mlp, qavoid.optim)",
         "qavoid is a from-scratch teaching library; the maths is the same"),
        ("Epochs and minibatches", "Table 1: 1 epoch of 100,000 iterations; Algorithm 2: 5 epochs, minibatch 64",
         f"one pass of {config.iterations:,} iterations (one car transition each), one minibatch step "
         f"every {m.train_every} transition(s) after {m.learning_starts:,}; batch sizes from Table 1",
         "the paper contradicts itself; we follow Table 1, which Table 2 reports"),
        ("Loss", "eq. 2: L1, 1/n Σ|x_i - Q(S,A)|; the text also says RMSE is minimised",
         f"{m.loss} loss on Q(s,a) - td_target, rewards scaled by {m.reward_scale:g}; target network "
         f"({m.target_update}, every {m.target_update_every} steps), double DQN = {m.double_dqn}, "
         f"gradient clip {m.grad_clip:g}",
         "standard, stable DQN practice (Mnih et al. 2015, van Hasselt et al. 2016); Fig. 4's loss "
         "values are therefore not on the paper's scale, only their shape compares"),
        ("Exploration", "not stated",
         f"epsilon-greedy, MLP {m.epsilon_start:g} -> {m.epsilon_end:g} over {m.epsilon_decay_steps:,} "
         f"transitions; Q-table {q['epsilon']:g} -> {q['epsilon_end']:g} over {q['epsilon_decay_steps']:,}",
         "the paper gives no schedule"),
        ("Q-table states", "not stated",
         f"each sensor's distance cut into bins at {edges} m, combined into one state (4^sensors states)",
         "the paper does not say how continuous readings index its table"),
        ("Evaluation accounting", "17,492 steps; for Q-learning TP + FP = 17,492 and FN comes on top, "
         "the MLP rows add up to 17,490-17,533",
         f"{config.eval_steps:,} steps, each exactly one of TP / FP / FN (TP + FP + FN = steps); the car "
         f"restarts after a crash or after the World's max_steps",
         "a partition of the steps is the only reading that makes all three counts well defined"),
        ("Table 2's MLP buffer", "Table 2 states batch 100, not the buffer",
         f"buffer {config.table2_buffer_size:,} for the Table 2 rows; the full grid has both",
         "the paper's Table 1 offers 10,000 and 50,000"),
        ("Fig. 4 settings", "caption: batch 100; text: batch 40", f"batch {config.table2_batch_size}",
         "the caption matches Table 2"),
        ("5-sensor angles", "not stated (Table 1 lists 0, 45, 60, 75 deg)", "0, ±45, ±75 deg",
         "the outer pair of the 7-sensor set, as World documents"),
        ("The world", "an unpublished pygame simulation (Figs. 3 and 5)",
         "our reconstruction: layouts 'train' and 'test', dt, turning rate, car size, 15-degree sensor "
         "cones and episode truncation are World's documented defaults",
         "the paper does not give its geometry or physics"),
        ("Seeds", "one run per setting", f"{config.seeds} seed(s) per cell, mean ± sample std (ddof = 1)",
         "a single run cannot tell a result from luck"),
    ]


def write_report(path, config, rows, results, best, stats, checks, frame_files):
    """Write ``report.md``: Table 2 beside the paper's, the grid, the targets, deviations, discussion."""
    quick = config.iterations < 100_000 or config.eval_steps < PAPER_EVAL_STEPS
    out = ["# qavoid: reproducing Arvinda & Senthilnath (2018)", ""]
    if quick:
        out += [f"> **Small settings** ({config.iterations:,} iterations, {config.eval_steps:,} test steps): "
                "a smoke test of the pipeline, not a reproduction. Run `qavoid reproduce` for the full grid.", ""]
    t2 = table2_rows(rows, config)
    out += ["## Table 2: ours beside the paper's", "",
            f"Ours: mean ± sample standard deviation over {config.seeds} seed(s), each trained "
            f"{config.iterations:,} iterations on layout `{config.train_layout}` and evaluated for "
            f"{config.eval_steps:,} greedy steps on `World(layout=\"{config.test_layout}\", sensors=s, "
            f"seed={config.eval_seed})`. MLP rows: hidden {list(config.hidden)}, batch "
            f"{config.table2_batch_size}, buffer {config.table2_buffer_size:,}. Paper's numbers in the "
            f"*paper* columns (17,492 steps)."
            + (f" World options: {', '.join(f'{k}={v}' for k, v in config.world_options)}."
               if config.world_options else ""), "",
            "| agent | sensors | TP | FP | FN | precision | recall | F1 | crashes/km | reverse share | net forward km "
            "| paper TP | paper FP | paper FN | paper P | paper R | paper F1 |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in t2:
        p = PAPER_TABLE2.get((row["agent"], row["sensors"]), {})
        out.append(f"| {AGENT_NAMES[row['agent']]} | {row['sensors']} | {_pm(row, 'tp', '.1f')} | "
                   f"{_pm(row, 'fp', '.1f')} | {_pm(row, 'fn', '.1f')} | {_pm(row, 'precision', '.4f')} | "
                   f"{_pm(row, 'recall', '.4f')} | {_pm(row, 'f1', '.4f')} | {_pm(row, 'crashes_per_km', '.3f')} | "
                   f"{_pm(row, 'reverse_share', '.3f')} | {_pm(row, 'net_forward_km', '.2f')} | {p.get('tp', '')} | {p.get('fp', '')} | {p.get('fn', '')} | "
                   f"{p.get('precision', '')} | {p.get('recall', '')} | {p.get('f1', '')} |")
    out += ["", "## The issue's learning-quality targets", ""]
    out += [f"- {'PASS' if ok else 'FAIL'}: {text}" for text, ok in checks] or ["- (no Table 2 cells ran)"]
    out += ["", "## The full grid (Table 1)", "",
            "| agent | sensors | batch | buffer | n | crashes | F1 | crashes/km | train time (s) |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in rows:
        out.append(f"| {row['agent']} | {row['sensors']} | {row['batch_size'] or '-'} | "
                   f"{row['buffer_size'] or '-'} | {row['n']} | {_pm(row, 'crashes', '.1f')} | "
                   f"{_pm(row, 'f1', '.4f')} | {_pm(row, 'crashes_per_km', '.3f')} | {_pm(row, 'train_s', '.1f')} |")
    b = best["report"]
    between = b["mean_km_between_crashes"]
    out += ["", "## Figures", "", "![Fig. 4 reproduced](fig4.png)", "",
            f"Best agent (fewest crashes among runs reversing on at most 25% of steps, if any; "
            f"{best['label'].split()[0]}, {best['spec']['sensors']} sensors, seed "
            f"{best['spec']['seed']}: {b['crashes']} crashes in {b['steps']:,} steps, "
            f"{'no crash' if between is None else f'{between:.2f} km between crashes'}, reversing on "
            f"{100 * b['reverse_share']:.0f}% of steps) driving the "
            f"test layout:", "", "![best agent](best_agent.gif)", "",
            "Frames: " + ", ".join(f"[{os.path.basename(f)}](frames/{os.path.basename(f)})" for f in frame_files), ""]
    out += ["## Deviations from the paper", ""]
    for i, (what, paper, ours, why) in enumerate(deviations(config), 1):
        out.append(f"{i}. **{what}.** Paper: {paper}. Ours: {ours}. Why: {why}.")
    worst = max(t2, key=lambda r: r["crashes_mean"]) if t2 else None
    out += ["", "## Discussion: what F1 on steps does and does not say", "",
            "The paper counts every crash-free step as a true positive. Crash-free steps outnumber "
            "crashes so heavily that precision, recall and F1 sit near 1 for any agent that is not "
            f"hopeless: one that crashes once every 100 steps (100 m at 10 m/s with the World's default "
            f"dt of 0.1 s) scores F1 = {flattering_f1(100):.4f}, one that crashes every 20 steps still "
            f"{flattering_f1(20):.4f}. The "
            "paper's Q-learning with 3 sensors (F1 0.9782) crashes once every 23 steps on average. "
            "Crashes per km and the distance between crashes are the numbers a driver would care "
            "about, so both are reported above.", "",
            "A second trap: a policy can avoid crashes by not going anywhere. Alternating FORWARD "
            "and REVERSE keeps the car in place and scores almost perfectly on steps. The *reverse "
            "share* column shows how much of its time each agent spent reversing; a share near 0.5 "
            "means the F1 was earned by shuffling on the spot, not by driving, and *net forward km* "
            "(kilometres forwards minus kilometres backwards) shows how far it really got."]
    shufflers = [r for r in t2 if r["reverse_share_mean"] > 0.4]
    if shufflers:
        out += ["", f"**In this run {len(shufflers)} of the {len(t2)} Table 2 cells reverse on more than 40% "
                f"of their steps** (" + ", ".join(f"{r['agent']} {r['sensors']} sensors "
                                                 f"{r['reverse_share_mean']:.2f}" for r in shufflers) +
                "): their near-perfect scores come from oscillating on the spot, not from driving "
                "around the obstacles. The reward (+5 for every step without a crash, whatever the "
                "car does) pays for that, in the paper as in our World."]
    if worst is not None:
        out += ["", f"In this run the Table 2 cell with the most crashes is {worst['agent']} with "
                f"{worst['sensors']} sensors: {worst['crashes_mean']:.1f} crashes in {config.eval_steps:,} "
                f"steps (F1 {worst['f1_mean']:.4f}, {worst['crashes_per_km_mean']:.3f} crashes per km)."]
    per_kind, cpu_total = {}, 0.0
    for r in results:
        k = r["spec"]["agent"] if r["spec"]["agent"] == "qtable" else f"mlpq b{r['spec']['batch_size']}"
        cpu = r.get("train_cpu_s", r["train_s"]) + r.get("eval_cpu_s", r["eval_s"])
        per_kind.setdefault(k, []).append((r["train_s"], cpu))
        cpu_total += cpu
    out += ["", "## Settings and cost", "",
            f"- Grid: {len(results)} runs ({stats['cached']} from the cache, {stats['trained']} trained "
            f"now, {len(stats['failed'])} failed) on {stats['jobs']} worker(s); this invocation took "
            f"{stats['total_s']:.1f} s ({stats['wall_s']:.1f} s training).",
            "- Mean time per run, training wall clock / training + evaluation CPU: " + ", ".join(
                f"{k} {np.mean([w for w, _ in v]):.1f} s / {np.mean([c for _, c in v]):.1f} s"
                for k, v in sorted(per_kind.items())) + " (measured when each run was trained; wall "
            "clock grows when other programs share the cores, CPU time does not).",
            f"- CPU time of all runs: {cpu_total:.0f} s, i.e. about {cpu_total / 60 / max(stats['jobs'], 1):.1f} min "
            f"of wall clock on {stats['jobs']} otherwise idle core(s).",
            "- Grid settings (`ReproduceConfig`):", "", "```json", json.dumps(config.to_dict(), indent=1), "```", "",
            "- Agent settings of the best run, as used (defaults filled in):", "", "```json",
            json.dumps(best["settings"]["agent"], indent=1, default=str), "```", ""]
    if stats["failed"]:
        out += ["## Failed runs", ""] + [f"- {f}" for f in stats["failed"]] + [""]
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")
    return path
