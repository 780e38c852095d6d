"""A random generator's state as flat ``rng.*`` entries: the one form every ``state_dict`` uses.

The World, BatchWorld, QTable, MLPQ and ReplayBuffer keep a ``numpy.random.Generator``; their
``state_dict`` stores its state as flat entries beside their arrays, so that the whole state is
a flat dict of numpy arrays, numbers and strings that ``np.savez(path, **state)`` stores and
``np.load(path, allow_pickle=False)`` reads back. Under a prefix (``"rng"``; MLPQ's buffer's is
``"replay.rng"``) the entries are:

- ``rng.bit_generator``: the bit generator's class name, one of :data:`BIT_GENERATORS`;
- one ``rng.PATH`` per leaf of numpy's nested ``bit_generator.state``, ``PATH`` its keys
  joined by dots: integers as decimal strings (PCG64's are 128-bit, more than any numpy
  integer holds), arrays as arrays.

For ``default_rng``'s PCG64 that is ``rng.bit_generator``, ``rng.state.state``,
``rng.state.inc``, ``rng.has_uint32`` and ``rng.uinteger``. :func:`flatten` writes them,
:func:`entry_keys` lists (and checks) the ones a state's generator has, :func:`restore` builds the
generator back, exactly; a value read back from an .npz file (a 0-d array) is unwrapped.
numpy's own nested dict under ``"rng"`` is refused, saying what is expected.
"""
import re

import numpy as np

#: the bit generators numpy ships; a state naming another class is refused, never looked up
BIT_GENERATORS = ("PCG64", "PCG64DXSM", "Philox", "SFC64", "MT19937")

# the range of each integer leaf (by its path below the prefix) that numpy's bit generators can
# take; numpy itself does not check all of them (an MT19937 position past 624 reads past its key)
_INT_RANGES = {"has_uint32": (0, 1), "uinteger": (0, 2**32 - 1), "state.pos": (0, 624), "buffer_pos": (0, 4)}
_ANY_INT = (0, 2**128 - 1)
_DECIMAL = re.compile(r"[0-9]+")


def flatten(rng, prefix="rng"):
    """The flat ``{prefix}.*`` entries of ``rng``'s state (a Generator or a bit generator), as copies."""
    bit_generator = rng.bit_generator if isinstance(rng, np.random.Generator) else rng
    flat = {}

    def walk(path, value):
        if isinstance(value, dict):
            for key, item in value.items():
                walk(f"{path}.{key}", item)
        elif isinstance(value, np.ndarray):
            flat[path] = value.copy()
        elif isinstance(value, str):
            flat[path] = value
        else:                                     # an int, possibly 128-bit
            flat[path] = str(int(value))

    walk(prefix, bit_generator.state)
    return flat


def entry_keys(state, prefix="rng"):
    """The keys of the generator ``state`` holds under ``prefix``, ``{prefix}.bit_generator`` first.

    They follow from the class ``state[f"{prefix}.bit_generator"]`` names (PCG64's five, say).
    Raises ValueError, naming the key, when that name is missing or not one of
    :data:`BIT_GENERATORS`, when the state's ``{prefix}.*`` keys are not that class's (one
    missing, one of another class, a typo), or when the state holds numpy's nested dict under
    ``prefix`` instead of the flat entries. The values are checked by :func:`restore`.
    """
    name, leaves = _template(state, prefix)
    keys = [f"{prefix}.bit_generator"] + list(leaves)
    given = {k for k in state if isinstance(k, str) and k.startswith(prefix + ".")}
    missing, extra = sorted(set(keys) - given), sorted(given - set(keys))
    if missing or extra:
        raise ValueError(f"state[{keys[0]!r}] is {name!r}, whose entries are {keys}; the state "
                         + " and ".join(([f"has no {missing}"] if missing else []) +
                                        ([f"has {extra} as well"] if extra else [])))
    return keys


def restore(state, prefix="rng"):
    """The ``numpy.random.Generator`` whose :func:`flatten` entries ``state`` holds, exactly.

    Everything is checked before the generator is made: the class name and the keys
    (:func:`entry_keys`), integers as decimal strings (or ints) in the range the bit generator
    takes, arrays of its shape with integers its dtype holds. Raises ValueError naming the key.
    Nothing is changed: the generator returned is a new one.
    """
    keys = entry_keys(state, prefix)
    name = unwrap(state[keys[0]])
    bit_generator = getattr(np.random, name)()
    nested, fresh = bit_generator.state, flatten(bit_generator, prefix)
    for key in keys[1:]:
        path = key[len(prefix) + 1:]
        *parents, leaf = path.split(".")
        where = nested
        for part in parents:
            where = where[part]
        where[leaf] = _leaf(key, state[key], fresh[key], path)
    try:
        bit_generator.state = nested
    except (TypeError, ValueError, KeyError, OverflowError) as exc:
        raise ValueError(f"state[{prefix + '.*'!r}] is not a state of a {name} generator: numpy refused it "
                         f"({type(exc).__name__}: {exc})") from None
    return np.random.Generator(bit_generator)


def unwrap(value):
    """A 0-d array (as read back from .npz) or a numpy scalar as its Python value; anything else as it is."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return value.item()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _template(state, prefix):
    """``(name, {key: a fresh generator's leaf})`` for the class the state names under ``prefix``."""
    name_key = f"{prefix}.bit_generator"
    if prefix in state:
        raise ValueError(f"state[{prefix!r}] is refused: a state holds its generator as flat entries, {name_key!r} "
                         f"(the class name) and one '{prefix}.PATH' per leaf of numpy's bit_generator.state with "
                         f"integers as decimal strings (qavoid.generator_state.flatten writes them), not a nested "
                         f"dict under {prefix!r}")
    if name_key not in state:
        raise ValueError(f"state has no entry {name_key!r} (its generator's class, one of {BIT_GENERATORS})")
    name = unwrap(state[name_key])
    if not isinstance(name, str) or name not in BIT_GENERATORS:
        raise ValueError(f"state[{name_key!r}] must be one of {BIT_GENERATORS}, got {name!r}")
    fresh = flatten(getattr(np.random, name)(), prefix)
    del fresh[name_key]
    return name, fresh


def _leaf(key, value, like, path):
    """One entry's value as the bit generator takes it, shaped like the fresh generator's ``like``."""
    if isinstance(like, np.ndarray):
        a = np.asarray(value)
        info = np.iinfo(like.dtype)
        if a.shape != like.shape or a.dtype.kind not in "iu":
            raise ValueError(f"state[{key!r}] must be an integer array of shape {like.shape} (dtype {like.dtype}), "
                             f"got dtype {a.dtype} with shape {a.shape}")
        if a.size and (a.min() < info.min or a.max() > info.max):
            raise ValueError(f"state[{key!r}] must hold integers in {info.min}..{info.max} ({like.dtype}), "
                             f"got values from {a.min()} to {a.max()}")
        return a.astype(like.dtype)
    lo, hi = _INT_RANGES.get(path, _ANY_INT)
    plain = unwrap(value)
    if isinstance(plain, int) and not isinstance(plain, bool):
        plain = str(plain)
    if not isinstance(plain, str) or not _DECIMAL.fullmatch(plain) or not lo <= int(plain) <= hi:
        raise ValueError(f"state[{key!r}] must be an integer in {lo}..{'2**128 - 1' if hi == _ANY_INT[1] else hi} "
                         f"(as a decimal string), "
                         f"got {type(value).__name__} {value!r:.80}")
    return int(plain)
