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

from qavoid.report import PAPER_TABLE2, best_result, drive_checks, summarise, targets, write_report

CACHE_VERSION = 1  # bump when the meaning of a cached result changes
#: World options that only change how frames are drawn, never a number a run computes: left
#: out of a run's key, so that adding one (view_m, the follow camera) does not retrain the grid
_DRAWING_ONLY = ("view_m",)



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
    reward: str = field(default="paper", metadata={
        "help": "reward of the Table 1 grid: 'paper' (+5 a crash-free step) or 'progress' (chapter 07)"})
    drive_study: bool = field(default=True, metadata={
        "help": "also train Table 2's cells under reward 'progress' and score the baseline policies"})
    curve_points: int = field(default=20, metadata={
        "help": "greedy driving checks during each of Table 2's training runs (the learning curves; 0: none)"})

    def __post_init__(self):
        from qavoid import checks
        from qavoid.layouts import LAYOUT_NAMES
        from qavoid.world import REWARDS
        from qavoid.options import check_options as check_world_options

        def put(name, value):
            object.__setattr__(self, name, value)  # the dataclass is frozen

        for name in ("iterations", "seeds", "eval_steps", "gif_steps", "table2_batch_size", "table2_buffer_size"):
            put(name, checks.integer(name, getattr(self, name), 1))
        put("eval_seed", checks.integer("eval_seed", self.eval_seed, 0))
        for name in ("sensors", "hidden", "batch_sizes", "buffer_sizes"):
            put(name, checks.int_sequence(name, getattr(self, name), 1, allow_empty=False))
        for name in ("train_layout", "test_layout"):
            if getattr(self, name) not in LAYOUT_NAMES:
                raise ValueError(f"{name} must be one of {LAYOUT_NAMES}, got {getattr(self, name)!r}")
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {self.reward!r}")
        if not isinstance(self.drive_study, (bool, np.bool_)):
            raise ValueError(f"drive_study must be True or False, got {self.drive_study!r}")
        put("drive_study", bool(self.drive_study))
        put("curve_points", checks.integer("curve_points", self.curve_points, 0, self.iterations))
        put("world_options", parse_world_options(self.world_options))
        if any(name == "reward" for name, _ in self.world_options):
            raise ValueError("set the reward with ReproduceConfig.reward (--reward), not as a world option")
        # every World the runs build, checked now rather than in each worker after hours of training
        study = ("progress",) if self.drive_study and self.reward != "progress" else ()
        for reward in (self.reward,) + study:
            try:
                check_world_options(dict(self.world_options, reward=reward))
            except ValueError as exc:
                study = " in the drive study (drive_study=False leaves it out)" if reward != self.reward else ""
                raise ValueError(f"world_options {dict(self.world_options)} with reward {reward!r}{study}: "
                                 f"{exc}") from None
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
        settings = dict(iterations=3_000, seeds=1, batch_sizes=(100,), buffer_sizes=(50_000,),
                        eval_steps=2_000, gif_steps=60, curve_points=3)
        settings.update(overrides)
        return cls(**settings)

    def runs(self):
        """Every :class:`RunSpec`: the grid, then the drive study (if on), then the baselines.

        The grid (Table 1) is QTable per sensors x seed and MLPQ per sensors x batch x buffer x
        seed, under ``reward``. The drive study is Table 2's cells (QTable, and MLPQ at the
        Table 2 batch and buffer) per sensors x seed under ``reward="progress"`` (none when the
        grid already uses it), and one evaluation of each baseline policy per sensors. Only
        Table 2's cells record driving curves (``curve_points`` greedy checks).
        """
        specs = []
        for sensors in self.sensors:
            for seed in range(self.seeds):
                common = self._common(sensors, seed, self.reward)
                specs.append(RunSpec(agent="qtable", **common))
                for batch in self.batch_sizes:
                    for buffer in self.buffer_sizes:
                        # greedy driving checks only in Table 2's cells, the runs the driving
                        # curves and the report read: they cost the same at any run length
                        table2 = (batch, buffer) == (self.table2_batch_size, self.table2_buffer_size)
                        specs.append(RunSpec(agent="mlpq", hidden=self.hidden, batch_size=batch,
                                             buffer_size=buffer, **dict(common, curve_every=(
                                                 common["curve_every"] if table2 else None))))
        if not self.drive_study:
            return specs
        if self.reward != "progress":
            for sensors in self.sensors:
                for seed in range(self.seeds):
                    common = self._common(sensors, seed, "progress")
                    specs.append(RunSpec(agent="qtable", **common))
                    specs.append(RunSpec(agent="mlpq", hidden=self.hidden, batch_size=self.table2_batch_size,
                                         buffer_size=self.table2_buffer_size, **common))
        from qavoid.policies import BASELINES

        for name in BASELINES:  # deterministic policies: one evaluation per sensor count
            for sensors in self.sensors:
                specs.append(RunSpec(agent=name, **dict(self._common(sensors, 0, "paper"), iterations=0,
                                                        curve_every=None)))
        return specs

    def _common(self, sensors, seed, reward):
        options = self.world_options + ((("reward", reward),) if reward != "paper" else ())
        every = self.iterations // self.curve_points if self.curve_points else None
        return dict(sensors=sensors, seed=seed, iterations=self.iterations, train_layout=self.train_layout,
                    test_layout=self.test_layout, eval_steps=self.eval_steps, eval_seed=self.eval_seed,
                    world_options=tuple(sorted(options)), curve_every=every)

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
    curve_every: int = None    # greedy driving check every this many iterations (None: none)

    @property
    def reward(self):
        """The World's reward of this run: ``"paper"`` or ``"progress"``."""
        return dict(self.world_options).get("reward", "paper")

    @property
    def is_baseline(self):
        """True for a hand-written policy (:mod:`qavoid.policies`): evaluated, not trained."""
        return self.agent not in ("qtable", "mlpq")

    def label(self):
        """Short text naming the run, e.g. ``mlpq s7 b100 buf50000 seed0`` (``progress`` added for
        that reward, and any other World option, e.g. ``qtable s7 seed0 progress traffic=5``)."""
        if self.is_baseline:
            text = f"{self.agent} s{self.sensors}"
        elif self.agent == "mlpq":
            text = f"mlpq   s{self.sensors} b{self.batch_size} buf{self.buffer_size} seed{self.seed}"
        else:
            text = f"qtable s{self.sensors} seed{self.seed}"
        words = [] if self.reward == "paper" else [self.reward]
        return " ".join([text] + words + [f"{k}={v}" for k, v in self.world_options if k != "reward"])

    def agent_settings(self):
        """The agent's full hyperparameters, the agent's own defaults filled in (JSON-able)."""
        if self.is_baseline:
            return {"policy": self.agent}
        if self.agent == "mlpq":
            from qavoid.mlpq import WORLD_REWARD_SCALE, MLPQConfig

            return MLPQConfig(hidden=self.hidden, batch_size=self.batch_size, buffer_size=self.buffer_size,
                              reward_scale=WORLD_REWARD_SCALE, seed=self.seed).to_dict()
        from qavoid.qtable import QTableConfig
        from qavoid.world import Action

        return {**QTableConfig(seed=self.seed).to_dict(), "n_actions": len(Action)}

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
        if self.curve_every is None:
            del spec["curve_every"]
        return {"cache_version": CACHE_VERSION, "run": spec, "agent": self.agent_settings(),
                "world": {k: v for k, v in DEFAULT_OPTIONS.items() if k not in _DRAWING_ONLY}}

    def key(self):
        """16 hex digits of the SHA-256 of :meth:`settings`: the run's cache file name."""
        text = json.dumps(self.settings(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def cost(self):
        """Rough relative run time, to start the slowest runs first (learning steps dominate)."""
        if self.is_baseline:
            return self.eval_steps * 0.5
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


def write_json(path, data):
    """Write ``data`` as JSON atomically (:func:`qavoid.io.atomic_write`): a half-written result never looks cached."""
    from qavoid.io import atomic_write

    text = json.dumps(data, indent=1, sort_keys=True)
    atomic_write(path, lambda f: f.write(text.encode()))


#: what every cached result holds (a record without them was cut short or written by hand)
_RESULT_KEYS = ("key", "label", "spec", "settings", "report", "loss_bin", "loss_curve", "model", "train_s", "eval_s")
#: the evaluation counts a Report is built from; every other number of a record's report follows from them
_REPORT_COUNTS = ("steps", "tp", "fp", "fn", "distance_km", "reverse_steps", "truncations", "cells_visited",
                  "vehicle_crashes", "pedestrian_crashes")


def check_record(result, spec):
    """Refuse (``ValueError`` naming the field) a cached result that is not what :func:`run_one` wrote for ``spec``.

    Valid JSON is not enough: the record must be a dict with every field, of run ``spec``
    (its key and settings), with a report whose counts make a valid
    :class:`~qavoid.evaluation.Report` of ``spec.eval_steps`` steps and whose scores are the
    ones those counts give (a hand-edited ``crashes: -5`` or ``f1: NaN`` is refused), a loss
    curve of finite numbers or nulls, and times that are finite and >= 0.
    """
    from qavoid.evaluation import Report

    if not isinstance(result, dict):
        raise ValueError(f"the record is a JSON {type(result).__name__}, not an object")
    missing = [k for k in _RESULT_KEYS if k not in result]
    if missing:
        raise ValueError(f"the record has no {missing}")
    key = spec.key()
    if result["key"] != key:
        raise ValueError(f"the record is of run {result['key']!r}, not {key!r}")
    if _plain_json(result["settings"]) != _plain_json(spec.settings()) or \
            _plain_json(result["spec"]) != _plain_json(spec.settings()["run"]):
        raise ValueError("its 'settings' or 'spec' are not this run's (another run's record under this key)")
    expected_model = None if spec.is_baseline else f"{key}.npz"
    if result["model"] != expected_model:
        raise ValueError(f"its 'model' is {result['model']!r}, expected {expected_model!r}")
    report = result["report"]
    if not isinstance(report, dict):
        raise ValueError(f"its 'report' is a JSON {type(report).__name__}, not an object")
    absent = [k for k in _REPORT_COUNTS if k not in report]
    if absent:
        raise ValueError(f"its 'report' has no {absent}")
    try:
        rebuilt = Report(**{k: report[k] for k in _REPORT_COUNTS}).to_dict()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"its 'report' is not a valid evaluation: {exc}") from None
    if rebuilt["steps"] != spec.eval_steps:
        raise ValueError(f"its 'report' counts {rebuilt['steps']} steps, the run evaluates {spec.eval_steps}")
    for name, value in rebuilt.items():
        given = report.get(name, value)
        if not _same_number(given, value):
            raise ValueError(f"its report[{name!r}] is {given!r}, but its counts give {value!r}")
    bin_size = result["loss_bin"]
    if type(bin_size) is not int or bin_size < 1:
        raise ValueError(f"its 'loss_bin' must be an integer >= 1, got {bin_size!r}")
    curve = result["loss_curve"]
    if not isinstance(curve, list) or not all(v is None or (type(v) in (int, float) and math.isfinite(v))
                                              for v in curve):
        raise ValueError("its 'loss_curve' must be a list of finite numbers and nulls")
    for name in ("train_s", "eval_s"):
        value = result[name]
        if type(value) not in (int, float) or not math.isfinite(value) or value < 0:
            raise ValueError(f"its {name!r} must be a finite number >= 0, got {value!r}")


def _check_model(path, spec):
    """Refuse a cached model file that does not load or is not the model ``spec`` trains."""
    from qavoid.models import load_agent, model_sensors

    agent = load_agent(path, kind=spec.agent)
    settings = agent.config.to_dict()
    if spec.agent == "qtable":
        settings["n_actions"] = agent.n_actions
    if _plain_json(settings) != _plain_json(spec.agent_settings()):
        differ = sorted(k for k in set(settings) | set(spec.agent_settings())
                        if _plain_json(settings.get(k)) != _plain_json(spec.agent_settings().get(k)))
        raise ValueError(f"its model {os.path.basename(path)!r} has other settings ({differ}): another run's model")
    history = int(dict(spec.world_options).get("obs_history", 1))
    if model_sensors(agent, history) != spec.sensors:
        raise ValueError(f"its model {os.path.basename(path)!r} reads {model_sensors(agent, history)} sensors, "
                         f"the run has {spec.sensors}: another run's model")


def _plain_json(value):
    """``value`` as JSON gives it back (tuples become lists), for comparing settings."""
    return json.loads(json.dumps(value, sort_keys=True, default=str))


def _same_number(a, b):
    """Equal numbers (None as None), floats up to rounding; NaN equals nothing."""
    if a is None or b is None:
        return a is b
    if type(a) not in (int, float) or type(b) not in (int, float):
        return False
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _load_cached(runs_dir, spec, log=print):
    """The cached result of run ``spec``, or None (train it) if its record or model is missing or unusable.

    An unusable entry (a corrupt model, a record cut short, a record that is valid JSON but
    has missing or impossible fields, or another run's model: :func:`check_record`) is
    treated as missing, with a warning naming the file and the field, so one broken file costs
    one retrained run, not the grid, and never goes into the report.
    """
    key = spec.key()
    record, model = os.path.join(runs_dir, f"{key}.json"), os.path.join(runs_dir, f"{key}.npz")
    if not os.path.exists(record):
        return None
    try:
        with open(record) as f:
            result = json.load(f)
        check_record(result, spec)
        if result["model"] is not None:  # None: a baseline policy, evaluated and not trained
            _check_model(model, spec)
    except (OSError, ValueError) as exc:  # json's JSONDecodeError is a ValueError
        log(f"[reproduce] warning: cached run {key} is unreadable ({record}: {str(exc).splitlines()[0]}); "
            f"training it again")
        return None
    return result


def run_reporting_errors(args):
    spec, runs_dir = args
    try:
        return run_one(spec, runs_dir), None
    except Exception as exc:  # report and go on: one broken run must not lose the grid
        return None, f"{spec.label()}: {type(exc).__name__}: {exc}"


# The small matrix products here gain nothing from BLAS threads, and BLAS threads in several
# processes on few cores slow learning down 10x or worse: workers run single-threaded.
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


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
        cached = _load_cached(runs_dir, spec, log)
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
        r = result["report"]
        log(f"[reproduce] {i:>3}/{len(pending)} {result['label']:<41} crashes {r['crashes']:>5}  "
            f"net {r['net_forward_km']:6.2f} km  reversing {100 * r['reverse_share']:3.0f}%  "
            f"cells {r['cells_visited']:>3}  F1 {r['f1']:.4f}  train {result['train_s']:6.1f} s  "
            f"| elapsed {elapsed:6.0f} s, eta {eta:5.0f} s")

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

        saved = {v: os.environ.get(v) for v in _THREAD_VARS}
        os.environ.update({v: "1" for v in _THREAD_VARS})  # read by workers' numpy at import
        try:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(min(jobs, len(pending))) as pool:
                tasks = [(spec, runs_dir) for spec in pending]
                for i, (result, error) in enumerate(pool.imap_unordered(run_reporting_errors, tasks), 1):
                    finished(i, result, error)
        finally:
            for v, value in saved.items():
                if value is None:
                    os.environ.pop(v, None)
                else:
                    os.environ[v] = value
    ordered = [results[s.key()] for s in specs if s.key() in results]
    stats = {"total": len(specs), "cached": n_cached, "trained": len(pending) - len(failed),
             "failed": failed, "wall_s": time.perf_counter() - t0, "jobs": jobs,
             "scheduler": scheduler}
    return ordered, stats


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
    """Run the grid (cached), then write report.md, fig4.png, the GIF, PNG frames and results.json.

    ``jobs`` and ``scheduler`` choose where the runs train, as in :func:`run_grid`.

    Returns a dict with the paths written, ``stats`` from :func:`run_grid`, the summary rows
    and the best run.
    """
    from qavoid import figures

    config = ReproduceConfig() if config is None else config
    t0 = time.perf_counter()
    results, stats = run_finished(config, out_dir, jobs=jobs, log=log, scheduler=scheduler)
    rows = summarise(results, config)
    best = best_result(results)
    paths = {"report": os.path.join(out_dir, "report.md"), "fig4": os.path.join(out_dir, "fig4.png"),
             "gif": os.path.join(out_dir, "best_agent.gif"), "frames": os.path.join(out_dir, "frames"),
             "results": os.path.join(out_dir, "results.json")}
    with output_lock(out_dir):  # several runs into one folder write their sets one after another
        figures.fig4(results, config, paths["fig4"])
        frame_files = figures.best_agent_animation(best, config, out_dir, paths["gif"], paths["frames"])
        stats["total_s"] = time.perf_counter() - t0
        checks = targets(rows, config)
        drive = drive_checks(results, rows, config)
        paths["drive_curves"] = os.path.join(out_dir, "drive_curves.png")
        figures.drive_curves(results, config, paths["drive_curves"])
        write_report(paths["report"], config, rows, results, best, stats, checks, frame_files, drive)
        write_json(paths["results"], {
            "config": config.to_dict(), "paper_table2": {f"{a}_{s}": v for (a, s), v in PAPER_TABLE2.items()},
            "summary": rows, "best": best["key"], "targets": [{"check": t, "passed": bool(p)} for t, p in checks],
            "drive_checks": [{"check": t, "passed": bool(p)} for t, p in drive],
            "stats": stats, "runs": results})
    log(f"[reproduce] wrote {out_dir}: report.md, fig4.png, best_agent.gif, "
        f"{len(frame_files)} PNG frames, results.json ({stats['cached']} of {stats['total']} runs "
        f"cached, {stats['trained']} trained, {len(stats['failed'])} failed, {stats['total_s']:.1f} s)")
    return {"paths": paths, "stats": stats, "rows": rows, "best": best, "targets": checks, "drive_checks": drive}


#: The lock file in an output folder: held while a run writes its report, figures and frames.
OUTPUT_LOCK = ".qavoid-output.lock"


def output_lock(out_dir):
    """An exclusive lock on ``out_dir`` for writing the outputs (:func:`qavoid.io.exclusive`).

    Every file is written atomically anyway; the lock makes the set consistent: with several
    runs into one ``--out``, report.md, the figures, the GIF and ``frames/`` all come from the
    same run (the last to finish), never a mix.
    """
    from qavoid.io import exclusive

    return exclusive(os.path.join(out_dir, OUTPUT_LOCK))


def log_stderr(line):
    """Progress printer for the CLI: one line to stderr, flushed."""
    print(line, file=sys.stderr, flush=True)
