"""The hyperparameters of :class:`qavoid.mlpq.MLPQ`: :class:`MLPQConfig`, and the driver recipe.

:class:`MLPQConfig` holds one field per hyperparameter, each with its one-line description;
:func:`driver_fields` is what :meth:`MLPQ.for_world <qavoid.mlpq.MLPQ.for_world>` sets on top
of its defaults for a World (the library's recipe for a driver). All of it is importable from
:mod:`qavoid.mlpq` too.
"""
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from qavoid import checks
from qavoid.mlp import LOSSES
from qavoid.optim import OPTIMIZERS

TARGET_UPDATES = ("hard", "polyak", "none")

#: reward_scale for the World's rewards (-500 a crash, +5 a step): TD errors of order 1,
#: inside the Huber loss's quadratic zone. Set by MLPQ.for_world; the generic default is 1.
WORLD_REWARD_SCALE = 0.01
GENERIC_REWARD_SCALE = 1.0  # MLPQConfig's default, for rewards of about unit size


def _field(default, help_text):
    """A dataclass field carrying its one-line description (``MLPQConfig.help()`` reads it)."""
    return field(default=default, metadata={"help": help_text})


@dataclass
class MLPQConfig:
    """Hyperparameters of :class:`MLPQ`, one per field; ``MLPQConfig.help()`` lists them.

    Each field's one-line description is in its ``metadata["help"]``, so the CLI and the
    docs print the same text as this file.
    """

    hidden: tuple = _field((256,), "Widths of the hidden ReLU layers (paper, Table 1: one layer of 256).")
    batch_size: int = _field(
        100, "Transitions per minibatch (paper, Table 1: 40, 100 or 400; Table 2 uses 100).")
    buffer_size: int = _field(
        50_000, "Replay buffer capacity in transitions (paper, Table 1: 10,000 or 50,000).")
    lr: float = _field(5e-4, "Optimiser step size (the paper's 0.9 diverges; 1e-3 drives worse, chapter 07).")
    gamma: float = _field(0.95, "Discount factor: 0.95 looks about 20 steps (20 m at 10 m/s) ahead.")
    loss: str = _field(
        "huber", "TD loss on Q(s, a) - td_target: 'huber', 'mse' or 'l1' (the paper's equation 2).")
    optimiser: str = _field("adam", 'Gradient-descent rule: "adam", "sgd", "momentum" or "rmsprop".')
    epsilon_start: float = _field(1.0, "Exploration rate at the first step.")
    epsilon_end: float = _field(
        0.02, "Exploration rate after epsilon_decay_steps transitions (then constant).")
    epsilon_decay_steps: int = _field(
        30_000, "Transitions over which epsilon falls linearly from epsilon_start to epsilon_end.")
    learning_starts: int = _field(1_000, "Transitions stored before the first learning step.")
    train_every: int = _field(1, "One learning step every this many transitions.")
    target_update: str = _field(
        "hard", 'Target network: "hard" (copy every target_update_every steps), "polyak" (tau) or "none".')
    target_update_every: int = _field(
        500, "Learning steps between hard copies of the online network into the target network.")
    tau: float = _field(
        0.005, "Polyak rate: target <- (1 - tau) target + tau online, after every learning step.")
    double_dqn: bool = _field(
        True, "Double DQN target: argmax by the online network, value by the target network.")
    lr_end: float = _field(None, "Step size reached, linearly, after lr_decay_steps transitions (None: lr throughout).")
    lr_decay_steps: int = _field(100_000, "Transitions over which the step size falls from lr to lr_end.")
    # each minibatch transition is mirrored with probability 1/2: its readings reversed within each
    # stacked reading, LEFT and RIGHT swapped (MLPQ.for_world sets it for a symmetric sensor fan)
    mirror: int = _field(0, "Sensors per reading to mirror half of each minibatch left-right (0: none).")
    grad_clip: float = _field(10.0, "Maximum global L2 norm of the gradient (0 or None: no clipping).")
    reward_scale: float = _field(
        GENERIC_REWARD_SCALE, "Rewards are multiplied by this before learning; MLPQ.for_world sets 0.01 (World's -500/+5).")
    dtype: str = _field(
        "float32", 'Float type of the network: "float32" (fast) or "float64" (gradient checks).')
    seed: int = _field(None, "Seed of the weights, replay sampling and exploration (None: fresh randomness).")

    def __post_init__(self):
        self.hidden = checks.int_sequence("hidden", self.hidden, 1)
        choices = [
            ("loss", sorted(LOSSES)),
            ("optimiser", sorted(OPTIMIZERS)),
            ("target_update", list(TARGET_UPDATES)),
            ("dtype", ["float32", "float64"]),
        ]
        for name, valid in choices:
            if getattr(self, name) not in valid:
                raise ValueError(f"{name} must be one of {valid}, got {getattr(self, name)!r}")
        for name in ("batch_size", "buffer_size", "train_every", "target_update_every"):
            setattr(self, name, checks.integer(name, getattr(self, name), 1))
        for name in ("learning_starts", "epsilon_decay_steps", "mirror"):
            setattr(self, name, checks.integer(name, getattr(self, name), 0))
        for name in ("gamma", "epsilon_start", "epsilon_end", "tau"):
            setattr(self, name, checks.fraction(name, getattr(self, name)))
        self.lr = checks.positive("lr", self.lr)
        self.lr_decay_steps = checks.integer("lr_decay_steps", self.lr_decay_steps, 1)
        if self.lr_end is not None:
            self.lr_end = checks.number("lr_end", self.lr_end, 0.0)
        self.reward_scale = checks.positive("reward_scale", self.reward_scale)
        if self.grad_clip is not None:
            self.grad_clip = checks.number("grad_clip", self.grad_clip, 0.0)
        self.double_dqn = checks.boolean("double_dqn", self.double_dqn)  # "no" is not True
        self.seed = checks.seed("seed", self.seed)

    @classmethod
    def help(cls):
        """``{field name: one-line description}`` for every hyperparameter."""
        return {f.name: f.metadata["help"] for f in dataclasses.fields(cls)}

    def to_dict(self):
        """The fields as a JSON-able dict."""
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d


def mirror_tables(obs_dim, n_actions, sensors):
    """(input order, action map) that mirror an observation of ``sensors`` readings per stacked
    reading and the World's four actions (LEFT <-> RIGHT); None when ``sensors`` is 0."""
    if not sensors:
        return None
    if obs_dim % sensors or n_actions != 4:
        raise ValueError(f"mirror={sensors} needs obs_dim a multiple of it and the World's 4 actions, "
                         f"got obs_dim={obs_dim}, n_actions={n_actions}")
    order = np.arange(obs_dim).reshape(-1, sensors)[:, ::-1].ravel()   # each reading's sensors reversed
    return order, np.array([0, 1, 3, 2])                               # FORWARD, REVERSE, RIGHT, LEFT


#: what :meth:`MLPQ.for_world` sets beside :class:`MLPQConfig`'s defaults: the library's recipe
#: for a driver (docs/results/generalization.md records each choice and what it changed); the
#: paper's grid (qavoid.reproduce) keeps MLPQConfig's defaults and the reward scale alone
DRIVER_FIELDS = {"gamma": 0.98, "lr_end": 0.0}


def driver_fields(sensor_angles):
    """The fields :meth:`MLPQ.for_world` sets for a World with these sensor angles (radians)."""
    angles = np.asarray(sensor_angles, dtype=np.float64)
    fields = {"reward_scale": WORLD_REWARD_SCALE, **DRIVER_FIELDS}
    if np.allclose(np.sort(angles), np.sort(-angles), atol=1e-9):   # a fan the same in a mirror
        fields["mirror"] = len(angles)
    return fields
