"""The experiment grid's settings: ReproduceConfig, the RunSpec of each of its runs, and a run's key.

:class:`ReproduceConfig` holds the settings of the grid (the CLI's ``reproduce`` options),
:meth:`ReproduceConfig.runs` lists its :class:`RunSpec` runs, and :meth:`RunSpec.key` hashes
everything that decides a run's outcome (its grid settings, the agent's full
hyperparameters, defaults included, and the World's options) into the name of its cache
files (:mod:`qavoid.run_cache`). :mod:`qavoid.reproduce` trains and evaluates the runs.
"""
import dataclasses
import hashlib
import json
from dataclasses import dataclass, field

import numpy as np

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
        # omitted when empty: a run with the World's defaults (the paper's grid) has no such key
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
