"""Argument checks at the public boundary: one place for the checks every module repeats.

Each function takes the argument's ``name`` and ``value``, returns the value in its plain
Python type, and otherwise raises a ``ValueError`` (``TypeError`` where a whole kind of object
is wrong: an array of floats for actions, a string for a sequence) that names the argument,
the value given and what is accepted, e.g.
``ValueError: batch_size must be an integer >= 1, got 0``.

They are meant for constructors and once-per-call checks, not for inner loops: each costs
about a microsecond.
"""
import math
import operator
from collections.abc import Mapping

import numpy as np

from qavoid import generator_state


def integer(name, value, low=None, high=None):
    """``value`` as an ``int`` in ``[low, high]`` (either bound ``None``: unbounded).

    Booleans are refused (``True`` is not a count); numpy integers are accepted; floats,
    even whole ones, are refused.
    """
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer{_range_text(low, high)}, got {value!r}")
    try:
        n = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer{_range_text(low, high)}, got "
                         f"{type(value).__name__} {value!r}") from None
    if (low is not None and n < low) or (high is not None and n > high):
        raise ValueError(f"{name} must be an integer{_range_text(low, high)}, got {value!r}")
    return n


def number(name, value, low=None, high=None, low_open=False, high_open=False):
    """``value`` as a finite ``float`` in the interval given (bounds ``None``: unbounded).

    ``low_open`` / ``high_open`` exclude the bound itself. NaN and infinities are refused.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a finite number{_interval_text(low, high, low_open, high_open)}, "
                        f"got {type(value).__name__} {value!r}")
    x = float(value)
    ok = math.isfinite(x)
    if ok and low is not None:
        ok = x > low if low_open else x >= low
    if ok and high is not None:
        ok = x < high if high_open else x <= high
    if not ok:
        raise ValueError(f"{name} must be a finite number{_interval_text(low, high, low_open, high_open)}, "
                         f"got {value!r}")
    return x


def fraction(name, value):
    """A probability-like number in ``[0, 1]`` (epsilons, gamma, alpha, tau)."""
    return number(name, value, 0.0, 1.0)


def positive(name, value):
    """A finite number ``> 0`` (learning rates, scales)."""
    return number(name, value, 0.0, low_open=True)


def seed(name, value):
    """A seed for ``numpy.random.default_rng``: ``None``, an integer >= 0, or a Generator."""
    if value is None or isinstance(value, (np.random.Generator, np.random.SeedSequence)):
        return value
    return integer(name, value, 0)


def action(name, value, n_actions):
    """One discrete action as an ``int`` in ``0..n_actions-1``.

    Accepts Python and numpy integers (``Action.LEFT`` too) and 0-d integer arrays, as
    Gymnasium's ``Discrete(n).contains`` does; refuses booleans, floats (``np.array(2.7)``)
    and anything out of range.
    """
    if type(value) is int and 0 <= value < n_actions:  # the common case, fast
        return value
    if isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "iu":
        value = value[()]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer in 0..{n_actions - 1}, got "
                        f"{type(value).__name__} {value!r}")
    if not 0 <= value < n_actions:
        raise ValueError(f"{name} must be an integer in 0..{n_actions - 1}, got {value!r}")
    return int(value)


def actions(name, values, n_actions, shape=None):
    """An integer array of actions, each in ``0..n_actions-1`` (``shape`` checked if given)."""
    a = np.asarray(values)
    if a.dtype.kind not in "iu" or (shape is not None and a.shape != tuple(shape)):
        want = "an integer array" + ("" if shape is None else f" of shape {tuple(shape)}")
        raise TypeError(f"{name} must be {want}, got dtype {a.dtype} with shape {a.shape}")
    if a.size and (a.min() < 0 or a.max() >= n_actions):
        raise ValueError(f"{name} must hold integers in 0..{n_actions - 1}, got values from "
                         f"{a.min()} to {a.max()}")
    return a


def observation(name, value, obs_dim, batch=False, dtype=None):
    """A finite float observation: shape ``(obs_dim,)``, or ``(B, obs_dim)`` with ``batch=True``.

    Returns it as an array (no copy when it already is one). Refuses other shapes, non-number
    dtypes and NaN or infinite entries (one NaN would turn every weight of a network NaN).
    ``dtype``: the float type it will be stored in; an entry finite here but not there (1e40
    for float32) is refused too.
    """
    x = np.asarray(value)
    want = (obs_dim,) if not batch else ("B", obs_dim)
    if x.dtype.kind not in "fiub" or x.ndim != len(want) or x.shape[-1] != obs_dim:
        raise ValueError(f"{name} must be a number array of shape {_shape_text(want)}, got "
                         f"dtype {x.dtype} with shape {x.shape}")
    if x.dtype.kind == "f":
        narrower = dtype is not None and np.dtype(dtype).itemsize < x.dtype.itemsize
        if not _all_finite(x, np.dtype(dtype) if narrower else None):
            if not np.isfinite(x).all():  # the rare path: no shortcut (its squares could overflow)
                raise ValueError(f"{name} must be finite, got {_first_bad(x)} in {name}")
            stored_numbers(name, x, dtype)  # finite, but not in the narrower type: says so
    return x


def finite_numbers(name, value, shape=None):
    """A float array of finite numbers (rewards, weights), ``shape`` checked if given."""
    x = np.asarray(value)
    if x.dtype.kind not in "fiub" or (shape is not None and x.shape != tuple(shape)):
        want = "numbers" + ("" if shape is None else f" of shape {tuple(shape)}")
        raise ValueError(f"{name} must be {want}, got dtype {x.dtype} with shape {x.shape}")
    if x.dtype.kind == "f" and not np.isfinite(x).all():  # not the dot-product shortcut: 1e300 would warn
        raise ValueError(f"{name} must be finite, got {_first_bad(x)}")
    return x


def _all_finite(x, stored=None):
    """True when every entry of the float array ``x`` is finite (and, given ``stored``, fits that float type).

    The sum of squares is finite exactly when every entry is, unless the squares overflow
    (entries beyond about 1e19 in float32, where numpy also warns of the overflow): one dot
    product (about 1 us, a third of ``np.isfinite(x).all()`` on an observation) decides the
    common case, ``np.isfinite`` the rare rest. With ``stored`` (a narrower float dtype), a sum
    of squares up to that type's largest value squared proves every entry fits in it.
    """
    flat = x.reshape(-1)
    if stored is not None:
        largest = float(np.finfo(stored).max)
        with np.errstate(over="ignore", invalid="ignore"):  # 1e300 squared: refused below, not warned about
            total = float(flat.dot(flat))
        if total <= largest * largest:  # (3.4e38)^2 = 1.2e77: still a float64
            return True
        return bool(np.isfinite(flat).all()) and float(np.abs(flat).max()) <= largest
    total = float(flat.dot(flat))
    return math.isfinite(total) or bool(np.isfinite(flat).all())


def int_sequence(name, value, low=1, allow_empty=True):
    """A tuple of ints, each ``>= low``, from a sequence (not a string: ``"256"`` is refused)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise TypeError(f"{name} must be a sequence of integers >= {low}, e.g. (256,) or [128, 128], "
                        f"got {type(value).__name__} {value!r}")
    items = tuple(value)
    out = tuple(integer(f"{name}[{i}]", v, low) for i, v in enumerate(items))
    if not out and not allow_empty:
        raise ValueError(f"{name} must be a non-empty sequence of integers >= {low}, got {value!r}")
    return out


def state_keys(what, state, keys, optional=(), exact=False, generators=()):
    """``state`` as a dict, after checking it holds ``keys`` (for ``load_state_dict``).

    ``state`` is a dict or another mapping, such as ``np.load(path, allow_pickle=False)`` of a
    state saved with ``np.savez(path, **state)`` (read once into the dict returned).
    ``generators``: the prefixes (``"rng"``) under which the state holds a generator as flat
    entries (:mod:`qavoid.generator_state`); the entries of the class each names are known keys
    (:func:`qavoid.generator_state.restore`, which the caller runs, checks that they are all
    there and what they hold). With ``exact=True`` it may hold nothing but these keys and
    ``optional``: an unknown key is refused, naming it (a typo or another object's state is
    never ignored). Every ``load_state_dict`` of the library follows that policy.
    """
    if not isinstance(state, Mapping):
        raise TypeError(f"{what} must be a dict (from state_dict()), got {type(state).__name__}")
    if not isinstance(state, dict):
        state = {k: state[k] for k in state}
    entries = [k for prefix in generators for k in generator_state.entry_keys(state, prefix)]
    missing = [k for k in keys if k not in state]
    if missing:
        raise ValueError(f"{what} is missing {missing}; it holds {sorted(map(str, state))}")
    if exact:
        known = set(keys) | set(optional) | set(entries)
        unknown = sorted(str(k) for k in state if k not in known)
        if unknown:
            raise ValueError(f"{what} holds unknown key(s) {unknown}; it holds exactly {sorted(known)}")
    return state


def boolean(name, value):
    """``value`` as a ``bool``: ``True``/``False``, numpy booleans, or the integers 0 and 1.

    Anything else is refused: ``"no"`` (a non-empty string, which ``bool()`` calls True),
    ``None``, ``7``, ``0.5``, floats even when whole.
    """
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "biu":
        value = value[()]
        if isinstance(value, np.bool_):
            return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise TypeError(f"{name} must be True or False (or 0 / 1), got {type(value).__name__} {value!r}")


def flags(name, value, shape=None):
    """An array of 0/1 flags (``terminated``): booleans, or integers or floats that are all 0 or 1."""
    x = np.asarray(value)
    if x.dtype.kind not in "biuf" or (shape is not None and x.shape != tuple(shape)):
        want = "an array of booleans (0 / 1)" + ("" if shape is None else f" of shape {tuple(shape)}")
        raise ValueError(f"{name} must be {want}, got dtype {x.dtype} with shape {x.shape}")
    if x.dtype.kind != "b" and x.size:
        bad = np.flatnonzero((x != 0) & (x != 1))
        if bad.size:
            raise ValueError(f"{name} must hold only 0 and 1 (True / False), got {x.ravel()[bad[0]].item()!r} "
                             f"at flat index {bad[0]}")
    return x.astype(bool)


def integers(name, value, shape=None, low=None, high=None):
    """An integer array (dtype kind ``i``/``u``; not bool, not float) in ``[low, high]``."""
    x = np.asarray(value)
    if x.dtype.kind not in "iu" or (shape is not None and x.shape != tuple(shape)):
        want = "an integer array" + ("" if shape is None else f" of shape {tuple(shape)}")
        raise ValueError(f"{name} must be {want}, got dtype {x.dtype} with shape {x.shape}")
    if x.size and ((low is not None and x.min() < low) or (high is not None and x.max() > high)):
        raise ValueError(f"{name} must hold integers{_range_text(low, high)}, got values from "
                         f"{x.min()} to {x.max()}")
    return x


def stored_numbers(name, value, dtype, shape=None, low=None):
    """A number array that is finite once stored as ``dtype`` (float32: ``|x| <= 3.4e38``), ``>= low``.

    ``1e40`` is finite in float64 and ``inf`` in a float32 array: it is refused here, naming the
    dtype, instead of turning into ``inf`` where it is stored.
    """
    x = finite_numbers(name, value, shape)
    dtype = np.dtype(dtype)
    if x.size and x.dtype.kind in "fiu" and dtype.kind == "f":
        biggest = float(np.abs(x).max())
        if biggest > float(np.finfo(dtype).max):
            raise ValueError(f"{name} must fit in {dtype} (|x| <= {float(np.finfo(dtype).max):.3g}), "
                             f"got a value of magnitude {biggest:.3g}")
    if low is not None and x.size and x.min() < low:
        raise ValueError(f"{name} must be >= {low}, got {x.min().item()!r} at flat index {int(np.argmin(x))}")
    return x


# ---- message helpers -------------------------------------------------------------------
def _range_text(low, high):
    if low is not None and high is not None:
        return f" in {low}..{high}"
    if low is not None:
        return f" >= {low}"
    if high is not None:
        return f" <= {high}"
    return ""


def _interval_text(low, high, low_open, high_open):
    if low is None and high is None:
        return ""
    if high is None:
        return f" {'>' if low_open else '>='} {low:g}"
    if low is None:
        return f" {'<' if high_open else '<='} {high:g}"
    return f" in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def _shape_text(shape):
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _first_bad(x):
    bad = np.flatnonzero(~np.isfinite(x.ravel()))
    return f"{float(x.ravel()[bad[0]])!r} at flat index {bad[0]} ({len(bad)} non-finite value(s))"
