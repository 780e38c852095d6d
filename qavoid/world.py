"""The urban World: a car with ultrasonic sensors driving a top-down town at 10 m/s.

:class:`World` is one car with a Gymnasium-style interface; :class:`BatchWorld` steps many
cars in one vectorised call (what fast training uses). Both share the town, the sensor
model and the car model defined here; ray casting and collision tests are in
:mod:`qavoid.scene` (the indexed town, on the formulas of :mod:`qavoid.geometry`), the towns
in :mod:`qavoid.layouts`, the drawing in :mod:`qavoid.render`.
"""

import math
from enum import IntEnum

import numpy as np

from qavoid.layouts import BORDER, LAYOUT_NAMES, OBSTACLE, make_layout
from qavoid.geometry import point_in_polygon, scalar_cos, scalar_sin
from qavoid.scene import Scene
from qavoid import worldstate


class Action(IntEnum):
    """The paper's four actions, in the paper's order. LEFT and RIGHT turn while moving forward."""

    FORWARD = 0
    REVERSE = 1
    LEFT = 2
    RIGHT = 3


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
    "reward": "paper",      # "paper": +5 a crash-free step; "progress": pays for distance gained (REWARDS)
    "reward_reverse": 5.0,  # reward="paper" only: a crash-free step backwards (paper: +5, as any step)
    "car_length": 4.5,      # m
    "car_width": 1.8,       # m
    "layout_seed": None,    # seed of the town for layout="random"
    "px_per_m": 4.0,        # rendering scale
    "view_m": None,         # rendering: None draws the whole town, a width in m follows the car
    "traffic": 0,           # other cars driving the roads (qavoid.traffic), per learning car
    "pedestrians": 0,       # pedestrians crossing the roads, per learning car
    "obs_history": 1,       # the observation stacks the last k readings, newest first
}

REWARD_STEP = 5.0       # every step without a crash (paper, section 3)
REWARD_CRASH = -500.0   # a crash (obstacle, border, another car, a pedestrian); ends the episode

#: the reward functions of option ``reward``; both cost REWARD_CRASH for a crash
REWARDS = ("paper", "progress")


#: under reward "progress", a metre driven backwards costs this many metres of forward progress
REVERSE_COST = 4.0


def step_reward(reward, v, w, dt, speed, turn_rate, reward_reverse=REWARD_STEP):
    """The reward of a crash-free step at forward speed ``v`` (m/s) and yaw rate ``w`` (rad/s).

    ``"paper"``: +5 whatever the car did (``reward_reverse`` when it drove backwards).

    ``"progress"``: +5 per step's worth of *progress*: the metres driven forwards, minus
    ``REVERSE_COST`` (4) times the metres driven backwards, minus the distance a turn of the
    same angle takes at the tightest turning radius ``speed / turn_rate``::

        progress_m = max(v, 0) * dt - REVERSE_COST * max(-v, 0) * dt - (speed / turn_rate) * |w| * dt
        reward     = 5 * progress_m / (speed * dt)

    FORWARD earns +5, REVERSE -20 (so a forward-back pair loses 15: rocking is worse than doing
    nothing), a full-lock LEFT or RIGHT earns 0 (so circling in place earns 0), standing still
    earns 0. Only driving on along the roads pays; reversing still beats a crash (-500), so the
    car backs away when it must. Works on arrays (the batched step uses it once per action).
    """
    if reward == "paper":
        return np.where(np.asarray(v) < 0, reward_reverse, REWARD_STEP)
    v = np.asarray(v, dtype=np.float64)
    moved = np.where(v < 0, REVERSE_COST * v, v) / speed   # forward metres, reverse at 4x, per speed * dt
    turned = np.abs(w) / turn_rate if turn_rate > 0 else 0.0   # with no turning, w is always 0
    return REWARD_STEP * (moved - turned)


# collision codes in BatchWorld's info["collision"]
NO_CRASH, CRASH_OBSTACLE, CRASH_BORDER, CRASH_VEHICLE, CRASH_PEDESTRIAN = 0, 1, 2, 3, 4
COLLISION_NAMES = {NO_CRASH: None, CRASH_OBSTACLE: "obstacle", CRASH_BORDER: "border",
                   CRASH_VEHICLE: "vehicle", CRASH_PEDESTRIAN: "pedestrian"}
# crash code by shape kind; the last entry is also index -1, "nothing hit" (one lookup)
_CODE_OF_KIND = np.zeros(max(BORDER, OBSTACLE) + 2, dtype=np.int8)
_CODE_OF_KIND[BORDER], _CODE_OF_KIND[OBSTACLE] = CRASH_BORDER, CRASH_OBSTACLE

_SPAWN_POOL = 4096  # valid start poses drawn once per town; reset picks one at random

# A step is cut into equal pieces, each tested for a crash, so that the car cannot pass
# through a wall (a segment has no thickness) between two tests: a piece moves the car at
# most half its length (two bodies half a length apart overlap, so together they cover
# every point the body swept between them, up to the corners' turn) and turns it at most
# _MAX_PIECE_TURN radians (then a corner's arc strays < 2 cm outside the two bodies). At the
# default speed and dt (1 m and 0.15 rad a step) a step is one piece.
_MAX_PIECE_TURN = 0.25


def _check_sensors(sensors):
    """Sensor angles in radians from an int preset (3, 5, 7) or a sequence of radians."""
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


def _check_options(options):
    unknown = sorted(set(options) - set(DEFAULT_OPTIONS))
    if unknown:
        raise ValueError(f"unknown World option(s) {unknown}; valid options are "
                         f"{sorted(DEFAULT_OPTIONS)}")
    opts = dict(DEFAULT_OPTIONS, **options)
    positive = ("dt", "speed", "max_range", "car_length", "car_width", "px_per_m")
    for name in positive:
        v = opts[name]
        if not isinstance(v, (int, float, np.integer, np.floating)) or isinstance(v, bool) \
                or not math.isfinite(v) or v <= 0:
            raise ValueError(f"option {name} must be a positive number, got {v!r}")
        opts[name] = float(v)
    if not isinstance(opts["reward"], str) or opts["reward"] not in REWARDS:
        raise ValueError(f"option reward must be one of {REWARDS}, got {opts['reward']!r}")
    if opts["reward"] != "paper" and "reward_reverse" in options:
        raise ValueError(f"option reward_reverse applies to reward='paper' only, "
                         f"got reward={opts['reward']!r} with reward_reverse={options['reward_reverse']!r}")
    r = opts["reward_reverse"]
    if isinstance(r, bool) or not isinstance(r, (int, float, np.integer, np.floating)) or not math.isfinite(r):
        raise ValueError(f"option reward_reverse must be a finite number, got {r!r}")
    opts["reward_reverse"] = float(r)
    for name in ("turn_rate", "noise_std"):
        v = opts[name]
        if not isinstance(v, (int, float, np.integer, np.floating)) or isinstance(v, bool) \
                or not math.isfinite(v) or v < 0:
            raise ValueError(f"option {name} must be a number >= 0, got {v!r}")
        opts[name] = float(v)
    c = opts["cone_deg"]
    if not isinstance(c, (int, float, np.integer, np.floating)) or not 0 <= c < 180:
        raise ValueError(f"option cone_deg must be a number in [0, 180), got {c!r}")
    for name, least in (("max_steps", 1), ("rays_per_sensor", 1), ("obs_history", 1),
                        ("traffic", 0), ("pedestrians", 0)):
        v = opts[name]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
            raise ValueError(f"option {name} must be an integer >= {least}, got {v!r}")
        opts[name] = int(v)
    from qavoid.render import check_view_m  # numpy only: render imports pygame lazily

    opts["view_m"] = check_view_m(opts["view_m"])
    return opts


def _arc_constants(v, w, dt):
    """Chord length, half turn and whole turn of one arc of speed ``v``, yaw rate ``w``, ``dt``.

    Motion is exact for constant speed and yaw rate over one step: an arc whose chord has
    length ``v dt sinc(w dt / 2)`` and points along ``heading + w dt / 2``. Works on
    numbers or arrays (the per-action tables).
    """
    return v * dt * np.sinc(w * dt / (2 * np.pi)), w * dt / 2, w * dt


def _arc(x, y, heading, chord, half_turn, turn, cos=np.cos, sin=np.sin):
    """The pose after one arc (see :func:`_arc_constants`), heading wrapped to [-pi, pi).

    The one motion formula of World and BatchWorld: (N,) arrays for a batch, or floats
    for one car (with ``cos``, ``sin`` = :data:`~qavoid.geometry.scalar_cos` and
    ``scalar_sin``, which give numpy's bits), the same operations in the same order, so
    the same bits either way.
    """
    mid = heading + half_turn
    heading = (heading + turn + np.pi) % (2 * np.pi) - np.pi
    return x + chord * cos(mid), y + chord * sin(mid), heading


class _Town:
    """The engine World and BatchWorld share: the town, its Scene, the car, and its cars' state.

    The cars' state is the same for one car or many: ``_poses`` (N, 3) x, y, heading (None
    before the first reset), ``_steps`` (N,) int64, ``_distances`` (N, n_sensors) metres and
    ``_done`` (N,) bool. Motion is :func:`_arc`, sensing :meth:`_sense`, the crash test
    :meth:`_crash_code`: one implementation each, called with (N,) arrays by the batched
    step and by World's one-car step alike. Moving obstacles (options ``traffic`` and
    ``pedestrians``, :class:`qavoid.traffic.Movers`, row i the movers of car i) join the
    Scene's shapes there, and move in :meth:`step_batch` before the cars do; with
    ``obs_history`` k > 1, ``_history`` (N, k, n_sensors) keeps the last k readings.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, layout, sensors, n_cars, seed, render_mode, options):
        self._check_seed(seed)
        if not isinstance(layout, str) or layout not in LAYOUT_NAMES:
            raise ValueError(f"layout must be one of {LAYOUT_NAMES}, got {layout!r}")
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(f"render_mode must be None, 'rgb_array' or 'human', got {render_mode!r}")
        opts = _check_options(options)
        self.options = opts
        self.layout_name = layout
        self.render_mode = render_mode
        self.layout = make_layout(layout, opts["layout_seed"])
        self.sensor_angles = _check_sensors(sensors)
        self.n_sensors = len(self.sensor_angles)
        self.obs_history = opts["obs_history"]
        self.obs_dim = self.n_sensors * self.obs_history
        self.n_actions = len(Action)
        self.dt = opts["dt"]
        self.speed = opts["speed"]
        self.turn_rate = opts["turn_rate"]
        self.max_range = opts["max_range"]
        self.max_steps = opts["max_steps"]
        self.car_length = opts["car_length"]
        self.car_width = opts["car_width"]
        self.noise_std = opts["noise_std"]
        self.reward_reverse = opts["reward_reverse"]
        self.reward = opts["reward"]
        k = opts["rays_per_sensor"]
        half_cone = math.radians(opts["cone_deg"]) / 2
        spread = np.linspace(-half_cone, half_cone, k) if k > 1 else np.zeros(1)
        # Each sensor's cone is k rays relative to the heading. Neighbouring cones can share an
        # edge ray (with 7 sensors, 45 + 7.5 = 60 - 7.5 deg), so cast each distinct direction
        # once: _ray_offsets (U,) are the distinct directions, _ray_of (n_sensors, k) says which
        # of them each cone ray is (7 sensors x 3 rays: 17 casts instead of 21).
        cone_rays = np.round(self.sensor_angles[:, None] + spread[None, :], 12)
        self._ray_offsets, ray_of = np.unique(cone_rays, return_inverse=True)
        self._ray_of = ray_of.reshape(self.n_sensors, k)
        self.scene = Scene(self.layout.segments, self.layout.circles, self.max_range,
                           segment_kind=self.layout.segment_kind,
                           circle_kind=self.layout.circle_kind)
        # per-action forward speed (m/s), yaw rate (rad/s), the arc's constants and reward
        self._v = np.array([self.speed, -self.speed, self.speed, self.speed])
        self._w = np.array([0.0, 0.0, self.turn_rate, -self.turn_rate])
        self._pieces = self._pieces_of(self._v, self._w)
        self._chord, self._half_turn, self._turn = _arc_constants(self._v, self._w,
                                                                  self.dt / self._pieces)
        self._reward_of_action = step_reward(self.reward, self._v, self._w, self.dt, self.speed,
                                             self.turn_rate, self.reward_reverse)
        self._arc_list = list(zip(self._chord.tolist(), self._half_turn.tolist(),
                                  self._turn.tolist(), self._pieces.tolist()))  # World's floats
        self._reward_list = self._reward_of_action.tolist()
        self._spawn = self._spawn_pool()
        # the noise-free readings at every start pose: a reset looks them up instead of casting
        sp = self._spawn
        self._spawn_front = np.stack(self._front(sp[:, 0], sp[:, 1], sp[:, 2]), axis=1)
        self._movers = None     # made below, once the town's own readings are looked up
        self._spawn_distances = self._sense(self._spawn_front, sp[:, 2], noisy=False)
        self._rng = np.random.default_rng(seed)
        self._renderer = None
        self._n = int(n_cars)
        self._poses = None
        self._distances = None
        self._history = None    # (N, obs_history, n_sensors) readings, newest first (obs_history > 1)
        if opts["traffic"] or opts["pedestrians"]:
            from qavoid.traffic import Movers

            self._movers = Movers(self.layout, opts["traffic"], opts["pedestrians"], self._n)
        self._steps = np.zeros(self._n, dtype=np.int64)
        self._done = np.zeros(self._n, dtype=bool)

    # -- the car and its sensors --------------------------------------------------------
    def _front(self, x, y, heading, cos=np.cos, sin=np.sin):
        """The middle of the front bumper, where the sensors sit: arrays, or floats with
        ``cos``, ``sin`` as in :func:`_arc`."""
        half = self.car_length / 2
        return x + half * cos(heading), y + half * sin(heading)

    def _sense(self, origins, headings, noisy=True, rows=None):
        """Sensor readings in metres, (N, n_sensors) float64, of cars whose front bumpers
        are at ``origins`` (N, 2) (see :meth:`_front`), heading ``headings`` (N,). With
        traffic the rays also meet the movers of cars ``rows`` (default: every car, in order)."""
        d = self.scene.cast_fan(origins, headings, self._ray_offsets)
        if self._movers is not None:
            d = np.minimum(d, self._movers.cast(origins, headings, self._ray_offsets, self.max_range, rows))
        d = self._per_sensor(d)
        return self._add_noise(d) if noisy else d

    def _per_sensor(self, d):
        """Readings (k, n_sensors) from the distances (k, n_rays) of the distinct rays: each
        sensor reads the least of its cone's rays."""
        return d[:, self._ray_of].min(axis=2)

    def _add_noise(self, d):
        """``d`` plus seeded Gaussian noise of ``noise_std`` metres, clipped to [0, max_range]."""
        return self._with_noise(d, self._noise(d.shape))

    def _noise(self, shape):
        """The seeded Gaussian noise for readings of ``shape`` (None when noise_std is 0)."""
        return self._rng.normal(0.0, self.noise_std, shape) if self.noise_std > 0 else None

    def _with_noise(self, d, noise):
        """Readings ``d`` plus ``noise`` (from :meth:`_noise`), clipped to [0, max_range]."""
        return d if noise is None else np.clip(d + noise, 0.0, self.max_range)

    def _crash_code(self, centres, headings, rows=None):
        """0 no crash, 1 obstacle, 2 border, 3 vehicle, 4 pedestrian, (N,) int8, for car bodies
        at ``centres`` (N, 2) heading ``headings`` (N,), the movers being those of cars ``rows``
        (default: every car, in order); the static town counts first."""
        code = self._static_code(centres, headings)
        if self._movers is not None:
            hit = self._movers.collide(centres[:, 0], centres[:, 1], headings, self.car_length,
                                       self.car_width, rows)
            code = np.where((code == NO_CRASH) & (hit > 0), hit + CRASH_BORDER, code).astype(np.int8)
        return code

    def _static_code(self, centres, headings):
        """The crash codes of the town alone: 0 no crash, 1 obstacle, 2 border."""
        return _CODE_OF_KIND[self.scene.collide_boxes(centres, headings, self.car_length, self.car_width)]

    def _pieces_of(self, v, w):
        """How many pieces a step at speed ``v`` (m/s), yaw rate ``w`` (rad/s) is cut into."""
        travel = np.maximum(np.abs(v) * self.dt / (self.car_length / 2),
                            np.abs(w) * self.dt / _MAX_PIECE_TURN)
        return np.maximum(np.ceil(travel), 1).astype(np.int64)

    def _drive(self, poses, chord, half_turn, turn, pieces):
        """Move cars along their arcs, each stopped at the first piece whose body hits.

        ``poses`` (N, 3) is updated in place; ``chord``, ``half_turn``, ``turn`` (N,) are
        one piece's arc constants and ``pieces`` (N,) ints how many pieces make the step.
        Returns the (N,) int8 crash codes (see :meth:`_crash_code`).
        """
        if pieces.max() == 1:                     # one piece each: the whole step at once
            x, y, h = _arc(poses[:, 0], poses[:, 1], poses[:, 2], chord, half_turn, turn)
            poses[:, 0], poses[:, 1], poses[:, 2] = x, y, h
            return self._crash_code(np.stack([x, y], axis=1), h)
        code = np.zeros(len(poses), dtype=np.int8)
        for piece in range(int(pieces.max())):
            i = np.flatnonzero((piece < pieces) & (code == NO_CRASH))
            x, y, h = _arc(poses[i, 0], poses[i, 1], poses[i, 2], chord[i], half_turn[i], turn[i])
            poses[i, 0], poses[i, 1], poses[i, 2] = x, y, h
            code[i] = self._crash_code(np.stack([x, y], axis=1), h, i)
        return code

    def _check_drivable(self, pose):
        """Refuse (ValueError) a start pose off the roads: in a block, an obstacle, or out of town."""
        x, y, h = pose.tolist()
        x0, y0, x1, y1 = self.layout.bounds
        inside = [outline for outline in self.layout.blocks + self.layout.obstacles
                  if point_in_polygon(x, y, outline)]
        cx, cy, r = self.layout.circles.T if len(self.layout.circles) else np.zeros((3, 0))
        code = int(self._static_code(pose[None, :2], pose[2:])[0])  # movers move: not refused
        if not (x0 < x < x1 and y0 < y < y1):
            where = f"outside the town {self.layout.bounds}"
        elif inside or np.any(np.hypot(cx - x, cy - y) < r):
            where = "inside a city block or an obstacle"
        elif code != NO_CRASH:
            where = f"touching the {COLLISION_NAMES[code]}"
        else:
            return
        raise ValueError(f"options['pose'] {tuple(pose.tolist())} is {where}: a start pose "
                         f"must put the car's body on the road, touching nothing")

    def _spawn_pool(self):
        """Valid start poses (M, 3): on a road centre line, heading along it, clear ahead.

        Drawn once per town from a fixed seed, so every World on this layout shares them; a
        pose is valid when a car 1 m longer and wider than ours touches nothing and the way
        ahead is clear for 8 m.
        """
        rng = np.random.default_rng(7)
        roads = self.layout.roads
        lengths = np.hypot(roads[:, 2] - roads[:, 0], roads[:, 3] - roads[:, 1])
        m = 4 * _SPAWN_POOL
        which = rng.choice(len(roads), size=m, p=lengths / lengths.sum())
        t = rng.random(m)
        r = roads[which]
        along = np.arctan2(r[:, 3] - r[:, 1], r[:, 2] - r[:, 0])
        lateral = rng.uniform(-1.0, 1.0, m)
        x = r[:, 0] + t * (r[:, 2] - r[:, 0]) - lateral * np.sin(along)
        y = r[:, 1] + t * (r[:, 3] - r[:, 1]) + lateral * np.cos(along)
        heading = along + np.where(rng.random(m) < 0.5, 0.0, np.pi) + rng.normal(0, 0.05, m)
        heading = (heading + np.pi) % (2 * np.pi) - np.pi
        free = self.scene.collide_boxes(np.stack([x, y], axis=1), heading,
                                        self.car_length + 1.0, self.car_width + 1.0) < 0
        ahead = self.scene.cast(np.stack(self._front(x, y, heading), axis=1),
                                heading[:, None] + np.array([[-0.2, 0.0, 0.2]]))
        ok = free & (ahead.min(axis=1) > 8.0)
        pool = np.stack([x, y, heading], axis=1)[ok][:_SPAWN_POOL]
        if len(pool) == 0:
            raise RuntimeError(f"layout {self.layout.name!r} has no valid start position")
        return pool

    def _check_seed(self, seed):
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or seed < 0):
            raise TypeError(f"seed must be None or a non-negative int, got {seed!r}")

    # -- the batched step: every car at once, ended cars restarted in the same call ----------
    def reset_batch(self, seed=None):
        """Start every car anew. Returns ``(obs (N, obs_dim) float32, info)``.

        What :meth:`BatchWorld.reset` does; a World has it too (as a batch of one), so that
        :func:`qavoid.training.train` drives either through the same calls.
        """
        self._check_seed(seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._poses, self._distances = self._start(np.arange(self._n))
        self._steps = np.zeros(self._n, dtype=np.int64)
        self._done = np.zeros(self._n, dtype=bool)
        self._start_history()
        info = {"distances": self._distances.copy(), "poses": self._poses.copy()}
        if self._movers is not None:
            info["movers"] = self._movers.poses()
        return self._obs(self._distances), info

    def _start(self, rows):
        """Start poses (k, 3) and readings (k, n_sensors) of new episodes for cars ``rows`` (k,).

        A pose is drawn from the pool and its readings looked up, not cast. With traffic the
        movers of those cars are drawn first (see :meth:`_start_movers`), and the start is
        the first of 8 drawn from the pool with no other car within 10 m and no pedestrian
        within 4 m (or the clearest of them); the movers' rays are cast.
        """
        if self._movers is None:
            start = self._rng.integers(len(self._spawn), size=len(rows))
            return self._spawn[start], self._add_noise(self._spawn_distances[start])
        start, origins = self._start_in_traffic(rows)
        poses = self._spawn[start]
        moving = self._movers.cast(origins, poses[:, 2], self._ray_offsets, self.max_range, rows)
        return poses, self._add_noise(self._start_readings(start, moving))

    def _start_in_traffic(self, rows):
        """Draw anew the movers of cars ``rows`` (k,), then their start poses: (k,) indices
        into the pool, and (k, 2) the sensors' origins there (see :meth:`_start`)."""
        self._start_movers(rows)
        cand = self._rng.integers(len(self._spawn), size=(len(rows), 8))
        clear = self._movers.clearance(rows, self._spawn[cand, 0], self._spawn[cand, 1])
        ok = clear >= 0
        pick = np.where(ok.any(axis=1), ok.argmax(axis=1), clear.argmax(axis=1))
        start = cand[np.arange(len(rows)), pick]
        return start, self._spawn_front[start]

    def _start_readings(self, start, moving):
        """Noise-free readings (k, n_sensors) at pool poses ``start`` (k,): the town's, looked
        up, and the movers', from their rays' distances ``moving`` (k, n_rays)."""
        return np.minimum(self._spawn_distances[start], self._per_sensor(moving))

    def _start_movers(self, rows):
        """Draw anew the movers of cars ``rows`` (k,) (nothing without traffic), from the
        World's generator: a car's episode always starts with its movers."""
        if self._movers is not None:
            self._movers.reset(self._rng, rows)

    def _mover_drawing(self):
        """The renderer's keywords for car 0's movers ({} without traffic)."""
        if self._movers is None:
            return {}
        from qavoid.roads import CAR_LENGTH_M, CAR_WIDTH_M
        from qavoid.traffic import PEDESTRIAN_RADIUS_M

        return {"movers": self._movers.poses()[0], "n_traffic": self._movers.nc,
                "mover_size": (CAR_LENGTH_M, CAR_WIDTH_M, PEDESTRIAN_RADIUS_M)}

    def step_batch(self, actions):
        """Step every car by its action ((N,) ints); see :class:`BatchWorld` for the returns."""
        if self._poses is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions)
        if a.shape != (self._n,) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"actions must be an integer array of shape ({self._n},), "
                             f"got {type(actions).__name__} with shape {a.shape} and dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() > 3):
            bad = a[(a < 0) | (a > 3)][0]
            raise ValueError(f"actions must be in 0..3 (FORWARD, REVERSE, LEFT, RIGHT), got {bad!r}")
        if self._movers is not None:
            self._movers.step(self.dt)
        p = self._poses
        code = self._drive(p, self._chord[a], self._half_turn[a], self._turn[a], self._pieces[a])
        x, y, h = p[:, 0], p[:, 1], p[:, 2]
        origins = np.stack(self._front(x, y, h), axis=1)
        steps = self._steps + 1
        terminated = code != NO_CRASH
        truncated = ~terminated & (steps >= self.max_steps)
        done = terminated | truncated
        idx = np.flatnonzero(done)
        if self._movers is None:
            distances, movers = self._sense(origins, h), None
        else:
            distances, movers, restart = self._sense_and_restart(origins, h, idx)
        rewards = np.where(terminated, REWARD_CRASH, self._reward_of_action[a])
        self._remember(distances)
        final_obs = self._obs(distances)
        info = {"final_obs": final_obs, "distances": distances, "collision": code,
                "poses": p.copy(), "steps": steps.copy()}
        if movers is not None:
            info["movers"] = movers
        obs = final_obs.copy()
        if len(idx):
            p[idx], d_new = self._start(idx) if movers is None else restart
            steps[idx] = 0
            if self._history is not None:
                self._history[idx] = d_new[:, None, :]
            obs[idx] = self._obs(d_new, idx)
            distances = distances.copy()
            distances[idx] = d_new
        # assigned, not changed in place: a World keeps its one car's state as numbers
        self._poses, self._steps, self._distances = p, steps, distances
        return obs, rewards, terminated, truncated, info

    def _sense_and_restart(self, origins, headings, idx):
        """The batched step's sensing in traffic, with the restart of cars ``idx`` (ended).

        Returns the step's readings (as :meth:`_sense`), the movers' poses they saw (N, M, 3)
        and the restarts' ``(poses, readings)`` (as :meth:`_start`). The ended cars' movers
        are drawn anew before their rays are cast, so that one cast serves both: the step's
        rays meet the movers as they were, the restarted cars' the new ones. The generator's
        draws come in the order of :meth:`_sense` then :meth:`_start`.
        """
        mv, offsets = self._movers, self._ray_offsets
        if len(idx) == 0:
            return self._sense(origins, headings), mv.poses(), None
        fan = self.scene.cast_fan(origins, headings, offsets)
        noise = self._noise((len(origins), self.n_sensors))
        seen = mv.x.copy(), mv.y.copy(), mv.h.copy()
        start, new_origins = self._start_in_traffic(idx)
        poses = self._spawn[start]
        both = tuple(np.concatenate([old, now[idx]]) for old, now in zip(seen, (mv.x, mv.y, mv.h)))
        moving = mv.cast(np.concatenate([origins, new_origins]), np.concatenate([headings, poses[:, 2]]),
                         offsets, self.max_range, poses=both)
        n = len(origins)
        d = self._with_noise(self._per_sensor(np.minimum(fan, moving[:n])), noise)
        restart = poses, self._add_noise(self._start_readings(start, moving[n:]))
        return d, mv.poses(*seen), restart

    def _start_history(self):
        """With obs_history k > 1, a history of k copies of the current readings (an episode's start)."""
        if self.obs_history > 1:
            self._history = np.repeat(self._distances[:, None, :], self.obs_history, axis=1)

    def _remember(self, distances):
        """Push the readings (N, n_sensors) onto the history (obs_history > 1; else nothing)."""
        if self._history is not None:
            self._history = np.concatenate([distances[:, None, :], self._history[:, :-1]], axis=1)

    def _obs(self, distances, rows=None):
        """Observations (k, obs_dim) float32 of the readings ``distances`` (k, n_sensors) of cars
        ``rows`` (default all): with obs_history > 1, of their stacked history (newest first)."""
        if self._history is not None:
            h = self._history if rows is None else self._history[rows]
            distances = h.reshape(len(h), -1)
        return np.divide(distances, self.max_range, dtype=np.float32)

    # -- plain state ----------------------------------------------------------------------
    def _config_state(self):
        config = {"kind": type(self).__name__, "layout": self.layout_name,
                  "n_cars": self._n, "sensor_angles": self.sensor_angles.copy()}
        config.update({f"option.{k}": worldstate.plain(v) for k, v in self.options.items()})
        return config

    def state_dict(self):
        """Everything needed to continue exactly where this World is, as a plain dict.

        Configuration (kind, layout, n_cars, sensor angles, every option), the generator's
        state and the cars' poses, step counters, current readings and done flags: numpy
        arrays, numbers and strings only, so ``np.savez(path, **state)`` saves it and
        ``np.load(path, allow_pickle=False)`` reads it back. Keys: see
        :mod:`qavoid.worldstate`; with ``obs_history`` > 1 also ``history`` (N, k, n_sensors)
        metres, with traffic also the movers' arrays ``movers.NAME`` (see
        :meth:`qavoid.traffic.Movers.state_dict`). The arrays are copies.
        """
        state = self._config_state()
        state.update(worldstate.generator_state(self._rng))
        started = self._poses is not None
        state.update({
            "started": started,
            "poses": self._poses.copy() if started else np.zeros((self._n, 3)),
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

        Raises ValueError, naming what differs, if the state is of another configuration
        (layout, sensors, n_cars or any option): loading never changes the World's set-up.
        """
        if not hasattr(state, "keys"):
            raise TypeError(f"state must be a dict (or an .npz file's mapping), got "
                            f"{type(state).__name__}")
        state = {k: state[k] for k in state.keys()}
        worldstate.check_config(self._config_state(), state, type(self).__name__)
        own = self.state_dict()
        unknown = sorted(set(state) - set(own))
        if unknown:
            raise ValueError(f"state has entries this {type(self).__name__} does not know: {unknown}")
        rng = worldstate.generator_from_state(state)
        started, poses, steps, distances, done = worldstate.cars_from_state(
            state, self._n, self.n_sensors)
        extra = {}
        for key in sorted(k for k in own if k == "history" or k.startswith("movers.")):
            if key not in state:
                raise ValueError(f"state has no entry {key!r}")
            value, like = np.asarray(state[key]), own[key]
            if value.shape != like.shape or value.dtype.kind != like.dtype.kind \
                    or (value.dtype.kind == "f" and not np.isfinite(value).all()):
                raise ValueError(f"state[{key!r}] must be a finite array of shape {like.shape} and "
                                 f"dtype {like.dtype}, got shape {value.shape} and dtype {value.dtype}")
            extra[key] = value.astype(like.dtype)
        self._rng = rng
        self._poses, self._distances = (poses, distances) if started else (None, None)
        self._steps, self._done = steps, done
        if "history" in extra:
            self._history = extra["history"] if started else None
        if self._movers is not None:
            self._movers.load_state_dict({k[len("movers."):]: v for k, v in extra.items()
                                          if k.startswith("movers.")})

    # -- drawing --------------------------------------------------------------------------
    def _draw(self, poses, distances, hud=None):
        from qavoid.render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.layout, self.options["px_per_m"],
                                      window=self.render_mode == "human",
                                      fps=self.metadata["render_fps"], view_m=self.options["view_m"])
        return self._renderer.draw(poses, self.sensor_angles, distances,
                                   self.car_length, self.car_width, hud=hud, **self._mover_drawing())

    def close(self):
        """Release the renderer (and close its window in "human" mode)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class World(_Town):
    """A car with ultrasonic sensors in a top-down town, driving at a fixed 10 m/s.

    The Gymnasium-style environment of the paper (Arvinda & Senthilnath 2018, sections 2-3).

    **Description.** A blue car drives narrow two-lane roads (7 m wide, black kerbs) past red
    parked cars (4.5 m x 1.8 m) and around a green roundabout island. It must learn, from its
    front ultrasonic sensors alone, to keep driving without hitting anything.

    **Action space.** ``Discrete(4)``, the paper's order:

    ===  ========  =====================================================
    0    FORWARD   straight ahead at ``speed`` (10 m/s)
    1    REVERSE   straight back at ``speed``
    2    LEFT      forward at ``speed`` while turning left at ``turn_rate``
    3    RIGHT     forward at ``speed`` while turning right at ``turn_rate``
    ===  ========  =====================================================

    **Observation space.** ``Box(0, 1, (n_sensors * obs_history,), float32)``: one value per
    sensor, ``distance / max_range``, ordered as ``sensor_angles`` (right to left); with option
    ``obs_history=k`` (default 1) the last k readings, newest first (at the start of an
    episode the older ones repeat the first reading):

    ==================  ===================================================  ===  ===
    num                 observation                                          min  max
    ==================  ===================================================  ===  ===
    j * n_sensors + i   reading of sensor i, j steps ago, metres / 30 m      0    1
    ==================  ===================================================  ===  ===

    Sensors sit at the middle of the front bumper. ``sensors=3`` looks at 0 and +-45 deg,
    ``sensors=5`` at 0, +-45 and +-75 deg (the paper does not say which 5 it used; we take
    the outer pair of the 7-sensor set), ``sensors=7`` at 0, +-45, +-60, +-75 deg (Table 1);
    any sequence of angles in radians is accepted too. Each sensor sees a cone of
    ``cone_deg`` (15 deg, as the HC-SR04) sampled by ``rays_per_sensor`` rays; its reading is
    the nearest hit, or 30 m when nothing is in range.

    **Rewards.** Option ``reward`` (see :func:`step_reward`). ``"paper"`` (default): +5 for
    every step without a crash, -500 for a crash into an obstacle or the road border (paper,
    section 3); option ``reward_reverse`` sets the reward of a crash-free step backwards
    (default +5, the paper's). With the paper's reward, shuttling forwards and backwards on the
    spot never crashes and earns as much as driving, and agents find that out (chapter 05).
    ``"progress"``: +5 for a step driven straight ahead, -20 for a step backwards (a metre back
    costs four forward), 0 for a full-lock turn, -500 for a crash: only driving on pays (chapter 07).

    **Starting state.** A random valid spot on a road, within 1 m of its centre line,
    heading along it (either way) with 8 m clear ahead, drawn with the World's seeded
    generator from a pool of 4096 positions fixed per town. With traffic, the movers are drawn
    first (so ``reset(options={"pose": ...})`` keeps their seeded start) and the start is the
    first of 8 drawn from the pool with no other car within 10 m and no pedestrian within 4 m.

    **Traffic.** Options ``traffic`` (other cars, default 0) and ``pedestrians`` (default 0):
    each episode has its own movers (see :mod:`qavoid.traffic`). Other cars (4.2 m x 1.7 m)
    drive the roads on the right at their own 3-8 m/s, turn at junctions, go
    counter-clockwise round the roundabout and keep a gap to the car ahead of them, but do not
    yield to ours; pedestrians (0.3 m circles) cross the roads at 1.0-1.8 m/s. The sensors see
    both, and touching one ends the episode. The movers move first in a step, then the car.
    With both 0 the World is exactly the static one.

    **Episode end.** *Termination*: the car's body (a ``car_length`` x ``car_width``
    rectangle centred on its position) touches a kerb, the outer wall, the roundabout island
    (``info["collision"] == "border"``), an obstacle (``"obstacle"``), another car
    (``"vehicle"``) or a pedestrian (``"pedestrian"``; the town counts first when the body
    touches both). Every crash costs -500. *Truncation*: after ``max_steps`` steps (default
    1000, i.e. 1 km).

    **Arguments.** ``layout``: ``"train"`` (the paper's Fig. 3), ``"test"`` (Fig. 5: more
    obstacles, of different sizes) or ``"random"`` (a town from option ``layout_seed``).
    ``sensors``: 3, 5, 7 or a sequence of angles in radians. ``seed``: seeds the start
    positions and sensor noise. ``render_mode``: None, ``"rgb_array"`` or ``"human"``.
    ``**options``: see :data:`DEFAULT_OPTIONS` (``dt=0.1`` s, ``turn_rate=1.5`` rad/s,
    ``max_steps``, ``max_range=30`` m, ``cone_deg``, ``rays_per_sensor``, ``noise_std``, ...).

    **Info.** ``info["distances"]``: (n_sensors,) float64 readings in metres;
    ``info["collision"]``: None, ``"obstacle"``, ``"border"``, ``"vehicle"`` or
    ``"pedestrian"``; ``info["pose"]``: ``(x, y, heading)`` in metres and radians;
    ``info["steps"]``: steps in this episode; with traffic, ``info["movers"]``: (M, 3) float64
    ``x, y, heading`` of the movers, cars first, then pedestrians.

    Example
    -------
    >>> from qavoid import World, Action
    >>> world = World(layout="train", sensors=7, seed=0)
    >>> obs, info = world.reset()
    >>> obs, reward, terminated, truncated, info = world.step(Action.FORWARD)
    >>> obs.shape, reward
    ((7,), 5.0)
    """

    def __init__(self, layout="train", sensors=7, seed=None, render_mode=None, **options):
        super().__init__(layout, sensors, 1, seed, render_mode, options)

    def reset(self, seed=None, options=None):
        """Start a new episode. Returns ``(obs, info)``.

        ``seed`` reseeds the World's generator (as in Gymnasium). ``options`` may hold
        ``{"pose": (x, y, heading)}`` to place the car by hand (metres, radians).
        """
        pose = None
        if options is not None:
            if not isinstance(options, dict) or set(options) - {"pose"}:
                raise ValueError(f"reset options must be None or a dict with key 'pose', got {options!r}")
            pose = options.get("pose")
        if pose is None:
            obs, _ = self.reset_batch(seed)
            return obs[0], self._info(NO_CRASH)
        self._check_seed(seed)
        p = np.asarray(pose, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"options['pose'] must be (x, y, heading) finite numbers, got {pose!r}")
        self._check_drivable(p)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._start_movers(np.zeros(1, dtype=np.int64))   # their seeded start, as without a pose
        self._poses = p[None].copy()
        x, y, h = p.tolist()
        self._distances = self._sense(np.array([self._front(x, y, h)]), p[2:])
        self._steps = np.zeros(1, dtype=np.int64)
        self._done = np.zeros(1, dtype=bool)
        self._start_history()
        return self._obs(self._distances)[0], self._info(NO_CRASH)

    def step(self, action):
        """Apply one action for ``dt`` seconds. Returns ``(obs, reward, terminated, truncated, info)``."""
        a = action if type(action) is int and 0 <= action <= 3 else self._check_action(action)
        return self._step_arc(*self._arc_list[a], self._reward_list[a])

    def step_control(self, speed_fraction, turn_fraction):
        """Step with continuous commands, for hardware in the loop (the Pi's motors drive the car).

        ``speed_fraction`` in [-1, 1] scales ``speed`` (negative drives backwards);
        ``turn_fraction`` in [-1, 1] scales ``turn_rate`` (positive turns left). Values
        outside are clipped. Returns the same 5-tuple as :meth:`step`.
        """
        for name, v in (("speed_fraction", speed_fraction), ("turn_fraction", turn_fraction)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(v):
                raise TypeError(f"{name} must be a finite number in [-1, 1], got {v!r}")
        s = min(1.0, max(-1.0, float(speed_fraction)))
        t = min(1.0, max(-1.0, float(turn_fraction)))
        v, w = s * self.speed, t * self.turn_rate
        reward = float(step_reward(self.reward, v, w, self.dt, self.speed, self.turn_rate,
                                   self.reward_reverse))
        pieces = int(self._pieces_of(v, w))
        return self._step_arc(*_arc_constants(v, w, self.dt / pieces), pieces, reward)

    def _step_arc(self, chord, half_turn, turn, pieces, reward):
        """One car's step: the batched step's motion, crash test and sensing on a batch of one."""
        if self._pose is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset() before step()")
        if self._movers is not None:
            self._movers.step(self.dt)
        if pieces == 1:
            # the batched step's motion (on floats), crash test and sensing (on arrays of one)
            x, y, h = self._pose = _arc(*self._pose, chord, half_turn, turn, scalar_cos, scalar_sin)
            headings = np.array([h])
            code = int(self._crash_code(np.array([[x, y]]), headings)[0])
        else:                                     # a step cut into pieces: _drive's loop
            poses = self._poses
            code = int(self._drive(poses, *np.array([[chord], [half_turn], [turn]]),
                                   np.array([pieces]))[0])
            self._poses = poses
            x, y, h = self._pose
            headings = poses[:, 2].copy()
        self._distances = self._sense(np.array([self._front(x, y, h, scalar_cos, scalar_sin)]),
                                      headings)
        self._remember(self._distances)
        steps = self._step_count = self._step_count + 1
        terminated = code != NO_CRASH
        truncated = (not terminated) and steps >= self.max_steps
        self._ended = terminated or truncated
        reward = REWARD_CRASH if terminated else reward
        return (self._obs(self._distances)[0], reward, terminated, truncated,
                self._info(code, (x, y, h), steps))

    def _check_action(self, action):
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
            if isinstance(action, np.ndarray) and action.shape == () and \
                    np.issubdtype(action.dtype, np.integer):
                action = int(action)
            else:
                raise TypeError(f"action must be an int in 0..3 ({', '.join(f'{a.value} {a.name}' for a in Action)}), "
                                f"got {action!r} of type {type(action).__name__}")
        if not 0 <= action <= 3:
            raise ValueError(f"action must be in 0..3 ({', '.join(f'{a.value} {a.name}' for a in Action)}), "
                             f"got {action!r}")
        return int(action)

    def _info(self, code, pose=None, steps=0):
        # _distances is a fresh array every step, so handing out its row needs no copy
        info = {"distances": self._distances[0], "collision": COLLISION_NAMES[code],
                "pose": pose or self.pose, "steps": steps}
        if self._movers is not None:
            info["movers"] = self._movers.poses()[0]
        return info

    @property
    def pose(self):
        """``(x, y, heading)`` of the car, metres and radians (None before reset)."""
        return self._pose

    # The one car's state is kept as numbers (the one-car step's floats); these views give
    # the batched core its (1, ...) arrays, and take them back.
    @property
    def _poses(self):
        return None if self._pose is None else np.array([self._pose])

    @_poses.setter
    def _poses(self, poses):
        self._pose = None if poses is None else tuple(poses[0].tolist())

    @property
    def _steps(self):
        return np.array([self._step_count], dtype=np.int64)

    @_steps.setter
    def _steps(self, steps):
        self._step_count = int(steps[0])

    @property
    def _done(self):
        return np.array([self._ended])

    @_done.setter
    def _done(self, done):
        self._ended = bool(done[0])

    def front_distance_m(self):
        """Distance straight ahead from the front bumper, metres, through a 15-degree cone.

        What an HC-SR04 on the bonnet would measure (used by :mod:`qavoid.pi`'s simulation).
        """
        if self._poses is None:
            raise RuntimeError("call reset() before front_distance_m()")
        x, y, h = self._pose
        origin = np.array([self._front(x, y, h)])
        cone = np.radians([-7.5, 0.0, 7.5])
        d = self.scene.cast(origin, h + cone[None, :]).min()
        if self._movers is not None:
            d = min(d, self._movers.cast(origin, np.array([h]), cone, self.max_range).min())
        return float(d)

    def render(self, hud=None):
        """Draw the town, the car and its sensor rays.

        ``render_mode="rgb_array"``: returns an (H, W, 3) uint8 frame, drawn off-screen (no
        display needed). ``"human"``: shows it in a pygame window and returns None.
        ``hud``: a :class:`qavoid.render.Hud` to write on the frame (step, action, reward,
        return, crashes, the readings in metres), or None for none.
        """
        if self.render_mode is None:
            raise RuntimeError('render() needs render_mode="rgb_array" or "human" when the World is made')
        if self._poses is None:
            raise RuntimeError("call reset() before render()")
        return self._draw(self._poses, self._distances, hud)


class BatchWorld(_Town):
    """Many independent cars in one town, stepped in one vectorised call.

    Every car follows :class:`World`'s rules (same observations, rewards, crashes and
    truncation), but ``step`` takes an (N,) array of actions and returns arrays. A car that
    crashes or reaches ``max_steps`` is reset inside the same call (Gymnasium's "same-step"
    autoreset): the returned ``obs`` already holds its new start, and
    ``info["final_obs"]`` holds the observation it crashed with. Learn from
    ``(obs, action, reward, info["final_obs"], terminated)``.

    Returns of ``step``: ``obs`` (N, obs_dim) float32, ``rewards`` (N,) float64,
    ``terminated`` and ``truncated`` (N,) bool, ``info`` with ``final_obs`` (N, obs_dim)
    float32, ``distances`` (N, n_sensors) float64 metres (before any reset), ``collision``
    (N,) int8 (0 none, 1 obstacle, 2 border, 3 vehicle, 4 pedestrian), ``poses`` (N, 3),
    ``steps`` (N,) int and, with traffic, ``movers`` (N, M, 3) (car i's movers in row i,
    before any reset; also in ``reset``'s info). ``render`` draws the movers of car 0.
    """

    def __init__(self, layout="train", sensors=7, n_cars=16, seed=None, render_mode=None, **options):
        if isinstance(n_cars, bool) or not isinstance(n_cars, (int, np.integer)) or n_cars < 1:
            raise ValueError(f"n_cars must be an integer >= 1, got {n_cars!r}")
        super().__init__(layout, sensors, n_cars, seed, render_mode, options)
        self.n_cars = int(n_cars)

    def reset(self, seed=None, options=None):
        """Start every car anew. Returns ``(obs (N, obs_dim) float32, info)``."""
        if options is not None:
            raise ValueError(f"BatchWorld.reset takes no options, got {options!r}")
        return self.reset_batch(seed)

    def step(self, actions):
        """Step every car by its action. See the class docstring for what is returned."""
        return self.step_batch(actions)

    @property
    def poses(self):
        """(N, 3) ``x, y, heading`` of every car (a copy)."""
        return None if self._poses is None else self._poses.copy()

    def render(self):
        """Draw all cars: (H, W, 3) uint8 in ``"rgb_array"`` mode (see :meth:`World.render`)."""
        if self.render_mode is None:
            raise RuntimeError('render() needs render_mode="rgb_array" or "human" when the BatchWorld is made')
        if self._poses is None:
            raise RuntimeError("call reset() before render()")
        return self._draw(self._poses, self._distances)
