"""The World's options and sensors: defaults, units, and the one check of each.

numpy only. :data:`DEFAULT_OPTIONS` lists every keyword option of ``World`` and
``BatchWorld`` with its default; :func:`check_options` and :func:`check_sensors` turn what a
user passed into checked values, or raise ValueError/TypeError naming the option, the value
given and what is accepted.
"""
import math

import numpy as np

from qavoid.kinematics import MAX_PIECE_TURN, pieces_of
from qavoid.rewards import REWARDS

# sensor angles in degrees, counter-clockwise from the car's heading (paper, Table 1);
# listed right to left, which is the order of the observation
SENSOR_PRESETS_DEG = {
    3: (-45.0, 0.0, 45.0),
    5: (-75.0, -45.0, 0.0, 45.0, 75.0),
    7: (-75.0, -60.0, -45.0, 0.0, 45.0, 60.0, 75.0),
}

#: the options accepted by World and BatchWorld, with their defaults (units in the name or doc)
DEFAULT_OPTIONS = {
    "dt": 0.1,              # control step, seconds: at 10 m/s the car moves 1 m a step
    "speed": 10.0,          # m/s, the paper's fixed speed (forward and reverse)
    "turn_rate": 1.5,       # rad/s while turning: a turning circle of radius 6.7 m
    "max_steps": 1000,      # an episode is truncated after this many steps (1 km)
    "max_range": 30.0,      # m, the sensors' range (paper, section 3)
    "cone_deg": 15.0,       # full opening angle of each ultrasonic sensor (HC-SR04: ~15 deg)
    "rays_per_sensor": 3,   # rays spread across the cone; the reading is their minimum (1 = one ray)
    "noise_std": 0.0,       # m, Gaussian noise added to each reading (seeded), then clipped
    "reward": "paper",      # "paper": +5 a crash-free step; "progress": pays for distance gained
    "reward_reverse": 5.0,  # reward="paper" only: a crash-free step backwards (paper: +5, as any step)
    "car_length": 4.5,      # m
    "car_width": 1.8,       # m
    "layout_seed": 0,       # layout="random" only: the seed of the (first) town
    "towns": 1,             # layout="random" only: the pool of towns layout_seed ... + towns - 1
    "px_per_m": 4.0,        # rendering scale
    "view_m": None,         # rendering: None draws the whole town, a width in m follows the car
    "traffic": 0,           # other cars driving the roads (qavoid.traffic), per learning car
    "pedestrians": 0,       # pedestrians crossing the roads, per learning car
    "obs_history": 1,       # the observation stacks the last k readings, newest first
}

# Bounds beyond which a World is meaningless or unbounded in time or memory (the reason is in
# each error message).
MAX_TOWNS = 256           # each town ~0.1 s to build and 2-3 MB (index, start readings); 256: ~0.7 GB
MAX_PIECES = 1000         # pieces a step is cut into (see qavoid.kinematics): crash tests per step
MAX_RANGE_M = 1000.0      # readings are distance / max_range: a larger range reads ~0 everywhere
MAX_OBS_HISTORY = 100     # stacked readings per observation
MAX_MOVERS = 200          # traffic or pedestrians per car (a town holds one car per 12 m of lane)
MAX_RAYS = 64             # rays per sensor cone


def _is_number(v):
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def check_sensors(sensors):
    """Sensor angles in radians (float64 (n,)) from an int preset (3, 5, 7) or a sequence of radians."""
    if isinstance(sensors, (bool, np.bool_)):
        raise TypeError(f"sensors must be 3, 5, 7 or a sequence of angles in radians, got {sensors!r}")
    if isinstance(sensors, (int, np.integer)):
        if int(sensors) not in SENSOR_PRESETS_DEG:
            raise ValueError(f"sensors must be 3, 5 or 7 (or a sequence of angles in radians), "
                             f"got {sensors!r}")
        return np.radians(SENSOR_PRESETS_DEG[int(sensors)])
    try:
        angles = np.asarray(sensors, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"sensors must be 3, 5, 7 or a sequence of angles in radians, "
                        f"got {sensors!r}") from None
    if angles.ndim != 1 or not 1 <= len(angles) <= 32 or not np.all(np.isfinite(angles)):
        raise ValueError(f"sensors as angles must be a 1-D sequence of 1 to 32 finite angles in "
                         f"radians, got {sensors!r}")
    if np.any(np.abs(angles) > np.pi):
        raise ValueError(f"sensor angles must lie in [-pi, pi] radians, got {sensors!r}")
    return angles


def check_options(options, layout="random"):
    """The options ``options`` (a dict) merged into :data:`DEFAULT_OPTIONS` and checked.

    ``layout`` is the World's layout name: ``layout_seed`` and ``towns`` apply to
    ``"random"`` only. Returns a new dict of every option.
    """
    unknown = sorted(set(options) - set(DEFAULT_OPTIONS))
    if unknown:
        raise ValueError(f"unknown World option(s) {unknown}; valid options are "
                         f"{sorted(DEFAULT_OPTIONS)}")
    opts = dict(DEFAULT_OPTIONS, **options)
    for name in ("dt", "speed", "max_range", "car_length", "car_width", "px_per_m"):
        v = opts[name]
        if not _is_number(v) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"option {name} must be a positive number, got {v!r}")
        opts[name] = float(v)
    if not isinstance(opts["reward"], str) or opts["reward"] not in REWARDS:
        raise ValueError(f"option reward must be one of {REWARDS}, got {opts['reward']!r}")
    if opts["reward"] != "paper" and "reward_reverse" in options:
        raise ValueError(f"option reward_reverse applies to reward='paper' only, "
                         f"got reward={opts['reward']!r} with reward_reverse={options['reward_reverse']!r}")
    r = opts["reward_reverse"]
    if not _is_number(r) or not math.isfinite(r):
        raise ValueError(f"option reward_reverse must be a finite number, got {r!r}")
    opts["reward_reverse"] = float(r)
    for name in ("turn_rate", "noise_std"):
        v = opts[name]
        if not _is_number(v) or not math.isfinite(v) or v < 0:
            raise ValueError(f"option {name} must be a number >= 0, got {v!r}")
        opts[name] = float(v)
    c = opts["cone_deg"]
    if not _is_number(c) or not 0 <= c < 180:
        raise ValueError(f"option cone_deg must be a number in [0, 180), got {c!r}")
    for name, least, most, why in (
            ("max_steps", 1, None, ""),
            ("rays_per_sensor", 1, MAX_RAYS, "each ray is cast every step"),
            ("obs_history", 1, MAX_OBS_HISTORY, "each stacked reading is kept for every car"),
            ("traffic", 0, MAX_MOVERS, "a town holds one car per 12 m of lane"),
            ("pedestrians", 0, MAX_MOVERS, "each is cast and collision-tested every step"),
            ("layout_seed", 0, None, ""),
            ("towns", 1, MAX_TOWNS, "each town is built and indexed up front, up to ~0.1 s and 2-3 MB each")):
        v = opts[name]
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < least:
            raise ValueError(f"option {name} must be an integer >= {least}, got {v!r}")
        if most is not None and v > most:
            raise ValueError(f"option {name} must be at most {most} ({why}), got {v!r}")
        opts[name] = int(v)
    if opts["max_range"] > MAX_RANGE_M:
        raise ValueError(f"option max_range must be at most {MAX_RANGE_M:g} m (the observation is "
                         f"distance / max_range, so a larger range reads ~0 everywhere), got {opts['max_range']!r}")
    pieces = int(pieces_of(opts["speed"], opts["turn_rate"], opts["dt"], opts["car_length"]))
    if pieces > MAX_PIECES:
        raise ValueError(f"options speed={opts['speed']:g}, dt={opts['dt']:g}, turn_rate={opts['turn_rate']:g} "
                         f"and car_length={opts['car_length']:g} cut a step into {pieces:,} crash-tested pieces "
                         f"(a piece moves at most car_length / 2 and turns at most {MAX_PIECE_TURN} rad); "
                         f"at most {MAX_PIECES} are accepted")
    if layout != "random":
        for name in ("layout_seed", "towns"):
            if name in options and options[name] != DEFAULT_OPTIONS[name]:
                raise ValueError(f"option {name} applies to layout='random' only, got layout={layout!r} "
                                 f"with {name}={options[name]!r}")
    if opts["towns"] > 1 and (opts["traffic"] or opts["pedestrians"]):
        raise ValueError(f"option towns > 1 cannot be combined with traffic or pedestrians (the movers "
                         f"drive one town's roads), got towns={opts['towns']}, traffic={opts['traffic']}, "
                         f"pedestrians={opts['pedestrians']}")
    from qavoid.render import check_view_m  # numpy only: render imports pygame lazily

    opts["view_m"] = check_view_m(opts["view_m"])
    return opts
