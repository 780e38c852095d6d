"""The World's state as a plain dict: configuration, generator and cars, for .npz files.

:meth:`World.state_dict` and :meth:`BatchWorld.state_dict` return a flat ``dict`` whose
values are numpy arrays, numbers and strings only, so ``np.savez(path, **state)`` stores it
and ``np.load(path, allow_pickle=False)`` reads it back; ``load_state_dict`` accepts either
(a value read from an .npz file is a 0-d array, which is unwrapped). Keys:

- configuration: ``kind`` ("World" or "BatchWorld"), ``layout``, ``n_cars``,
  ``sensor_angles`` (n_sensors,) radians, and one ``option.NAME`` per World option
  (``None`` is stored as the string ``"None"``, the only option that may be None being
  ``layout_seed``). A state loads only into a World of the same configuration.
- generator: ``rng.bit_generator`` (its class name, e.g. "PCG64") and one ``rng.PATH``
  per leaf of numpy's ``bit_generator.state`` (a nested dict): integers as decimal
  strings, since PCG64's are 128-bit and no numpy integer holds them; arrays as arrays.
- cars: ``started`` (bool: reset has been called), ``poses`` (N, 3) float64 x, y, heading
  (metres, radians), ``steps`` (N,) int64, ``distances`` (N, n_sensors) float64 metres,
  ``done`` (N,) bool.
"""

import numpy as np

# the generators numpy ships; a state naming another is refused rather than looked up
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "Philox", "SFC64", "MT19937")


def plain(value):
    """A value as stored: a 0-d array (as read back from .npz) unwrapped to a number/str."""
    if value is None:
        return "None"
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return value.item()
    if isinstance(value, np.generic):
        return value.item()
    return value


def generator_state(rng):
    """The flat ``rng.*`` entries of a ``numpy.random.Generator``'s state."""
    flat = {}

    def walk(prefix, value):
        if isinstance(value, dict):
            for key, item in value.items():
                walk(f"{prefix}.{key}", item)
        elif isinstance(value, np.ndarray):
            flat[prefix] = value.copy()
        elif isinstance(value, str):
            flat[prefix] = value
        else:                                     # an int, possibly 128-bit
            flat[prefix] = str(int(value))

    walk("rng", rng.bit_generator.state)
    return flat


def generator_from_state(state):
    """The ``numpy.random.Generator`` that :func:`generator_state` described (exactly)."""
    name = plain(state.get("rng.bit_generator"))
    if name not in _BIT_GENERATORS:
        raise ValueError(f"state['rng.bit_generator'] must be one of {_BIT_GENERATORS}, "
                         f"got {name!r}")
    bit_generator = getattr(np.random, name)()

    def fill(prefix, template):
        # the fresh generator's own state gives the structure and the type of every leaf
        if isinstance(template, dict):
            return {key: fill(f"{prefix}.{key}", item) for key, item in template.items()}
        if prefix not in state:
            raise ValueError(f"state has no entry {prefix!r} for its {name} generator")
        value = state[prefix]
        if isinstance(template, np.ndarray):
            return np.asarray(value, dtype=template.dtype)
        if isinstance(template, str):
            return str(plain(value))
        try:
            return int(str(plain(value)))
        except ValueError:
            raise ValueError(f"state[{prefix!r}] must be an integer (as a decimal string), "
                             f"got {value!r}") from None

    bit_generator.state = fill("rng", bit_generator.state)
    return np.random.Generator(bit_generator)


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


def cars_from_state(state, n_cars, n_sensors):
    """The checked car arrays of a state: (started, poses, steps, distances, done)."""
    for key in ("started", "poses", "steps", "distances", "done"):
        if key not in state:
            raise ValueError(f"state has no entry {key!r}")
    started = bool(plain(state["started"]))
    shapes = {"poses": ((n_cars, 3), "f"), "steps": ((n_cars,), "iu"),
              "distances": ((n_cars, n_sensors), "f"), "done": ((n_cars,), "b")}
    arrays = {}
    for key, (shape, kinds) in shapes.items():
        value = np.asarray(state[key])
        if value.shape != shape or value.dtype.kind not in kinds:
            raise ValueError(f"state[{key!r}] must be an array of shape {shape} and kind "
                             f"{kinds!r}, got shape {value.shape} and dtype {value.dtype}")
        if kinds == "f" and started and not np.isfinite(value).all():
            raise ValueError(f"state[{key!r}] must be finite, got {value!r}")
        arrays[key] = value.copy()
    if started and (arrays["steps"] < 0).any():
        raise ValueError(f"state['steps'] must be >= 0, got {arrays['steps']!r}")
    return (started, arrays["poses"].astype(np.float64), arrays["steps"].astype(np.int64),
            arrays["distances"].astype(np.float64), arrays["done"].astype(bool))
