"""The urban World: a car with ultrasonic sensors driving a top-down town at 10 m/s.

:class:`World` is one car with a Gymnasium-style interface; :class:`BatchWorld` steps many
cars in one vectorised call (what fast training uses). Both are views of one engine,
:class:`qavoid.engine.Engine` (a World is a batch of one that does not restart its car), so
they agree exactly. The parts live in modules of their own: the actions and crash codes in
:mod:`qavoid.actions`, the rewards in :mod:`qavoid.rewards`, the options and sensors in
:mod:`qavoid.options`, the motion in :mod:`qavoid.kinematics`, the towns and their start
poses in :mod:`qavoid.towns` (layouts in :mod:`qavoid.layouts`, ray casting and collisions in
:mod:`qavoid.scene`), the drawing in :mod:`qavoid.render`.
"""
import math

import numpy as np

from qavoid.actions import (COLLISION_NAMES, CRASH_BORDER, CRASH_OBSTACLE, CRASH_PEDESTRIAN,
                            CRASH_VEHICLE, NO_CRASH, Action, check_action)
from qavoid.engine import Engine
from qavoid.options import DEFAULT_OPTIONS, SENSOR_PRESETS_DEG
from qavoid.rewards import REVERSE_COST, REWARD_CRASH, REWARD_STEP, REWARDS, step_reward

__all__ = ["World", "BatchWorld", "Action", "DEFAULT_OPTIONS", "SENSOR_PRESETS_DEG", "REWARDS",
           "REWARD_STEP", "REWARD_CRASH", "REVERSE_COST", "step_reward", "COLLISION_NAMES",
           "NO_CRASH", "CRASH_OBSTACLE", "CRASH_BORDER", "CRASH_VEHICLE", "CRASH_PEDESTRIAN"]


class World(Engine):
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

    **Towns.** With ``layout="random"``, option ``towns=T`` (default 1) gives the World a pool
    of the T towns of layout seeds ``layout_seed``, ``layout_seed + 1``, ...,
    ``layout_seed + T - 1`` (``layout_seed`` default 0): each episode starts in one of them,
    drawn with the World's generator (then a start in it). The library's own training pools
    use layout seeds 0-999; seeds 1000-1019 (and the test town) are the held-out suite of
    :func:`qavoid.evaluation.evaluate_suite`, never trained on. Traffic drives one town, so
    ``towns > 1`` refuses ``traffic`` and ``pedestrians``.

    **Arguments.** ``layout``: ``"train"`` (the paper's Fig. 3), ``"test"`` (Fig. 5: more
    obstacles, of different sizes) or ``"random"`` (towns from options ``layout_seed`` and
    ``towns``).
    ``sensors``: 3, 5, 7 or a sequence of angles in radians. ``seed``: seeds the start
    positions and sensor noise. ``render_mode``: None, ``"rgb_array"`` or ``"human"``.
    ``**options``: see :data:`DEFAULT_OPTIONS` (``dt=0.1`` s, ``turn_rate=1.5`` rad/s,
    ``max_steps``, ``max_range=30`` m, ``cone_deg``, ``rays_per_sensor``, ``noise_std``, ...).

    **Info.** ``info["distances"]``: (n_sensors,) float64 readings in metres;
    ``info["collision"]``: None, ``"obstacle"``, ``"border"``, ``"vehicle"`` or
    ``"pedestrian"``; ``info["pose"]``: ``(x, y, heading)`` in metres and radians;
    ``info["steps"]``: steps in this episode; ``info["town"]``: the car's town, an index into
    the pool (its layout seed is ``layout_seed + info["town"]``); with traffic, ``info["movers"]``: (M, 3) float64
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
        ``{"pose": (x, y, heading)}`` to place the car by hand (metres, radians), and with
        option ``towns`` > 1 ``"town"``: the index of the town to place it in (default 0).
        """
        pose = town = None
        if options is not None:
            if not isinstance(options, dict) or set(options) - {"pose", "town"}:
                raise ValueError(f"reset options must be None or a dict with keys 'pose' (and 'town'), "
                                 f"got {options!r}")
            pose, town = options.get("pose"), options.get("town")
            if town is not None and pose is None:
                raise ValueError(f"reset options: 'town' places a car by hand, with 'pose'; got {options!r}")
        obs = self.reset_cars(seed, pose, town)
        return obs[0], self._info(None, NO_CRASH)

    def step(self, action):
        """Apply one action for ``dt`` seconds. Returns ``(obs, reward, terminated, truncated, info)``."""
        return self._step_one(self._one_arcs[check_action(action)])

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
        return self._step_one(self._arcs(np.array([s * self.speed]), np.array([t * self.turn_rate])))

    def _step_one(self, arcs):
        """The engine's step for the one car, not restarted at the end; its row 0 unwrapped."""
        if self._poses is None:
            raise RuntimeError("call reset() before step()")
        if self._done[0]:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset() before step()")
        obs, reward, terminated, truncated, info = self.advance(arcs, autoreset=False)
        return (obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]),
                self._info(info, int(info["collision"][0])))

    def _info(self, step_info, code):
        # the engine's arrays are fresh every step, so handing out their rows needs no copy
        info = {"distances": self._distances[0], "collision": COLLISION_NAMES[code],
                "pose": self.pose, "steps": int(self._steps[0]), "town": int(self._town[0])}
        if self._movers is not None:
            info["movers"] = (step_info["movers"][0] if step_info is not None
                              else self._movers.poses()[0])
        return info

    @property
    def pose(self):
        """``(x, y, heading)`` of the car, metres and radians, in its town (None before reset)."""
        return None if self._poses is None else tuple(self._poses[0].tolist())

    @property
    def town(self):
        """The car's town: its index in the pool of option ``towns`` (0 with one town)."""
        return int(self._town[0])

    def render(self, hud=None):
        """Draw the car's town, the car and its sensor rays.

        ``render_mode="rgb_array"``: returns an (H, W, 3) uint8 frame, drawn off-screen (no
        display needed). ``"human"``: shows it in a pygame window and returns None.
        ``hud``: a :class:`qavoid.render.Hud` to write on the frame (step, action, reward,
        return, crashes, the readings in metres), or None for none.
        """
        return self._draw(hud)


class BatchWorld(Engine):
    """Many independent cars, stepped in one vectorised call.

    Every car follows :class:`World`'s rules (same observations, rewards, crashes and
    truncation), but ``step`` takes an (N,) array of actions and returns arrays. A car that
    crashes or reaches ``max_steps`` is reset inside the same call (Gymnasium's "same-step"
    autoreset): the returned ``obs`` already holds its new start, and
    ``info["final_obs"]`` holds the observation it crashed with. Learn from
    ``(obs, action, reward, info["final_obs"], terminated)``. With option ``towns`` > 1 each
    car's episode starts in a town of its own draw.

    Returns of ``step``: ``obs`` (N, obs_dim) float32, ``rewards`` (N,) float64,
    ``terminated`` and ``truncated`` (N,) bool, ``info`` with ``final_obs`` (N, obs_dim)
    float32, ``distances`` (N, n_sensors) float64 metres (before any reset), ``collision``
    (N,) int8 (0 none, 1 obstacle, 2 border, 3 vehicle, 4 pedestrian), ``poses`` (N, 3),
    ``steps`` (N,) int, ``town`` (N,) int (before any reset) and, with traffic, ``movers``
    (N, M, 3) (car i's movers in row i, before any reset; also in ``reset``'s info).
    ``render`` draws car 0's town, with the cars in it and car 0's movers.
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
        """(N, 3) ``x, y, heading`` of every car, each in its own town (a copy)."""
        return None if self._poses is None else self._poses.copy()

    def render(self):
        """Draw car 0's town and the cars in it: (H, W, 3) uint8 in ``"rgb_array"`` mode."""
        return self._draw()
