"""The World's state as a plain dict: configuration, generator and cars, for .npz files.

:meth:`World.state_dict` and :meth:`BatchWorld.state_dict` return a flat ``dict`` whose
values are numpy arrays, numbers and strings only, so ``np.savez(path, **state)`` stores it
and ``np.load(path, allow_pickle=False)`` reads it back; ``load_state_dict`` accepts either
(a value read from an .npz file is a 0-d array, which is unwrapped). Keys:

- configuration: ``kind`` ("World" or "BatchWorld"), ``layout``, ``n_cars``,
  ``sensor_angles`` (n_sensors,) radians, and one ``option.NAME`` per World option
  (``None`` is stored as the string ``"None"``, the only option that may be None being
  ``view_m``). A state loads only into a World of the same configuration.
- generator: ``rng.bit_generator`` (its class name, e.g. "PCG64") and one ``rng.PATH``
  per leaf of numpy's ``bit_generator.state`` (a nested dict): integers as decimal
  strings, since PCG64's are 128-bit and no numpy integer holds them; arrays as arrays.
  The form every state_dict of the library uses (:mod:`qavoid.generator_state`); a state
  may hold any of numpy's bit generators, and the World continues with the one it holds.
- cars: ``started`` (bool: reset has been called), ``poses`` (N, 3) float64 x, y, heading
  (metres, radians, in the car's own town's coordinates), ``town`` (N,) int64 (the car's
  town, an index into the World's pool of option ``towns``), ``steps`` (N,) int64,
  ``distances`` (N, n_sensors) float64 metres, ``done`` (N,) bool.
"""

from typing import NamedTuple

import numpy as np

from qavoid import generator_state


def plain(value):
    """A value as stored: a 0-d array (as read back from .npz) unwrapped to a number/str."""
    return "None" if value is None else generator_state.unwrap(value)


def describe(state):
    """``"layout 'train' with 7 sensors"``: how an error message names a configuration."""
    return (f"layout {plain(state['layout'])!r} with "
            f"{len(np.atleast_1d(state['sensor_angles']))} sensors")


def config_differences(expected, given):
    """The configuration keys whose values differ between two states (sorted)."""
    keys = sorted(k for k in set(expected) | set(given)
                  if k in ("kind", "layout", "n_cars", "sensor_angles") or k.startswith("option."))
    differ = []
    for key in keys:
        if key not in expected or key not in given:
            differ.append(key)
        elif key == "sensor_angles":
            a, b = np.asarray(expected[key]), np.asarray(given[key])
            if a.shape != b.shape or not np.array_equal(a, b):
                differ.append(key)
        elif plain(expected[key]) != plain(given[key]):
            differ.append(key)
    return differ


def check_config(expected, given, kind):
    """Refuse (ValueError) a state whose configuration is not ``expected``'s, saying how."""
    differ = config_differences(expected, given)
    if not differ:
        return
    if "layout" not in given or "sensor_angles" not in given:
        raise ValueError(f"the state has no World configuration (layout, sensor_angles); "
                         f"missing or different: {differ}")

    def listing(state):
        parts = [f"{k.removeprefix('option.')}={plain(state[k])!r}" for k in differ
                 if k in state and k not in ("layout", "sensor_angles")]
        return describe(state) + (f" ({', '.join(parts)})" if parts else "")

    raise ValueError(f"the state is of {listing(given)}; this {kind} is {listing(expected)}. "
                     f"Make a {kind} with the state's configuration to load it")


class Cars(NamedTuple):
    """The checked car arrays of a state (see :func:`cars_from_state`)."""

    started: bool
    poses: np.ndarray
    town: np.ndarray
    steps: np.ndarray
    distances: np.ndarray
    done: np.ndarray


def array_entry(state, key, like):
    """``state[key]`` as an array of ``like``'s shape and dtype, finite if a float (ValueError)."""
    if key not in state:
        raise ValueError(f"state has no entry {key!r}")
    value = np.asarray(state[key])
    kinds = {"f": "f", "i": "iu", "u": "iu", "b": "b"}[like.dtype.kind]
    if value.shape != like.shape or value.dtype.kind not in kinds \
            or (value.dtype.kind == "f" and not np.isfinite(value).all()):
        raise ValueError(f"state[{key!r}] must be a finite array of shape {like.shape} and "
                         f"dtype {like.dtype}, got shape {value.shape} and dtype {value.dtype}")
    return value.astype(like.dtype)


def cars_from_state(state, n_cars, n_sensors, n_towns, max_range, max_steps):
    """The checked car arrays of a state, as :class:`Cars`: ``started`` a bool, towns in
    0..n_towns-1, steps in 0..max_steps, readings in [0, max_range] metres (ValueError)."""
    for key in ("started", "poses", "town", "steps", "distances", "done"):
        if key not in state:
            raise ValueError(f"state has no entry {key!r}")
    started = plain(state["started"])
    if not isinstance(started, (bool, np.bool_)):
        raise ValueError(f"state['started'] must be a bool, got {started!r}")
    started = bool(started)
    like = {"poses": np.zeros((n_cars, 3)), "town": np.zeros(n_cars, dtype=np.int64),
            "steps": np.zeros(n_cars, dtype=np.int64), "distances": np.zeros((n_cars, n_sensors)),
            "done": np.zeros(n_cars, dtype=bool)}
    arrays = {key: array_entry(state, key, value) for key, value in like.items()}
    for key, lo, hi in (("town", 0, n_towns - 1), ("steps", 0, max_steps),
                        ("distances", 0.0, max_range)):
        v = arrays[key]
        if not ((v >= lo) & (v <= hi)).all():
            raise ValueError(f"state[{key!r}] must lie in [{lo}, {hi}], got {v!r}")
    if (np.abs(arrays["poses"][:, 2]) > np.pi).any():
        raise ValueError(f"state['poses'] headings must lie in [-pi, pi], got {arrays['poses'][:, 2]!r}")
    return Cars(started, **arrays)


class EngineState:
    """The plain state of :class:`qavoid.engine.Engine` (World and BatchWorld): the methods the
    engine inherits to save and load itself, as the functions above describe and check it."""
    def _config_state(self):
        config = {"kind": type(self).__name__, "layout": self.layout_name,
                  "n_cars": self._n, "sensor_angles": self.sensor_angles.copy()}
        config.update({f"option.{k}": plain(v) for k, v in self.options.items()})
        return config

    def state_dict(self):
        """Everything needed to continue exactly where this World is, as a plain dict.

        Configuration (kind, layout, n_cars, sensor angles, every option), the generator's
        state and the cars' poses, towns, step counters, current readings and done flags: numpy
        arrays, numbers and strings only, so ``np.savez(path, **state)`` saves it and
        ``np.load(path, allow_pickle=False)`` reads it back. Keys: see
        :mod:`qavoid.worldstate`; with ``obs_history`` > 1 also ``history`` (N, k, n_sensors)
        metres, with traffic also the movers' arrays ``movers.NAME`` (see
        :meth:`qavoid.traffic.Movers.state_dict`). The arrays are copies.
        """
        state = self._config_state()
        state.update(generator_state.flatten(self._rng))
        started = self._poses is not None
        state.update({
            "started": started,
            "poses": self._poses.copy() if started else np.zeros((self._n, 3)),
            "town": self._town.copy(),
            "steps": self._steps.copy(),
            "distances": (self._distances.copy() if started
                          else np.full((self._n, self.n_sensors), self.max_range)),
            "done": self._done.copy()})
        if self.obs_history > 1:
            state["history"] = (self._history.copy() if started else
                                np.full((self._n, self.obs_history, self.n_sensors), self.max_range))
        if self._movers is not None:
            state.update({f"movers.{k}": v for k, v in self._movers.state_dict().items()})
        return state

    def load_state_dict(self, state):
        """Continue from ``state`` (what :meth:`state_dict` returned, or its .npz read back).

        The whole state is checked first (its configuration against this World's, every key,
        shape, dtype and range, the cars on the road of their towns), then assigned: a refused
        state leaves the World exactly as it was. Raises ValueError naming what is wrong.
        """
        if not hasattr(state, "keys"):
            raise TypeError(f"state must be a dict (or an .npz file's mapping), got "
                            f"{type(state).__name__}")
        state = {k: state[k] for k in state.keys()}
        check_config(self._config_state(), state, type(self).__name__)
        own = self.state_dict()
        # the generator's entries are those of the class the state names, which may be another than this World's
        known = {k for k in own if not k.startswith("rng.")} | set(generator_state.entry_keys(state))
        unknown = sorted(set(state) - known)
        if unknown:
            raise ValueError(f"state has entries this {type(self).__name__} does not know: {unknown}")
        rng = generator_state.restore(state)
        cars = cars_from_state(state, self._n, self.n_sensors, self.n_towns,
                                          self.max_range, self.max_steps)
        if cars.started:
            for i in range(self._n):
                try:
                    self._check_pose(cars.poses[i], int(cars.town[i]))
                except ValueError as exc:
                    raise ValueError(f"state['poses'][{i}] {tuple(cars.poses[i].tolist())} is not a "
                                     f"car on the road of town {int(cars.town[i])}: {exc}") from None
        history = None
        if self.obs_history > 1:
            history = array_entry(state, "history", own["history"])
            if not ((history >= 0) & (history <= self.max_range)).all():
                raise ValueError(f"state['history'] must hold readings in [0, {self.max_range:g}] m")
        movers = None
        if self._movers is not None:
            movers = self._movers.check_state({k[len("movers."):]: state.get(k) for k in own
                                               if k.startswith("movers.")})
        self._rng = rng
        self._poses, self._distances = (cars.poses, cars.distances) if cars.started else (None, None)
        self._town, self._steps, self._done = cars.town, cars.steps, cars.done
        self._history = history if cars.started else None
        if movers is not None:
            self._movers.load_state_dict(movers)
