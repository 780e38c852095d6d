"""qavoid: obstacle avoidance with Q-learning on a simulated car, from scratch in numpy.

A rebuild of Arvinda & Senthilnath (2018): a top-down town with a car and ultrasonic
sensors (:class:`World`), tabular Q-learning (:class:`QTable`, the paper's Algorithm 1),
Q-learning with a hand-written multi-layer perceptron (:class:`MLPQ`, Algorithm 2), the
paper's evaluation (:func:`evaluate`) and its Raspberry Pi stop-go car (:mod:`qavoid.pi`).

The public names are loaded on first use, so ``import qavoid`` needs numpy only and stays
fast; pygame and matplotlib are imported only by the functions that draw.
"""

from importlib import import_module

__version__ = "0.1.0"

# public name -> module that defines it (loaded lazily, PEP 562)
_EXPORTS = {
    "World": "qavoid.world",
    "BatchWorld": "qavoid.world",
    "Action": "qavoid.world",
    "QTable": "qavoid.qtable",
    "Discretiser": "qavoid.qtable",
    "MLP": "qavoid.mlp",
    "ReplayBuffer": "qavoid.replay",
    "MLPQ": "qavoid.mlpq",
    "MLPQConfig": "qavoid.mlpq",
    "train": "qavoid.training",
    "History": "qavoid.training",
    "evaluate": "qavoid.evaluation",
    "Report": "qavoid.evaluation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'qavoid' has no attribute {name!r}") from None
    value = getattr(import_module(module), name)
    globals()[name] = value  # cache: later lookups skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
