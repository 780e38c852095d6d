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
from qavoid.scene import Scene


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
}

REWARD_STEP = 5.0       # every step without a crash (paper, section 3)
REWARD_CRASH = -500.0   # a crash into an obstacle or the road border; ends the episode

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
NO_CRASH, CRASH_OBSTACLE, CRASH_BORDER = 0, 1, 2
COLLISION_NAMES = {NO_CRASH: None, CRASH_OBSTACLE: "obstacle", CRASH_BORDER: "border"}
# crash code by (shape kind + 1): index 0 is kind -1, nothing hit
_CODE_OF_KIND = np.zeros(max(BORDER, OBSTACLE) + 2, dtype=np.int8)
_CODE_OF_KIND[BORDER + 1], _CODE_OF_KIND[OBSTACLE + 1] = CRASH_BORDER, CRASH_OBSTACLE

_SPAWN_POOL = 4096  # valid start poses drawn once per town; reset picks one at random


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
    for name in ("max_steps", "rays_per_sensor"):
        v = opts[name]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"option {name} must be an integer >= 1, got {v!r}")
        opts[name] = int(v)
    return opts


class _Town:
    """What World and BatchWorld share: the town, its scene index, sensors and the car's shape."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, layout, sensors, seed, render_mode, options):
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
        self.obs_dim = self.n_sensors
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
        # per-action forward speed (m/s) and yaw rate (rad/s)
        self._v = np.array([self.speed, -self.speed, self.speed, self.speed])
        self._w = np.array([0.0, 0.0, self.turn_rate, -self.turn_rate])
        # Motion is exact for constant speed v and yaw rate w over one dt: an arc whose chord
        # has length v*dt*sinc(w*dt/2) and points along heading + w*dt/2. Per action: the
        # chord length, the half turn and the whole turn
        self._chord = self._v * self.dt * np.sinc(self._w * self.dt / (2 * np.pi))
        self._half_turn = self._w * self.dt / 2
        self._turn = self._w * self.dt
        self._reward_of_action = step_reward(self.reward, self._v, self._w, self.dt, self.speed,
                                             self.turn_rate, self.reward_reverse)
        self._spawn = self._spawn_pool()
        # the noise-free readings at every start pose: a reset looks them up instead of casting
        sp = self._spawn
        self._spawn_distances = self._sense(sp[:, 0], sp[:, 1], sp[:, 2], noisy=False)
        self._rng = np.random.default_rng(seed)
        self._renderer = None

    # -- the car and its sensors --------------------------------------------------------
    def _sense(self, x, y, heading, noisy=True):
        """Sensor readings in metres, (N, n_sensors) float64, for cars at (x, y, heading) (N,)."""
        half = self.car_length / 2
        origins = np.stack([x + half * np.cos(heading), y + half * np.sin(heading)], axis=1)
        d = self.scene.cast_fan(origins, heading, self._ray_offsets)[:, self._ray_of].min(axis=2)
        return self._add_noise(d) if noisy else d

    def _add_noise(self, d):
        """``d`` plus seeded Gaussian noise of ``noise_std`` metres, clipped to [0, max_range]."""
        if self.noise_std > 0:
            d = np.clip(d + self._rng.normal(0.0, self.noise_std, d.shape), 0.0, self.max_range)
        return d

    def _crash_code(self, x, y, heading):
        """0 no crash, 1 obstacle, 2 border, (N,) int8, for the car body at (x, y, heading)."""
        kind = self.scene.collide_boxes(np.stack([x, y], axis=1), heading,
                                        self.car_length, self.car_width)
        return _CODE_OF_KIND[kind + 1]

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
        half = self.car_length / 2
        ahead = self.scene.cast(np.stack([x + half * np.cos(heading),
                                          y + half * np.sin(heading)], axis=1),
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

    # -- drawing --------------------------------------------------------------------------
    def _draw(self, poses, distances):
        from qavoid.render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.layout, self.options["px_per_m"],
                                      window=self.render_mode == "human",
                                      fps=self.metadata["render_fps"])
        return self._renderer.draw(poses, self.sensor_angles, distances,
                                   self.car_length, self.car_width)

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

    **Observation space.** ``Box(0, 1, (n_sensors,), float32)``: one value per sensor,
    ``distance / max_range``, ordered as ``sensor_angles`` (right to left):

    ===  ==========================================  ===  ===
    num  observation                                 min  max
    ===  ==========================================  ===  ===
    i    reading of sensor i, metres / 30 m          0    1
    ===  ==========================================  ===  ===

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
    generator from a pool of 4096 positions fixed per town.

    **Episode end.** *Termination*: the car's body (a ``car_length`` x ``car_width``
    rectangle centred on its position) touches a kerb, the outer wall, the roundabout island
    (``info["collision"] == "border"``) or an obstacle (``"obstacle"``). *Truncation*: after
    ``max_steps`` steps (default 1000, i.e. 1 km).

    **Arguments.** ``layout``: ``"train"`` (the paper's Fig. 3), ``"test"`` (Fig. 5: more
    obstacles, of different sizes) or ``"random"`` (a town from option ``layout_seed``).
    ``sensors``: 3, 5, 7 or a sequence of angles in radians. ``seed``: seeds the start
    positions and sensor noise. ``render_mode``: None, ``"rgb_array"`` or ``"human"``.
    ``**options``: see :data:`DEFAULT_OPTIONS` (``dt=0.1`` s, ``turn_rate=1.5`` rad/s,
    ``max_steps``, ``max_range=30`` m, ``cone_deg``, ``rays_per_sensor``, ``noise_std``, ...).

    **Info.** ``info["distances"]``: (n_sensors,) float64 readings in metres;
    ``info["collision"]``: None, ``"obstacle"`` or ``"border"``; ``info["pose"]``:
    ``(x, y, heading)`` in metres and radians; ``info["steps"]``: steps in this episode.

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
        self._check_seed(seed)
        super().__init__(layout, sensors, seed, render_mode, options)
        # python floats: scalar maths
        self._v_list, self._w_list = self._v.tolist(), self._w.tolist()
        self._reward_list = self._reward_of_action.tolist()
        self._pose = None          # (x, y, heading) floats; None until reset
        self._distances = None
        self._steps = 0
        self._done = False

    def reset(self, seed=None, options=None):
        """Start a new episode. Returns ``(obs, info)``.

        ``seed`` reseeds the World's generator (as in Gymnasium). ``options`` may hold
        ``{"pose": (x, y, heading)}`` to place the car by hand (metres, radians).
        """
        self._check_seed(seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        pose = None
        if options is not None:
            if not isinstance(options, dict) or set(options) - {"pose"}:
                raise ValueError(f"reset options must be None or a dict with key 'pose', got {options!r}")
            pose = options.get("pose")
        if pose is None:
            i = self._rng.integers(len(self._spawn))
            x, y, h = self._spawn[i]
            self._distances = self._add_noise(self._spawn_distances[i].copy())
        else:
            p = np.asarray(pose, dtype=np.float64)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise ValueError(f"options['pose'] must be (x, y, heading) finite numbers, got {pose!r}")
            x, y, h = p
            self._distances = self._sense_one(float(x), float(y), float(h))
        self._pose = (float(x), float(y), float(h))
        self._steps = 0
        self._done = False
        return self._obs(), self._info(None)

    def step(self, action):
        """Apply one action for ``dt`` seconds. Returns ``(obs, reward, terminated, truncated, info)``."""
        a = action if type(action) is int and 0 <= action <= 3 else self._check_action(action)
        return self._advance(self._v_list[a], self._w_list[a], self._reward_list[a])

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
        return self._advance(v, w, float(step_reward(self.reward, v, w, self.dt, self.speed,
                                                     self.turn_rate, self.reward_reverse)))

    def _advance(self, v, w, reward):
        """Move the car by speed ``v`` and yaw rate ``w`` for dt; ``reward`` if it does not crash."""
        if self._pose is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset() before step()")
        x, y, h = self._pose
        # the arc of the per-action constants in _Town, in scalar maths (faster for one car)
        chord = v * self.dt * (1.0 if w == 0 else math.sin(w * self.dt / 2) / (w * self.dt / 2))
        mid = h + w * self.dt / 2
        x, y, h = x + chord * math.cos(mid), y + chord * math.sin(mid), h + w * self.dt
        h = (h + math.pi) % (2 * math.pi) - math.pi
        self._pose = (x, y, h)
        code = self._crash_one(x, y, h)
        self._distances = self._sense_one(x, y, h)
        self._steps += 1
        terminated = code != NO_CRASH
        truncated = (not terminated) and self._steps >= self.max_steps
        self._done = terminated or truncated
        if terminated:
            reward = REWARD_CRASH
        return self._obs(), reward, terminated, truncated, self._info(COLLISION_NAMES[code])

    # One car: the same sensing and crash test as _Town._sense / _crash_code, with the
    # per-car set-up in scalar maths (numpy calls cost ~1 us each; this is the hot path).
    def _sense_one(self, x, y, h):
        half = self.car_length / 2
        origin = np.array([[x + half * math.cos(h), y + half * math.sin(h)]])
        d = self.scene.cast(origin, h + self._ray_offsets[None, :])[0][self._ray_of].min(axis=1)
        if self.noise_std > 0:
            d = np.clip(d + self._rng.normal(0.0, self.noise_std, d.shape), 0.0, self.max_range)
        return d

    def _crash_one(self, x, y, h):
        kind = int(self.scene.collide_boxes(np.array([[x, y]]), np.array([h]),
                                            self.car_length, self.car_width)[0])
        return int(_CODE_OF_KIND[kind + 1])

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

    def _obs(self):
        return np.divide(self._distances, self.max_range, dtype=np.float32)

    def _info(self, collision):
        # _distances is a fresh array every step, so handing it out needs no copy
        return {"distances": self._distances, "collision": collision,
                "pose": self._pose, "steps": self._steps}

    @property
    def pose(self):
        """``(x, y, heading)`` of the car, metres and radians (None before reset)."""
        return self._pose

    def front_distance_m(self):
        """Distance straight ahead from the front bumper, metres, through a 15-degree cone.

        What an HC-SR04 on the bonnet would measure (used by :mod:`qavoid.pi`'s simulation).
        """
        if self._pose is None:
            raise RuntimeError("call reset() before front_distance_m()")
        x, y, h = self._pose
        half = self.car_length / 2
        origin = np.array([[x + half * math.cos(h), y + half * math.sin(h)]])
        cone = h + np.radians([[-7.5, 0.0, 7.5]])
        return float(self.scene.cast(origin, cone).min())

    def render(self):
        """Draw the town, the car and its sensor rays.

        ``render_mode="rgb_array"``: returns an (H, W, 3) uint8 frame, drawn off-screen (no
        display needed). ``"human"``: shows it in a pygame window and returns None.
        """
        if self.render_mode is None:
            raise RuntimeError('render() needs render_mode="rgb_array" or "human" when the World is made')
        if self._pose is None:
            raise RuntimeError("call reset() before render()")
        return self._draw(np.array([self._pose]), self._distances[None, :])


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
    (N,) int8 (0 none, 1 obstacle, 2 border), ``poses`` (N, 3) and ``steps`` (N,) int.
    """

    def __init__(self, layout="train", sensors=7, n_cars=16, seed=None, render_mode=None, **options):
        self._check_seed(seed)
        if isinstance(n_cars, bool) or not isinstance(n_cars, (int, np.integer)) or n_cars < 1:
            raise ValueError(f"n_cars must be an integer >= 1, got {n_cars!r}")
        super().__init__(layout, sensors, seed, render_mode, options)
        self.n_cars = int(n_cars)
        self._poses = None
        self._distances = None
        self._steps = np.zeros(self.n_cars, dtype=np.int64)

    def reset(self, seed=None, options=None):
        """Start every car anew. Returns ``(obs (N, obs_dim) float32, info)``."""
        self._check_seed(seed)
        if options is not None:
            raise ValueError(f"BatchWorld.reset takes no options, got {options!r}")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        start = self._rng.integers(len(self._spawn), size=self.n_cars)
        self._poses = self._spawn[start]
        self._steps[:] = 0
        self._distances = self._add_noise(self._spawn_distances[start])
        return self._obs(self._distances), {"distances": self._distances.copy(),
                                            "poses": self._poses.copy()}

    def step(self, actions):
        """Step every car by its action. See the class docstring for what is returned."""
        if self._poses is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions)
        if a.shape != (self.n_cars,) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"actions must be an integer array of shape ({self.n_cars},), "
                             f"got {type(actions).__name__} with shape {a.shape} and dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() > 3):
            bad = a[(a < 0) | (a > 3)][0]
            raise ValueError(f"actions must be in 0..3 (FORWARD, REVERSE, LEFT, RIGHT), got {bad!r}")
        p = self._poses
        # the exact arc of one dt (see _Town.__init__), its per-action constants looked up
        mid = p[:, 2] + self._half_turn[a]
        chord = self._chord[a]
        x = p[:, 0] + chord * np.cos(mid)
        y = p[:, 1] + chord * np.sin(mid)
        h = (p[:, 2] + self._turn[a] + np.pi) % (2 * np.pi) - np.pi
        p[:, 0], p[:, 1], p[:, 2] = x, y, h
        code = self._crash_code(x, y, h)
        distances = self._sense(x, y, h)
        self._steps += 1
        terminated = code != NO_CRASH
        truncated = ~terminated & (self._steps >= self.max_steps)
        rewards = np.where(terminated, REWARD_CRASH, self._reward_of_action[a])
        final_obs = self._obs(distances)
        info = {"final_obs": final_obs, "distances": distances, "collision": code,
                "poses": p.copy(), "steps": self._steps.copy()}
        obs = final_obs.copy()
        done = terminated | truncated
        if done.any():
            idx = np.flatnonzero(done)
            start = self._rng.integers(len(self._spawn), size=len(idx))
            p[idx] = self._spawn[start]
            self._steps[idx] = 0
            d_new = self._add_noise(self._spawn_distances[start])   # looked up, not cast
            obs[idx] = self._obs(d_new)
            distances = distances.copy()
            distances[idx] = d_new
        self._distances = distances
        return obs, rewards, terminated, truncated, info

    def _obs(self, distances):
        return np.divide(distances, self.max_range, dtype=np.float32)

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
