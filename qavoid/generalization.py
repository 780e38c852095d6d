"""The generalization study: agents trained on 1, 4, 16 and 64 towns, scored on towns they never saw.

``python -m qavoid reproduce --generalization-study`` (or :func:`generalization_study`)
trains MLPQ (7 sensors) and QTable (5 sensors) on pools of ``towns`` random towns (layout
seeds ``0 ... towns - 1``, :data:`qavoid.evaluation.TRAINING_SEEDS`) with the progress reward,
for 100,000 iterations and several seeds each, and scores every run twice, 17,492 greedy
steps a town: on its training towns (all of them, or an even sample of
:data:`TRAIN_SAMPLE` for a large pool) and on the held-out suite (the test town and layout
seeds 1000-1019, :func:`qavoid.evaluation.evaluate_suite`). The recipe's own five seeds (MLPQ,
16 towns) are run with it. It writes into its output directory:

===============================  ==============================================================
``generalization_report.md``     the table: crashes per km and net km, training vs held-out
``generalization.png``           both against the number of training towns (as MetaDrive's figure)
``recipe_report.md``             the recipe's five seeds on the test town and the held-out suite
``generalization_results.json``  every number of every run
``generalization_runs/``         one JSON record per run (a cache: a re-run trains only what is missing)
===============================  ==============================================================
"""
import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from qavoid import checks
from qavoid.run_cache import write_json

#: a pool larger than this is scored on an even sample of this many of its towns
TRAIN_SAMPLE = 8
#: the recipe's targets (per seed): the test town, and the held-out suite's median and worst town
RECIPE_TARGETS = {"test_crashes": 5, "test_net_km": 12.0, "test_reverse_share": 0.15,
                  "median_crashes": 2, "median_net_km": 12.0, "worst_crashes": 5}
_VERSION = 1


@dataclass(frozen=True)
class GeneralizationConfig:
    """Settings of the generalization study (``reproduce --generalization-study`` reads these)."""

    towns: tuple = field(default=(1, 4, 16, 64), metadata={"help": "training pool sizes, one cell each"})
    seeds: int = field(default=3, metadata={"help": "seeds per cell (0..seeds-1)"})
    recipe_seeds: int = field(default=5, metadata={"help": "seeds of the recipe (MLPQ, 16 towns) reported alone"})
    agents: tuple = field(default=(("mlpq", 7), ("qtable", 5)), metadata={"help": "(agent, sensors) pairs"})
    iterations: int = field(default=100_000, metadata={"help": "training iterations per run (Table 1)"})
    eval_steps: int = field(default=17_492, metadata={"help": "greedy steps per scored town (Table 2)"})
    eval_seed: int = field(default=1, metadata={"help": "seed of every scoring World"})

    def __post_init__(self):
        towns = checks.int_sequence("towns", self.towns, 1, allow_empty=False)
        object.__setattr__(self, "towns", tuple(towns))
        for name in ("seeds", "recipe_seeds", "iterations", "eval_steps"):
            object.__setattr__(self, name, checks.integer(name, getattr(self, name), 1))
        object.__setattr__(self, "eval_seed", checks.integer("eval_seed", self.eval_seed, 0))
        agents = tuple((str(a), int(s)) for a, s in self.agents)
        if not agents or any(a not in ("mlpq", "qtable") or s not in (3, 5, 7) for a, s in agents):
            raise ValueError(f"agents must be (agent, sensors) pairs of 'mlpq'/'qtable' and 3, 5 or 7, "
                             f"got {self.agents!r}")
        object.__setattr__(self, "agents", agents)

    @classmethod
    def quick(cls, **overrides):
        """A small study that runs in about a minute on two cores (a smoke test, not results)."""
        settings = dict(towns=(1, 2), seeds=1, recipe_seeds=1, iterations=2_000, eval_steps=300,
                        agents=(("mlpq", 7),))
        settings.update(overrides)
        return cls(**settings)

    def runs(self):
        """Every :class:`StudyRun`: each cell's seeds, then the recipe's further seeds."""
        runs = [StudyRun(agent, sensors, towns, seed, self.iterations, self.eval_steps, self.eval_seed)
                for agent, sensors in self.agents for towns in self.towns for seed in range(self.seeds)]
        recipe = [StudyRun("mlpq", 7, 16, seed, self.iterations, self.eval_steps, self.eval_seed)
                  for seed in range(self.recipe_seeds)]
        return runs + [r for r in recipe if r not in runs]


@dataclass(frozen=True)
class StudyRun:
    """One run of the study: an agent trained on a pool of ``towns`` towns with one seed."""

    agent: str
    sensors: int
    towns: int
    seed: int
    iterations: int
    eval_steps: int
    eval_seed: int

    def training_seeds(self):
        """The layout seeds of the training towns it is scored on (all, or an even sample)."""
        if self.towns <= TRAIN_SAMPLE:
            return list(range(self.towns))
        return np.linspace(0, self.towns - 1, TRAIN_SAMPLE).round().astype(int).tolist()

    def settings(self):
        """Everything that decides the run's outcome (the agent's defaults too), JSON-able."""
        from qavoid.options import DEFAULT_OPTIONS

        return {"version": _VERSION, "run": dataclasses.asdict(self), "agent": self._agent_settings(),
                "world": {k: v for k, v in DEFAULT_OPTIONS.items() if k not in ("px_per_m", "view_m")}}

    def _agent_settings(self):
        if self.agent == "mlpq":
            from qavoid.mlpq import MLPQConfig, driver_fields
            from qavoid.options import check_sensors

            return MLPQConfig(**driver_fields(check_sensors(self.sensors)), seed=self.seed).to_dict()
        from qavoid.qtable import QTableConfig

        return QTableConfig(seed=self.seed).to_dict()

    def key(self):
        """16 hex digits of the SHA-256 of :meth:`settings`: the run's record's name."""
        text = json.dumps(self.settings(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def label(self):
        return f"{self.agent:<6} s{self.sensors} towns={self.towns:<3} seed{self.seed}"

    def world(self, **options):
        """The training World."""
        from qavoid.world import World

        return World(layout="random", towns=self.towns, sensors=self.sensors, seed=self.seed,
                     reward="progress", **options)


def run_one(run):
    """Train and score one run; returns its result dict (what the record holds)."""
    from qavoid.evaluation import evaluate_suite
    from qavoid.mlpq import MLPQ
    from qavoid.qtable import QTable
    from qavoid.training import train

    world = run.world()
    agent = (MLPQ if run.agent == "mlpq" else QTable).for_world(world, seed=run.seed)
    c0 = time.process_time()
    history = train(agent, world, run.iterations, seed=run.seed, progress=False)
    train_cpu = time.process_time() - c0
    c0 = time.process_time()
    scored = {}
    for name, suite in (("training", run.training_seeds()), ("heldout", "heldout")):
        report = evaluate_suite(agent, suite, sensors=run.sensors, steps=run.eval_steps,
                                seed=run.eval_seed, progress=False, reward="progress")
        scored[name] = report.to_dict()
    return {"key": run.key(), "label": run.label(), "run": dataclasses.asdict(run),
            "settings": run.settings(), "train_cpu_s": train_cpu, "eval_cpu_s": time.process_time() - c0,
            "train_crashes": int(history.crashes.sum()), **scored}


def _work(args):
    run, runs_dir = args
    try:
        result = run_one(run)
    except Exception as exc:  # report and go on: one broken run must not lose the study
        return None, f"{run.label()}: {type(exc).__name__}: {exc}"
    write_json(os.path.join(runs_dir, f"{run.key()}.json"), result)
    return result, None


def _cached(runs_dir, run, log):
    """The record of ``run`` if it is there and whole, else None (with a warning if it is broken)."""
    path = os.path.join(runs_dir, f"{run.key()}.json")
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            result = json.load(f)
        if not isinstance(result, dict) or result.get("key") != run.key() \
                or not all(isinstance(result.get(k), dict) for k in ("training", "heldout")):
            raise ValueError("the record is not this run's, or has no scores")
        for part in ("training", "heldout"):
            for town in result[part]["towns"]:
                if not (isinstance(town.get("crashes"), int) and town["crashes"] >= 0):
                    raise ValueError(f"a town's crashes are {town.get('crashes')!r}")
    except (OSError, ValueError) as exc:
        log(f"[generalization] warning: record {path} is unreadable ({exc}); training the run again")
        return None
    return result


def run_study(config, out_dir, jobs=None, log=print):
    """Every run of ``config`` not yet recorded in ``out_dir/generalization_runs``: (results, stats)."""
    import multiprocessing

    jobs = checks.integer("jobs", (os.cpu_count() or 1) if jobs is None else jobs, 1)
    runs_dir = os.path.join(out_dir, "generalization_runs")
    os.makedirs(runs_dir, exist_ok=True)
    runs = config.runs()
    results = {}
    for run in runs:
        cached = _cached(runs_dir, run, log)
        if cached is not None:
            results[run.key()] = cached
    pending = [r for r in runs if r.key() not in results]
    # the slowest first (MLPQ, big pools), so that the last minutes are not one long run
    pending.sort(key=lambda r: (r.agent != "mlpq", -r.towns))
    log(f"[generalization] {len(runs)} runs: {len(results)} recorded, {len(pending)} to train on "
        f"{min(jobs, max(1, len(pending)))} worker(s)")
    failed, t0 = [], time.perf_counter()

    def finished(i, result, error):
        if error is not None:
            failed.append(error)
            log(f"[generalization] {i:>3}/{len(pending)} FAILED {error}")
            return
        results[result["key"]] = result
        h, t = result["heldout"], result["training"]
        elapsed = time.perf_counter() - t0
        log(f"[generalization] {i:>3}/{len(pending)} {result['label']}  training towns: "
            f"{t['crashes_per_km']:.3f} crashes/km, net {t['median_net_km']:5.2f} km  held-out: "
            f"{h['crashes_per_km']:.3f} crashes/km, median {h['median_crashes']:g} crashes, net "
            f"{h['median_net_km']:5.2f} km | elapsed {elapsed:5.0f} s, eta "
            f"{elapsed / i * (len(pending) - i):5.0f} s")

    if pending and jobs == 1:
        for i, run in enumerate(pending, 1):
            finished(i, *_work((run, runs_dir)))
    elif pending:
        from qavoid.reproduce import single_threaded_workers

        with single_threaded_workers():   # small products: one BLAS thread per worker
            with multiprocessing.get_context("spawn").Pool(min(jobs, len(pending))) as pool:
                for i, (result, error) in enumerate(pool.imap_unordered(_work, [(r, runs_dir) for r in pending]), 1):
                    finished(i, result, error)
    ordered = [results[r.key()] for r in runs if r.key() in results]
    return ordered, {"total": len(runs), "trained": len(pending) - len(failed), "failed": failed,
                     "wall_s": time.perf_counter() - t0, "jobs": jobs}


def baselines(config, out_dir, log=print):
    """The hand-written policies of :mod:`qavoid.policies` (7 sensors) scored on the held-out suite
    as the runs are: ``{name: SuiteReport.to_dict()}``, recorded in ``generalization_runs/``."""
    from qavoid.evaluation import evaluate_suite
    from qavoid.policies import BASELINES
    from qavoid.world import World

    path = os.path.join(out_dir, "generalization_runs", f"baselines-{config.eval_steps}-{config.eval_seed}.json")
    if os.path.exists(path):
        try:
            with open(path) as f:
                return json.load(f)
        except (OSError, ValueError) as exc:
            log(f"[generalization] warning: {path} is unreadable ({exc}); scoring the baselines again")
    world = World(sensors=7)
    scored = {}
    for name, policy in BASELINES.items():
        scored[name] = evaluate_suite(policy.for_world(world), "heldout", sensors=7, steps=config.eval_steps,
                                      seed=config.eval_seed, progress=False, reward="progress").to_dict()
        log(f"[generalization] baseline {name}: median {scored[name]['median_crashes']:g} crashes, "
            f"worst {scored[name]['worst_crashes']}, median net {scored[name]['median_net_km']:.2f} km")
    write_json(path, scored)
    return scored


def generalization_study(config=None, out_dir="qavoid-results", jobs=None, log=print):
    """Run the study (see the module docstring) into ``out_dir``; returns the written paths."""
    config = GeneralizationConfig() if config is None else config
    os.makedirs(out_dir, exist_ok=True)
    results, stats = run_study(config, out_dir, jobs=jobs, log=log)
    if not results:
        raise RuntimeError(f"no run of the generalization study finished; failures: {stats['failed']}")
    stats["baselines"] = baselines(config, out_dir, log)
    from qavoid.generalization_report import write_report

    paths = write_report(results, stats, config, out_dir)
    log(f"[generalization] wrote {', '.join(paths.values())}")
    return paths
